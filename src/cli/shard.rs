//! `--shard K/N` and `--merge` of `evaluate` and `segment`: the shard files (one JSON per shard,
//! written atomically) and their merge. Which shard does what, and how parts are scored together,
//! is the library's (`train::shard`); docs/cluster.md shows the runs on a cluster.
use super::learn::{EvaluateArgs, SegmentArgs, SegmentedSession};
use crate::pipeline::protocol::{Fold, Shard};
use crate::pipeline::review::ReviewConfig;
use crate::train::evaluate::MethodResult;
use crate::train::retrain::TrainItem;
use crate::train::shard::{
    MethodPart, SegmentPlan, dataset_fingerprint, merge_method, owned_folds,
};
use crate::train::store::Fingerprint;
use anyhow::Context;
use clap::Args;
use serde::{Deserialize, Serialize, de::DeserializeOwned};
use std::path::{Path, PathBuf};

/// The sharding options of `evaluate` and `segment`.
#[derive(Debug, Clone, Args)]
pub struct ShardArgs {
    /// Run only shard K of N (K from 1 to N): the folds (`evaluate`) or the sessions (`segment`,
    /// grouped by the fold that holds them out) are dealt round-robin, and the shard's results
    /// go to a shard file in --shard-dir for `--merge`.
    #[arg(long, value_name = "K/N")]
    pub shard: Option<Shard>,
    /// Where --shard writes its file, and where --merge reads (default: the dataset's
    /// `.surgemark/shards`).
    #[arg(long, value_name = "DIR")]
    pub shard_dir: Option<PathBuf>,
    /// Combine the shard files of all N shards and print exactly what one unsharded run prints
    /// (DATASET is the dataset, or a folder of shard files).
    #[arg(long, conflicts_with = "shard")]
    pub merge: bool,
}

const FORMAT_VERSION: u32 = 1;

fn shard_dir(args: &ShardArgs, dataset: &Path) -> PathBuf {
    if let Some(d) = &args.shard_dir {
        return d.clone();
    }
    let root = if dataset.is_file() {
        dataset.parent().unwrap_or(Path::new(".")).to_path_buf()
    } else {
        dataset.to_path_buf()
    };
    root.join(".surgemark").join("shards")
}

fn file_name(command: &str, s: Shard) -> String {
    format!("{command}-shard-{}-of-{}.json", s.index, s.count)
}

/// What every shard file starts with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Header {
    /// "surgemark evaluate shard", "surgemark segment shard".
    format: String,
    version: u32,
    shard: Shard,
    /// The dataset as the command line named it (the printed report names it so).
    dataset: String,
    /// The options that change the results.
    settings: serde_json::Value,
    data: Fingerprint,
}

fn write_shard_file<T: Serialize>(dir: &Path, command: &str, body: &T) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let v = serde_json::to_value(body)?;
    let shard: Shard = serde_json::from_value(v["header"]["shard"].clone())?;
    let path = dir.join(file_name(command, shard));
    let text = serde_json::to_string(&v)?;
    crate::annotate::store::write_atomic(&path, text.as_bytes())
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(path)
}

