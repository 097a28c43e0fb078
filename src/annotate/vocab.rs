//! Label vocabularies (JIGSAWS gestures G1…G15, force states) and task templates (suturing = four throws of
//! G2 G3 G6 G4 = 16 surgemes, …).
//!
//! The built-in definitions live in `data/vocabularies.toml`, compiled in with `include_str!`. A user file with the
//! same layout (`<config dir>/surgemark/vocabularies.toml`, see [`Vocabularies::user_path`]) is merged over them:
//! a vocabulary of the same name gets its labels merged by name (new labels appended, fields of existing labels
//! overridden) unless it says `replace = true`; a template of the same name replaces the built-in one.
//! Every error names the file and the line.

use super::model::TrackKind;
use crate::lines::line_of;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::ops::Range;
use std::path::{Path, PathBuf};
use toml::Spanned;

/// Name of the JIGSAWS gesture vocabulary.
pub const JIGSAWS: &str = "jigsaws";
/// Name of the force-state vocabulary.
pub const FORCE_STATES: &str = "force_states";

/// Force-state labels as stored in annotation files (display names: "idle", "interaction", "free motion",
/// "thread traction").
pub const IDLE: &str = "idle";
pub const INTERACTION: &str = "interaction";
pub const FREE_MOTION: &str = "free_motion";
pub const THREAD_TRACTION: &str = "thread_traction";

const BUILTIN_TEXT: &str = include_str!("../../data/vocabularies.toml");
const BUILTIN_ORIGIN: &str = "<built-in data/vocabularies.toml>";

/// One label of a vocabulary.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Label {
    /// What annotation files store (`G2`, `free_motion`).
    pub name: String,
    /// What people read (`Positioning needle`, `free motion`).
    pub display: String,
    /// A hint for the key that sets this label (`2`, `<A-1>`); the keymap decides.
    pub key: Option<String>,
}

/// A named set of labels.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Vocabulary {
    pub name: String,
    pub display: String,
    /// The track kind this vocabulary is meant for, when it is meant for one.
    pub kind: Option<TrackKind>,
    /// Where the labels come from (paper, dataset, user).
    pub source: String,
    /// Labels in their defined order (the TUI's colour index is the position here).
    pub labels: Vec<Label>,
}

impl Vocabulary {
    pub fn label(&self, name: &str) -> Option<&Label> {
        self.labels.iter().find(|l| l.name == name)
    }

    pub fn contains(&self, name: &str) -> bool {
        self.label(name).is_some()
    }

    /// Position of a label in the vocabulary (stable colour index).
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.labels.iter().position(|l| l.name == name)
    }

    /// The label whose key hint is `key`.
    pub fn by_key(&self, key: &str) -> Option<&Label> {
        self.labels.iter().find(|l| l.key.as_deref() == Some(key))
    }

    /// The display name of a label, or the label itself when it is not in the vocabulary.
    pub fn display_of<'a>(&'a self, name: &'a str) -> &'a str {
        self.label(name).map_or(name, |l| l.display.as_str())
    }
}

/// A task template: the sequence of labels template mode walks through.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Template {
    pub name: String,
    pub display: String,
    /// Task name as in `SessionMeta::task` (`suturing`, `knot_tying`, `needle_passing`).
    pub task: String,
    pub vocabulary: String,
    /// Gestures real trials show before the templated part (not asked for by template mode).
    pub lead_in: Vec<String>,
    /// One repetition (a suturing throw: G2 G3 G6 G4).
    pub unit: Vec<String>,
    pub repeat: usize,
    /// Gestures real trials show after the templated part.
    pub lead_out: Vec<String>,
    pub source: String,
}

impl Template {
    /// The templated sequence: `unit` repeated `repeat` times (suturing: 16 surgemes).
    pub fn sequence(&self) -> Vec<&str> {
        let mut out = Vec::with_capacity(self.unit.len() * self.repeat);
        for _ in 0..self.repeat {
            out.extend(self.unit.iter().map(String::as_str));
        }
        out
    }

