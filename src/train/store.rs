//! Persisted models and the content-hash model cache.
//!
//! A trained model is saved as versioned JSON in the dataset folder
//! (`<dataset>/.surgemark/models/<name>.json`) together with a fingerprint: the SHA-256 of its
//! training data and its parameters. At start the models are reloaded; a model whose fingerprint no
//! longer matches what it would be trained on now is stale and is refitted.
//!
//! The [`ModelCache`] keys per-part models (one GMM per surgeme, one emission model per gesture) by
//! the fingerprint of exactly the data and parameters each was fitted on, so a quick retrain after
//! an annotation edit refits only the parts whose data changed.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Format version of model files. Bump on an incompatible change; older files are then refitted.
pub const MODEL_FORMAT_VERSION: u32 = 1;

/// Hex SHA-256 fingerprint of training data and parameters.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Fingerprint(pub String);

impl std::fmt::Display for Fingerprint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0[..self.0.len().min(12)])
    }
}

/// Builds a [`Fingerprint`] from typed pieces. Each piece is length- and tag-prefixed so that
/// `("ab", "c")` and `("a", "bc")` differ.
#[derive(Clone, Default)]
pub struct Fingerprinter {
    sha: Sha256,
}

impl Fingerprinter {
    pub fn new(kind: &str) -> Self {
        let mut f = Fingerprinter { sha: Sha256::new() };
        f.str(kind);
        f
    }

    pub fn str(&mut self, s: &str) -> &mut Self {
        self.sha.update(b"s");
        self.sha.update((s.len() as u64).to_le_bytes());
        self.sha.update(s.as_bytes());
        self
    }

    pub fn u64(&mut self, v: u64) -> &mut Self {
        self.sha.update(b"u");
        self.sha.update(v.to_le_bytes());
        self
    }

    pub fn i64s(&mut self, v: &[i64]) -> &mut Self {
        self.sha.update(b"I");
        self.sha.update((v.len() as u64).to_le_bytes());
        for x in v {
            self.sha.update(x.to_le_bytes());
        }
        self
    }

    /// Exact bit patterns: a model fitted on other values (even by one ulp) is another model.
    pub fn f64s(&mut self, v: &[f64]) -> &mut Self {
        self.sha.update(b"F");
        self.sha.update((v.len() as u64).to_le_bytes());
        for x in v {
            self.sha.update(x.to_bits().to_le_bytes());
        }
        self
    }

    /// Any serialisable value (parameters), through its JSON form.
    pub fn json<T: Serialize>(&mut self, v: &T) -> &mut Self {
        let s = serde_json::to_string(v).unwrap_or_default();
        self.str(&s)
    }

    pub fn fingerprint(&mut self, other: &Fingerprint) -> &mut Self {
        self.str(&other.0)
    }

    pub fn finish(&self) -> Fingerprint {
        Fingerprint(hex::encode(self.sha.clone().finalize()))
    }
}

/// Errors of the model store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("cannot create the model folder {path}: {source}")]
    CreateDir {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write model file {path}: {source}")]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot read model file {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "model file {path} is not valid ({message}); delete it or retrain with `surgemark train`"
    )]
    Parse { path: PathBuf, message: String },
    #[error(
        "model file {path} has format version {found}, this surgemark reads version {expected}; retrain with `surgemark train`"
    )]
    Version {
        path: PathBuf,
        found: u32,
        expected: u32,
    },
    #[error("model file {path} holds a {found:?} model, not a {expected:?} one")]
    Kind {
        path: PathBuf,
        found: String,
        expected: String,
    },
    #[error("cannot serialise model {name}: {message}")]
    Serialise { name: String, message: String },
}

/// The on-disk envelope of one model.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ModelFile<M> {
    /// Always "surgemark-model".
    pub format: String,
    pub version: u32,
    /// What the model is: "force_states", "segmentation", "surgeme_gmr", "skill_hmm", ...
    pub kind: String,
    /// Fingerprint of training data and parameters.
    pub fingerprint: Fingerprint,
    /// The parameters it was trained with, for humans and for the fingerprint check.
    pub params: serde_json::Value,
    /// Which sessions it was trained on.
    pub trained_on: Vec<String>,
    /// surgemark version that wrote it.
    pub written_by: String,
    /// The feature groups the model reads, in column order, and how its training sessions had them (absent
    /// in files written before they were stored, and for models that do not say).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub groups: Vec<GroupUse>,
    pub model: M,
}