/// The shard files of `command` in the shard folder of `dataset`, checked: one per K of the same
/// N, the same settings and the same data; in the order of K.
fn read_shard_files<T: DeserializeOwned>(
    args: &ShardArgs,
    dataset: &Path,
    command: &str,
    header_of: impl Fn(&T) -> &Header,
) -> anyhow::Result<Vec<(PathBuf, T)>> {
    let dir = if dataset.is_dir() && has_shard_files(dataset, command) {
        dataset.to_path_buf()
    } else {
        shard_dir(args, dataset)
    };
    let prefix = format!("{command}-shard-");
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("--merge: reading the shard folder {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(&prefix) && n.ends_with(".json"))
        })
        .collect();
    paths.sort();
    if paths.is_empty() {
        anyhow::bail!(
            "--merge: no {command} shard files ({prefix}K-of-N.json) in {}",
            dir.display()
        );
    }
    let mut files = Vec::new();
    for p in paths {
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        let f: T = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a {command} shard file", p.display()))?;
        let h = header_of(&f);
        if h.format != format!("surgemark {command} shard") || h.version != FORMAT_VERSION {
            anyhow::bail!(
                "{}: a {:?} file of version {}, not a surgemark {command} shard file of version {FORMAT_VERSION}",
                p.display(),
                h.format,
                h.version
            );
        }
        files.push((p, f));
    }
    let (p0, f0) = &files[0];
    let h0 = header_of(f0).clone();
    let n = h0.shard.count;
    for (p, f) in &files[1..] {
        let h = header_of(f);
        if h.shard.count != n {
            anyhow::bail!(
                "--merge: {} is shard {} but {} is shard {}: merge the files of one run (move the others out of {})",
                p0.display(),
                h0.shard,
                p.display(),
                h.shard,
                dir.display()
            );
        }
        for (what, same) in [
            ("settings", h.settings == h0.settings),
            ("sessions or annotations", h.data == h0.data),
            ("dataset", h.dataset == h0.dataset),
        ] {
            if !same {
                anyhow::bail!(
                    "--merge: {} and {} were run with different {what}: run every shard with the same dataset and options",
                    p0.display(),
                    p.display()
                );
            }
        }
    }
    files.sort_by_key(|(_, f)| header_of(f).shard.index);
    let have: Vec<usize> = files
        .iter()
        .map(|(_, f)| header_of(f).shard.index)
        .collect();
    let missing: Vec<String> = (1..=n)
        .filter(|k| !have.contains(k))
        .map(|k| format!("{k}/{n}"))
        .collect();
    if !missing.is_empty() {
        anyhow::bail!(
            "--merge: shard {} missing in {} (found {} of {n})",
            missing.join(", "),
            dir.display(),
            have.len()
        );
    }
    Ok(files)
}

fn has_shard_files(dir: &Path, command: &str) -> bool {
    let prefix = format!("{command}-shard-");
    std::fs::read_dir(dir).is_ok_and(|rd| {
        rd.filter_map(Result::ok).any(|e| {
            e.file_name()
                .to_str()
                .is_some_and(|n| n.starts_with(&prefix) && n.ends_with(".json"))
        })
    })
}

// ---------------------------------------------------------------------------------------------
// evaluate

/// One task's folds as the unsharded run has them, and the methods evaluated on them in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct TaskFolds {
    task: String,
    folds: Vec<String>,
    methods: Vec<String>,
}

#[derive(Debug, Serialize, Deserialize)]
struct EvaluateShardFile {
    header: Header,
    tolerance_s: f64,
    tasks: Vec<TaskFolds>,
    results: Vec<MethodPart>,
}

/// A sharded `evaluate` run in progress: which folds it owns, what it found.
pub struct EvaluateShard {
    shard: Shard,
    dir: PathBuf,
    header: Header,
    tolerance_s: f64,
    units: usize,
    tasks: Vec<TaskFolds>,
}

/// The options of `evaluate` that apply to the printed report only: given to `--merge`.
fn evaluate_output_options(a: &EvaluateArgs) -> Vec<&'static str> {
    let mut v = Vec::new();
    if a.json {
        v.push("--json");
    }
    if a.plot.is_some() {
        v.push("--plot");
    }
    if a.effort.is_some() {
        v.push("--effort");
    }
    v
}

/// Options that `--shard` and `--merge` do not split (they pool over every fold themselves).
fn unsplit_options(a: &EvaluateArgs) -> Vec<&'static str> {
    let mut v = Vec::new();
    if a.taps {
        v.push("--taps");
    }
    if a.learning_curve.is_some() {
        v.push("--learning-curve");
    }
    if a.calibration {
        v.push("--calibration");
    }
    v
}