    /// Lead-in, templated sequence and lead-out, as an ideal trial would show them.
    pub fn full_sequence(&self) -> Vec<&str> {
        let mut out: Vec<&str> = self.lead_in.iter().map(String::as_str).collect();
        out.extend(self.sequence());
        out.extend(self.lead_out.iter().map(String::as_str));
        out
    }
}

/// Errors reading a vocabulary file. Each names the file and, where there is one, the line.
#[derive(Debug, thiserror::Error)]
pub enum VocabError {
    #[error("cannot read vocabulary file {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}:{line}: {message}")]
    Syntax {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{path}: {message}")]
    SyntaxNoLine { path: PathBuf, message: String },
    #[error("{path}:{line}: {message}")]
    Invalid {
        path: PathBuf,
        line: usize,
        message: String,
    },
}

/// All vocabularies and templates known to the program.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Vocabularies {
    vocabularies: Vec<Vocabulary>,
    templates: Vec<Template>,
}

// ---- file layout (serde) ----

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileDoc {
    #[serde(default)]
    vocabulary: BTreeMap<String, Spanned<FileVocabulary>>,
    #[serde(default)]
    template: BTreeMap<String, Spanned<FileTemplate>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileVocabulary {
    display: Option<String>,
    kind: Option<TrackKind>,
    source: Option<String>,
    #[serde(default)]
    replace: bool,
    #[serde(default)]
    labels: Vec<Spanned<FileLabel>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileLabel {
    name: String,
    display: Option<String>,
    key: Option<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileTemplate {
    display: Option<String>,
    task: String,
    vocabulary: String,
    #[serde(default)]
    lead_in: Vec<Spanned<String>>,
    unit: Vec<Spanned<String>>,
    #[serde(default = "one")]
    repeat: usize,
    #[serde(default)]
    lead_out: Vec<Spanned<String>>,
    source: Option<String>,
}

fn one() -> usize {
    1
}

impl Vocabularies {
    /// The built-in vocabularies and templates (`data/vocabularies.toml`).
    pub fn builtin() -> Self {
        let mut v = Vocabularies {
            vocabularies: Vec::new(),
            templates: Vec::new(),
        };
        v.merge_str(BUILTIN_TEXT, Path::new(BUILTIN_ORIGIN))
            .expect("the built-in vocabulary file is valid (checked by a unit test)");
        v
    }

    /// Where the user's vocabulary file is looked for: `<config dir>/surgemark/vocabularies.toml`
    /// (`~/.config/surgemark/vocabularies.toml` on Linux).
    pub fn user_path() -> Option<PathBuf> {
        dirs::config_dir().map(|d| d.join("surgemark").join("vocabularies.toml"))
    }

    /// Built-in definitions merged with the user file at [`Self::user_path`] when it exists.
    pub fn load_default() -> Result<Self, VocabError> {
        let mut v = Self::builtin();
        if let Some(p) = Self::user_path().filter(|p| p.exists()) {
            v.merge_file(&p)?;
        }
        Ok(v)
    }

    /// Built-in definitions merged with the given files in order.
    pub fn load(files: &[&Path]) -> Result<Self, VocabError> {
        let mut v = Self::builtin();
        for f in files {
            v.merge_file(f)?;
        }
        Ok(v)
    }

    /// Merge a TOML file over the current definitions.
    pub fn merge_file(&mut self, path: &Path) -> Result<(), VocabError> {
        let text = std::fs::read_to_string(path).map_err(|source| VocabError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        self.merge_str(&text, path)
    }

    /// Merge TOML text over the current definitions; `origin` names it in errors. On error nothing changes.
    pub fn merge_str(&mut self, text: &str, origin: &Path) -> Result<(), VocabError> {
        let doc: FileDoc = toml::from_str(text).map_err(|e| match e.span() {
            Some(span) => VocabError::Syntax {
                path: origin.to_path_buf(),
                line: line_of(text, span.start),
                message: e.message().to_string(),
            },
            None => VocabError::SyntaxNoLine {
                path: origin.to_path_buf(),
                message: e.message().to_string(),
            },
        })?;
        let invalid = |span: Range<usize>, message: String| VocabError::Invalid {
            path: origin.to_path_buf(),
            line: line_of(text, span.start),
            message,
        };

        let mut next = self.clone();
        for (vname, sv) in doc.vocabulary {
            let span = sv.span();
            let fv = sv.into_inner();
            if vname.trim().is_empty() {
                return Err(invalid(span, "a vocabulary needs a non-empty name".into()));
            }
            let mut seen_names: BTreeMap<String, Range<usize>> = BTreeMap::new();
            for l in &fv.labels {
                let name = &l.get_ref().name;
                if name.trim().is_empty() || name.chars().any(char::is_whitespace) {
                    return Err(invalid(
                        l.span(),
                        format!(
                            "label {name:?} of vocabulary {vname:?}: label names must be non-empty and contain no \
                             whitespace (use `display` for the readable name)"
                        ),
                    ));
                }
                if let Some(first) = seen_names.insert(name.clone(), l.span()) {
                    return Err(invalid(
                        l.span(),
                        format!(
                            "label {name:?} appears twice in vocabulary {vname:?} (first on line {}); remove one",
                            line_of(text, first.start)
                        ),
                    ));
                }
            }
            let existing = next.vocabularies.iter().position(|v| v.name == vname);
            let mut vocab = match existing {
                Some(i) if !fv.replace => next.vocabularies[i].clone(),
                _ => Vocabulary {
                    name: vname.clone(),
                    display: vname.clone(),
                    kind: None,
                    source: origin.display().to_string(),
                    labels: Vec::new(),
                },
            };
            if let Some(d) = fv.display {
                vocab.display = d;
            }
            if fv.kind.is_some() {
                vocab.kind = fv.kind;
            }
            if let Some(s) = fv.source {
                vocab.source = s;
            }
            for l in fv.labels {
                let fl = l.into_inner();
                match vocab.labels.iter_mut().find(|x| x.name == fl.name) {
                    Some(x) => {
                        if let Some(d) = fl.display {
                            x.display = d;
                        }
                        if fl.key.is_some() {
                            x.key = fl.key;
                        }
                    }
                    None => vocab.labels.push(Label {
                        display: fl.display.unwrap_or_else(|| fl.name.clone()),
                        name: fl.name,
                        key: fl.key,
                    }),
                }
            }
            // Key hints must be unique inside a vocabulary, or a key press would be ambiguous.
            let mut keys: BTreeMap<&str, &str> = BTreeMap::new();
            for l in &vocab.labels {
                if let Some(k) = l.key.as_deref()
                    && let Some(other) = keys.insert(k, &l.name)
                {
                    return Err(invalid(
                        span,
                        format!(
                            "vocabulary {vname:?}: key {k:?} is the hint of both {other:?} and {:?}; give one of \
                             them another key",
                            l.name
                        ),
                    ));
                }
            }
            match existing {
                Some(i) => next.vocabularies[i] = vocab,
                None => next.vocabularies.push(vocab),
            }
        }

        for (tname, st) in doc.template {
            let span = st.span();
            let ft = st.into_inner();
            let Some(vocab) = next.vocabularies.iter().find(|v| v.name == ft.vocabulary) else {
                return Err(invalid(
                    span,
                    format!(
                        "template {tname:?} uses vocabulary {:?}, which is not defined (known: {})",
                        ft.vocabulary,
                        next.vocabularies
                            .iter()
                            .map(|v| v.name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            };
            if ft.unit.is_empty() || ft.repeat == 0 {
                return Err(invalid(
                    span,
                    format!(
                        "template {tname:?} is empty: give `unit` at least one label and `repeat` ≥ 1"
                    ),
                ));
            }
            for l in ft.lead_in.iter().chain(&ft.unit).chain(&ft.lead_out) {
                if !vocab.contains(l.get_ref()) {
                    return Err(invalid(
                        l.span(),
                        format!(
                            "template {tname:?}: label {:?} is not in vocabulary {:?}",
                            l.get_ref(),
                            vocab.name
                        ),
                    ));
                }
            }
            let strip = |v: Vec<Spanned<String>>| v.into_iter().map(Spanned::into_inner).collect();
            let template = Template {
                display: ft.display.unwrap_or_else(|| tname.clone()),
                name: tname.clone(),
                task: ft.task,
                vocabulary: ft.vocabulary,
                lead_in: strip(ft.lead_in),
                unit: strip(ft.unit),
                repeat: ft.repeat,
                lead_out: strip(ft.lead_out),
                source: ft.source.unwrap_or_else(|| origin.display().to_string()),
            };
            match next.templates.iter().position(|t| t.name == tname) {
                Some(i) => next.templates[i] = template,
                None => next.templates.push(template),
            }
        }
        *self = next;
        Ok(())
    }

    pub fn vocabulary(&self, name: &str) -> Option<&Vocabulary> {
        self.vocabularies.iter().find(|v| v.name == name)
    }

    pub fn vocabularies(&self) -> &[Vocabulary] {
        &self.vocabularies
    }

    /// The first vocabulary meant for a track kind (`Surgeme` → `jigsaws`, `ForceState` → `force_states`).
    pub fn for_kind(&self, kind: TrackKind) -> Option<&Vocabulary> {
        self.vocabularies.iter().find(|v| v.kind == Some(kind))
    }

    pub fn template(&self, name: &str) -> Option<&Template> {
        self.templates.iter().find(|t| t.name == name)
    }

    /// The template of a task (`suturing`), case-insensitively.
    pub fn template_for_task(&self, task: &str) -> Option<&Template> {
        self.templates
            .iter()
            .find(|t| t.task.eq_ignore_ascii_case(task))
    }

    pub fn templates(&self) -> &[Template] {
        &self.templates
    }
}

impl Default for Vocabularies {
    fn default() -> Self {
        Self::builtin()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_has_the_jigsaws_gestures_and_force_states() {
        let v = Vocabularies::builtin();
        let j = v.vocabulary(JIGSAWS).unwrap();
        assert_eq!(j.labels.len(), 15);
        assert_eq!(j.labels[0].name, "G1");
        assert_eq!(j.display_of("G2"), "Positioning needle");
        assert_eq!(
            j.display_of("G11"),
            "Dropping suture at end and moving to end points"
        );
        assert_eq!(j.display_of("G15"), "Pulling suture with both hands");
        assert_eq!(j.by_key("0").unwrap().name, "G10");
        assert_eq!(j.kind, Some(TrackKind::Surgeme));
        let f = v.vocabulary(FORCE_STATES).unwrap();
        let names: Vec<_> = f.labels.iter().map(|l| l.name.as_str()).collect();
        assert_eq!(names, [IDLE, INTERACTION, FREE_MOTION, THREAD_TRACTION]);
        assert_eq!(f.display_of(FREE_MOTION), "free motion");
        assert_eq!(f.display_of(THREAD_TRACTION), "thread traction");
        assert_eq!(
            v.for_kind(TrackKind::ForceState).unwrap().name,
            FORCE_STATES
        );
        assert_eq!(f.index_of(THREAD_TRACTION), Some(3));
    }

    #[test]
    fn suturing_template_is_four_throws() {
        let v = Vocabularies::builtin();
        let t = v.template_for_task("Suturing").unwrap();
        let s = t.sequence();
        assert_eq!(s.len(), 16);
        assert_eq!(&s[..4], ["G2", "G3", "G6", "G4"]);
        assert_eq!(&s[12..], ["G2", "G3", "G6", "G4"]);
        assert_eq!(t.full_sequence().len(), 20);
        assert!(v.template("knot_tying").is_some());
        assert_eq!(v.template("needle_passing").unwrap().sequence().len(), 16);
    }

    #[test]
    fn user_file_merges_labels_and_replaces_templates() {
        let mut v = Vocabularies::builtin();
        let text = r#"
[vocabulary.jigsaws]
labels = [
  { name = "G2", display = "Positioning the needle tip" },
  { name = "G16", display = "Cutting suture", key = "<A-6>" },
]

[vocabulary.phases]
display = "Phases"
labels = [{ name = "prep" }, { name = "closure" }]

[template.suturing]
task = "suturing"
vocabulary = "jigsaws"
unit = ["G2", "G3"]
repeat = 2
"#;
        v.merge_str(text, Path::new("user.toml")).unwrap();
        let j = v.vocabulary(JIGSAWS).unwrap();
        assert_eq!(j.labels.len(), 16);
        assert_eq!(j.display_of("G2"), "Positioning the needle tip");
        assert_eq!(j.label("G2").unwrap().key.as_deref(), Some("2"));
        assert_eq!(j.display_of("G16"), "Cutting suture");
        assert_eq!(v.vocabulary("phases").unwrap().display_of("prep"), "prep");
        assert_eq!(
            v.template("suturing").unwrap().sequence(),
            ["G2", "G3", "G2", "G3"]
        );
    }

    #[test]
    fn replace_starts_a_vocabulary_afresh() {
        let mut v = Vocabularies::builtin();
        v.merge_str(
            "[vocabulary.force_states]\nreplace = true\nlabels = [{ name = \"a\" }]\n",
            Path::new("u.toml"),
        )
        .unwrap();
        assert_eq!(v.vocabulary(FORCE_STATES).unwrap().labels.len(), 1);
    }

    fn err(text: &str) -> String {
        let mut v = Vocabularies::builtin();
        let e = v.merge_str(text, Path::new("user.toml")).unwrap_err();
        assert_eq!(v, Vocabularies::builtin(), "a failed merge changes nothing");
        e.to_string()
    }

    #[test]
    fn errors_name_file_and_line() {
        assert_eq!(
            err("[vocabulary.x]\nlabels = [\n  { name = \"a\" },\n  { name = \"a\" },\n]\n"),
            "user.toml:4: label \"a\" appears twice in vocabulary \"x\" (first on line 3); remove one"
        );
        assert_eq!(
            err(
                "\n[template.t]\ntask = \"suturing\"\nvocabulary = \"jigsaws\"\nunit = [\"G2\",\n  \"G99\"]\n"
            ),
            "user.toml:6: template \"t\": label \"G99\" is not in vocabulary \"jigsaws\""
        );
        let e = err("[vocabulary.x]\nlabels = [{ nam = \"a\" }]\n");
        assert!(e.starts_with("user.toml:2: "), "{e}");
        assert!(e.contains("nam"), "{e}");
        let e = err("[template.t]\ntask = \"s\"\nvocabulary = \"nope\"\nunit = [\"a\"]\n");
        assert!(
            e.starts_with(
                "user.toml:1: template \"t\" uses vocabulary \"nope\", which is not defined"
            ),
            "{e}"
        );
        let e = err(
            "[vocabulary.x]\nlabels = [{ name = \"a\", key = \"1\" }, { name = \"b\", key = \"1\" }]\n",
        );
        assert!(
            e.contains("key \"1\" is the hint of both \"a\" and \"b\""),
            "{e}"
        );
        let e = err("[vocabulary.x]\nlabels = [{ name = \"two words\" }]\n");
        assert!(e.starts_with("user.toml:2: label \"two words\""), "{e}");
    }

    #[test]
    fn missing_file_is_an_io_error_naming_it() {
        let e = Vocabularies::load(&[Path::new("/nonexistent/v.toml")]).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("cannot read vocabulary file /nonexistent/v.toml:")
        );
    }
}