/// One feature group a model reads ("PSM1 linear velocity") and how many of its training sessions had to
/// derive it (a linear velocity from positions, `session::derive`) rather than read it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct GroupUse {
    pub arm: crate::session::Arm,
    pub group: crate::session::Group,
    #[serde(default)]
    pub derived: usize,
    pub sessions: usize,
}

impl GroupUse {
    /// "PSM1 position", "PSM1 linear velocity (derived in 3 of 3 sessions)".
    pub fn describe(&self) -> String {
        let base = format!("{} {}", self.arm, self.group.name());
        if self.derived == 0 {
            base
        } else {
            format!(
                "{base} (derived from positions in {} of {} sessions)",
                self.derived, self.sessions
            )
        }
    }
}

impl<M> ModelFile<M> {
    pub fn new<P: Serialize>(
        kind: &str,
        fingerprint: Fingerprint,
        params: &P,
        trained_on: Vec<String>,
        model: M,
    ) -> Self {
        ModelFile {
            format: "surgemark-model".to_string(),
            version: MODEL_FORMAT_VERSION,
            kind: kind.to_string(),
            fingerprint,
            params: serde_json::to_value(params).unwrap_or(serde_json::Value::Null),
            trained_on,
            written_by: env!("CARGO_PKG_VERSION").to_string(),
            groups: Vec::new(),
            model,
        }
    }
}

/// The model folder of a dataset: `<dataset>/.surgemark/models`.
pub fn models_dir(dataset: &Path) -> PathBuf {
    dataset.join(".surgemark").join("models")
}

/// File name safe for any model name (`suturing/segmentation` → `suturing-segmentation.json`).
pub fn model_path(dataset: &Path, name: &str) -> PathBuf {
    let safe: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' || c == '.' {
                c
            } else {
                '-'
            }
        })
        .collect();
    models_dir(dataset).join(format!("{safe}.json"))
}

/// Save atomically (temporary file in the same folder, fsync, rename): a crash leaves the old file
/// or the new one.
pub fn save_model<M: Serialize>(
    dataset: &Path,
    name: &str,
    file: &ModelFile<M>,
) -> Result<PathBuf, StoreError> {
    let dir = models_dir(dataset);
    std::fs::create_dir_all(&dir).map_err(|source| StoreError::CreateDir {
        path: dir.clone(),
        source,
    })?;
    let path = model_path(dataset, name);
    let bytes = serde_json::to_vec(file).map_err(|e| StoreError::Serialise {
        name: name.to_string(),
        message: e.to_string(),
    })?;
    crate::annotate::store::write_atomic(&path, &bytes).map_err(|source| StoreError::Write {
        path: path.clone(),
        source,
    })?;
    Ok(path)
}