impl EvaluateShard {
    /// `None` without `--shard`. Checks the options before any work.
    pub fn start(
        a: &EvaluateArgs,
        items: &[TrainItem],
        segmenters: &impl Serialize,
    ) -> anyhow::Result<Option<EvaluateShard>> {
        let Some(shard) = a.sharding.shard else {
            return Ok(None);
        };
        let out = evaluate_output_options(a);
        if !out.is_empty() {
            anyhow::bail!(
                "--shard {shard}: give {} to the --merge step, which prints the report",
                out.join(", ")
            );
        }
        Ok(Some(EvaluateShard {
            shard,
            dir: shard_dir(&a.sharding, &a.dataset),
            header: Header {
                format: "surgemark evaluate shard".into(),
                version: FORMAT_VERSION,
                shard,
                dataset: a.dataset.display().to_string(),
                settings: serde_json::json!({
                    "protocol": a.protocol,
                    "task": a.task,
                    "tolerance_s": a.tolerance,
                    "gmr_features": a.gmr_features,
                    "segmenters": segmenters,
                }),
                data: dataset_fingerprint(items),
            },
            tolerance_s: a.tolerance,
            units: 0,
            tasks: Vec::new(),
        }))
    }

    /// The folds of `task` this shard runs (its methods named in evaluation order).
    pub fn take_folds(&mut self, task: &str, fs: &[Fold], methods: Vec<String>) -> Vec<Fold> {
        let owned = owned_folds(self.shard, self.units, fs);
        self.units += fs.len();
        self.tasks.push(TaskFolds {
            task: task.to_string(),
            folds: fs.iter().map(|f| f.name.clone()).collect(),
            methods,
        });
        owned
    }

    /// Write the shard file; one line on stderr says where.
    pub fn write(self, results: &[MethodResult]) -> anyhow::Result<()> {
        let parts = results
            .iter()
            .map(MethodPart::of)
            .collect::<Result<Vec<_>, _>>()?;
        let file = EvaluateShardFile {
            header: self.header,
            tolerance_s: self.tolerance_s,
            tasks: self.tasks,
            results: parts,
        };
        let path = write_shard_file(&self.dir, "evaluate", &file)?;
        eprintln!(
            "shard {}: {} of {} folds → {}",
            self.shard,
            (0..self.units).filter(|&u| self.shard.owns(u)).count(),
            self.units,
            path.display()
        );
        Ok(())
    }
}

/// What `evaluate --merge` found: the dataset as the shards named it, the tolerance, the results
/// in the order of one unsharded run.
pub struct MergedEvaluation {
    pub dataset: String,
    pub tolerance_s: f64,
    pub results: Vec<MethodResult>,
}

pub fn merge_evaluation(a: &EvaluateArgs) -> anyhow::Result<MergedEvaluation> {
    let unsplit = unsplit_options(a);
    if !unsplit.is_empty() {
        anyhow::bail!(
            "--merge: {} pool over every fold and are not split by --shard: run them unsharded",
            unsplit.join(", ")
        );
    }
    let files: Vec<(PathBuf, EvaluateShardFile)> = read_shard_files(
        &a.sharding,
        &a.dataset,
        "evaluate",
        |f: &EvaluateShardFile| &f.header,
    )?;
    let (p0, f0) = &files[0];
    for (p, f) in &files[1..] {
        if f.tasks != f0.tasks {
            anyhow::bail!(
                "--merge: {} and {} found different folds: run every shard on the same dataset",
                p0.display(),
                p.display()
            );
        }
    }
    let config = ReviewConfig {
        tolerance_s: f0.tolerance_s,
    };
    let mut results = Vec::new();
    for t in &f0.tasks {
        for m in &t.methods {
            let parts: Vec<&MethodPart> = files
                .iter()
                .flat_map(|(_, f)| f.results.iter())
                .filter(|p| p.task == t.task && &p.method == m)
                .collect();
            if let Some(r) = merge_method(&parts, &t.folds, &config)
                .with_context(|| format!("--merge: {} · {m}", t.task))?
            {
                results.push(r);
            }
        }
    }
    Ok(MergedEvaluation {
        dataset: f0.header.dataset.clone(),
        tolerance_s: f0.tolerance_s,
        results,
    })
}