/// Load a model file; `Ok(None)` when there is none.
pub fn load_model<M: DeserializeOwned>(
    dataset: &Path,
    name: &str,
) -> Result<Option<ModelFile<M>>, StoreError> {
    match load_model_file(&model_path(dataset, name), None) {
        Err(StoreError::Read { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => {
            Ok(None)
        }
        r => r.map(Some),
    }
}

/// Load the model file at `path` (`surgemark plot --model`); with `kind`, a file of another kind
/// (e.g. a segmenter where a surgeme GMR is wanted) is refused before its model is parsed.
pub fn load_model_file<M: DeserializeOwned>(
    path: &Path,
    kind: Option<&str>,
) -> Result<ModelFile<M>, StoreError> {
    let path = path.to_path_buf();
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(source) => return Err(StoreError::Read { path, source }),
    };
    // Check the envelope first so an old version is reported as such, not as a parse error.
    #[derive(Deserialize)]
    struct Head {
        format: String,
        version: u32,
        #[serde(default)]
        kind: String,
    }
    let head: Head = serde_json::from_slice(&bytes).map_err(|e| StoreError::Parse {
        path: path.clone(),
        message: e.to_string(),
    })?;
    if head.format != "surgemark-model" {
        return Err(StoreError::Parse {
            path,
            message: format!("format is {:?}, expected \"surgemark-model\"", head.format),
        });
    }
    if head.version != MODEL_FORMAT_VERSION {
        return Err(StoreError::Version {
            path,
            found: head.version,
            expected: MODEL_FORMAT_VERSION,
        });
    }
    if let Some(k) = kind
        && head.kind != k
    {
        return Err(StoreError::Kind {
            path,
            found: head.kind,
            expected: k.to_string(),
        });
    }
    serde_json::from_slice(&bytes).map_err(|e| StoreError::Parse {
        path,
        message: e.to_string(),
    })
}

/// Per-part models keyed by the fingerprint of their training data and parameters.
#[derive(Debug, Clone)]
pub struct ModelCache<M> {
    entries: HashMap<Fingerprint, Arc<M>>,
    hits: usize,
    misses: usize,
}

impl<M> Default for ModelCache<M> {
    fn default() -> Self {
        ModelCache {
            entries: HashMap::new(),
            hits: 0,
            misses: 0,
        }
    }
}

impl<M> ModelCache<M> {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    pub fn get(&self, fp: &Fingerprint) -> Option<Arc<M>> {
        self.entries.get(fp).cloned()
    }

    pub fn insert(&mut self, fp: Fingerprint, model: M) -> Arc<M> {
        let m = Arc::new(model);
        self.entries.insert(fp, Arc::clone(&m));
        m
    }

    /// The cached model for `fp`, or fit, cache and return a new one.
    pub fn get_or_fit<E>(
        &mut self,
        fp: &Fingerprint,
        fit: impl FnOnce() -> Result<M, E>,
    ) -> Result<Arc<M>, E> {
        if let Some(m) = self.entries.get(fp) {
            self.hits += 1;
            return Ok(Arc::clone(m));
        }
        self.misses += 1;
        let m = fit()?;
        Ok(self.insert(fp.clone(), m))
    }

    /// (hits, misses) since creation or the last [`reset_counts`](Self::reset_counts).
    pub fn counts(&self) -> (usize, usize) {
        (self.hits, self.misses)
    }

    pub fn reset_counts(&mut self) {
        self.hits = 0;
        self.misses = 0;
    }

    /// Drop every entry not in `keep` (after a retrain, keep only what the current models use).
    pub fn retain(&mut self, keep: &[Fingerprint]) {
        self.entries.retain(|k, _| keep.contains(k));
    }

    pub fn entries(&self) -> impl Iterator<Item = (&Fingerprint, &Arc<M>)> {
        self.entries.iter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fingerprint_separates_pieces_and_bits() {
        let a = Fingerprinter::new("k").str("ab").str("c").finish();
        let b = Fingerprinter::new("k").str("a").str("bc").finish();
        assert_ne!(a, b);
        let x = Fingerprinter::new("k").f64s(&[0.0]).finish();
        let y = Fingerprinter::new("k").f64s(&[-0.0]).finish();
        assert_ne!(x, y);
        let z = Fingerprinter::new("k").f64s(&[0.0]).finish();
        assert_eq!(x, z);
        assert_eq!(x.0.len(), 64);
    }

    #[test]
    fn save_load_round_trip_and_version_check() {
        let dir = tempfile::tempdir().expect("tempdir");
        let fp = Fingerprinter::new("t").u64(3).finish();
        let file = ModelFile::new(
            "test",
            fp.clone(),
            &("k", 4),
            vec!["s1".into()],
            vec![1.5f64, 2.5],
        );
        let path = save_model(dir.path(), "suturing/test", &file).expect("save");
        assert!(path.ends_with(".surgemark/models/suturing-test.json"));
        let back: ModelFile<Vec<f64>> = load_model(dir.path(), "suturing/test")
            .expect("load")
            .expect("present");
        assert_eq!(back.model, [1.5, 2.5]);
        assert_eq!(back.fingerprint, fp);
        assert!(
            load_model::<Vec<f64>>(dir.path(), "absent")
                .expect("ok")
                .is_none()
        );
        let text = std::fs::read_to_string(&path)
            .expect("read")
            .replace("\"version\":1", "\"version\":99");
        std::fs::write(&path, text).expect("write");
        let err = load_model::<Vec<f64>>(dir.path(), "suturing/test").unwrap_err();
        assert!(err.to_string().contains("format version 99"), "{err}");
        std::fs::write(&path, "{not json").expect("write");
        let err = load_model::<Vec<f64>>(dir.path(), "suturing/test").unwrap_err();
        assert!(err.to_string().contains("suturing-test.json"), "{err}");
    }

    #[test]
    fn cache_fits_only_on_miss() {
        let mut c: ModelCache<u32> = ModelCache::new();
        let fp1 = Fingerprinter::new("a").finish();
        let fp2 = Fingerprinter::new("b").finish();
        let mut fits = 0;
        for fp in [&fp1, &fp2, &fp1, &fp1] {
            c.get_or_fit::<()>(fp, || {
                fits += 1;
                Ok(fits)
            })
            .expect("fit");
        }
        assert_eq!(fits, 2);
        assert_eq!(c.counts(), (2, 2));
        assert_eq!(*c.get(&fp1).expect("cached"), 1);
        c.retain(std::slice::from_ref(&fp2));
        assert!(c.get(&fp1).is_none());
        assert_eq!(c.len(), 1);
    }
}