// ---------------------------------------------------------------------------------------------
// segment

#[derive(Debug, Serialize, Deserialize)]
struct SegmentShardFile {
    header: Header,
    /// (index in the dataset's sessions, the row `segment` prints for it).
    rows: Vec<(usize, SegmentedSession)>,
}

/// A sharded `segment` run: which sessions and held-out folds it owns.
pub struct SegmentShard {
    shard: Shard,
    dir: PathBuf,
    header: Header,
    plan: SegmentPlan,
}

impl SegmentShard {
    /// `None` without `--shard`.
    pub fn start(
        a: &SegmentArgs,
        items: &[TrainItem],
        modelled: &dyn Fn(&str) -> bool,
        taps: &impl Serialize,
    ) -> anyhow::Result<Option<SegmentShard>> {
        let Some(shard) = a.sharding.shard else {
            return Ok(None);
        };
        if a.json {
            anyhow::bail!("--shard {shard}: give --json to the --merge step, which prints");
        }
        Ok(Some(SegmentShard {
            shard,
            dir: shard_dir(&a.sharding, &a.dataset),
            header: Header {
                format: "surgemark segment shard".into(),
                version: FORMAT_VERSION,
                shard,
                dataset: a.dataset.display().to_string(),
                settings: serde_json::json!({
                    "task": a.task,
                    "gmr_features": a.gmr_features,
                    "in_sample": a.in_sample,
                    "segmenter": format!("{:?}", a.segmenter),
                    "taps": taps,
                }),
                data: dataset_fingerprint(items),
            },
            plan: SegmentPlan::new(items, !a.in_sample, modelled),
        }))
    }

    pub fn owns_item(&self, item: usize) -> bool {
        self.plan.owns_item(self.shard, item)
    }

    pub fn owns_fold(&self, task: &str, fold: &str) -> bool {
        self.plan.owns_fold(self.shard, task, fold)
    }

    /// Does the shard write any session of `task`?
    pub fn owns_task(&self, items: &[TrainItem], task: &str) -> bool {
        items
            .iter()
            .enumerate()
            .any(|(k, i)| i.task == task && self.owns_item(k))
    }

    pub(super) fn write(self, rows: Vec<(usize, SegmentedSession)>) -> anyhow::Result<()> {
        let n = rows.len();
        let file = SegmentShardFile {
            header: self.header,
            rows,
        };
        let path = write_shard_file(&self.dir, "segment", &file)?;
        eprintln!(
            "shard {}: {n} sessions ({} of {} units) → {}",
            self.shard,
            (0..self.plan.units).filter(|&u| self.shard.owns(u)).count(),
            self.plan.units,
            path.display()
        );
        Ok(())
    }
}

/// `segment --merge`: the rows of all shards in the order of one unsharded run (the annotation
/// files are already in place: each shard wrote its sessions').
pub(super) fn merge_segment(a: &SegmentArgs) -> anyhow::Result<(String, Vec<SegmentedSession>)> {
    let files: Vec<(PathBuf, SegmentShardFile)> = read_shard_files(
        &a.sharding,
        &a.dataset,
        "segment",
        |f: &SegmentShardFile| &f.header,
    )?;
    let dataset = files[0].1.header.dataset.clone();
    let mut rows: Vec<(usize, PathBuf, SegmentedSession)> = Vec::new();
    for (p, f) in files {
        rows.extend(f.rows.into_iter().map(|(k, r)| (k, p.clone(), r)));
    }
    rows.sort_by_key(|(k, _, _)| *k);
    for w in rows.windows(2) {
        if w[0].0 == w[1].0 {
            anyhow::bail!(
                "--merge: session {} is in both {} and {}",
                w[0].2.session,
                w[0].1.display(),
                w[1].1.display()
            );
        }
    }
    Ok((dataset, rows.into_iter().map(|(_, _, r)| r).collect()))
}
