//! `surgemark dataset init DIR` and `surgemark dataset check DIR`: a manifest for a folder of recordings, and
//! its validation. The pairing, CSV and checks are [`crate::session::dataset_init`]; this module imports the
//! ELAN and Label Studio files found on the way and prints.

use crate::session::channel_map::ChannelMap;
use crate::session::dataset::{MANIFEST_FILE, write_manifest};
use crate::session::dataset_init::{self, find_recordings, plan, read_meta, summary_table};
use anyhow::bail;
use clap::{Args, Subcommand};
use std::path::{Path, PathBuf};

#[derive(Debug, Subcommand)]
pub enum DatasetCommand {
    /// Write DIR/manifest.json for the recordings (.mcap, .bag) under DIR, with their annotations.
    #[command(
        after_help = "Each recording <stem>.mcap/.bag is paired with the annotation files beside it \
(<stem>.<annotator>.annotation.json). An ELAN file beside a recording (<stem>.eaf, or <stem>.<annotator>.eaf) and \
a Label Studio JSON export in DIR are imported first (annotator `elan`, `labelstudio` or the one in the name) \
unless that annotation exists. --meta names a CSV with a header: the session column is `session`, `trial`, `id`, \
`file` or `stem` (the recording's file stem); `task`, `surgeon`, `skill` (expert/intermediate/novice or E/I/N) and \
`grs` are read by name, other columns are kept as metadata. Rows without a recording and recordings without a row \
are listed. The manifest is written atomically; an existing one needs --force. See docs/datasets.md."
    )]
    Init(InitArgs),
    /// Check DIR/manifest.json: missing files, duplicate ids, unknown skill names, sessions without annotations.
    Check(CheckArgs),
}

#[derive(Debug, Args)]
pub struct InitArgs {
    /// The folder of recordings.
    pub dir: PathBuf,
    /// Metadata CSV (task, surgeon, skill, GRS per session).
    #[arg(long)]
    pub meta: Option<PathBuf>,
    /// Task of the sessions whose CSV row names none (default: the recording's folder name).
    #[arg(long)]
    pub task: Option<String>,
    /// Channel map (TOML) naming the lab's own topics for the feature groups; checked against the recordings
    /// and recorded in the manifest (copied into DIR when it is outside). See docs/datasets.md.
    #[arg(long)]
    pub channel_map: Option<PathBuf>,
    /// Replace an existing manifest.json.
    #[arg(long)]
    pub force: bool,
}

#[derive(Debug, Args)]
pub struct CheckArgs {
    /// The dataset folder (or its manifest file).
    pub dir: PathBuf,
}

pub fn run(c: DatasetCommand) -> anyhow::Result<()> {
    match c {
        DatasetCommand::Init(a) => {
            print!(
                "{}",
                init(
                    &a.dir,
                    a.meta.as_deref(),
                    a.task.as_deref(),
                    a.channel_map.as_deref(),
                    a.force
                )?
            );
            Ok(())
        }
        DatasetCommand::Check(a) => {
            let findings = dataset_init::check(&a.dir);
            for f in &findings {
                println!("{f}");
            }
            if !findings.is_empty() {
                bail!(
                    "{} problems in the manifest of {}",
                    findings.len(),
                    a.dir.display()
                );
            }
            println!("{}: the manifest is fine", a.dir.display());
            Ok(())
        }
    }
}

/// The channel map's path relative to `dir`: as it is when inside `dir`, else copied (atomically) to
/// `dir/<its file name>`, refusing to replace a different file of that name.
fn place_channel_map(dir: &Path, file: &Path) -> anyhow::Result<PathBuf> {
    use anyhow::Context as _;
    use std::io::Write as _;
    let abs_dir = dir
        .canonicalize()
        .with_context(|| format!("cannot resolve {}", dir.display()))?;
    let abs = file
        .canonicalize()
        .with_context(|| format!("cannot resolve {}", file.display()))?;
    if let Ok(rel) = abs.strip_prefix(&abs_dir) {
        return Ok(crate::session::dataset::relative(Path::new(""), rel));
    }
    let name = abs
        .file_name()
        .with_context(|| format!("{} has no file name", file.display()))?;
    let dest = dir.join(name);
    let bytes = std::fs::read(&abs).with_context(|| format!("cannot read {}", abs.display()))?;
    if dest.exists() {
        if std::fs::read(&dest).ok().as_deref() == Some(bytes.as_slice()) {
            return Ok(PathBuf::from(name));
        }
        bail!(
            "{} exists and differs from {}: move the channel map into {} or remove the old one",
            dest.display(),
            file.display(),
            dir.display()
        );
    }
    let mut tmp = tempfile::NamedTempFile::new_in(dir)
        .with_context(|| format!("cannot write in {}", dir.display()))?;
    tmp.write_all(&bytes)
        .and_then(|_| tmp.as_file().sync_all())
        .with_context(|| format!("cannot write {}", dest.display()))?;
    tmp.persist(&dest)
        .with_context(|| format!("cannot write {}", dest.display()))?;
    Ok(PathBuf::from(name))
}

/// Import what is beside the recordings, write the manifest and return the report.
pub fn init(
    dir: &Path,
    meta: Option<&Path>,
    task: Option<&str>,
    channel_map: Option<&Path>,
    force: bool,
) -> anyhow::Result<String> {
    use std::fmt::Write as _;
    let manifest_path = dir.join(MANIFEST_FILE);
    if manifest_path.exists() && !force {
        bail!(
            "{} exists: pass --force to replace it (or check it with `surgemark dataset check {}`)",
            manifest_path.display(),
            dir.display()
        );
    }
    let recordings = find_recordings(dir)?;
    // The CSV is read before anything is imported: a bad CSV leaves every file as it was.
    let table = meta.map(read_meta).transpose()?;
    // So is the channel map, against every recording.
    let map = match channel_map {
        Some(f) => {
            let m = ChannelMap::load(f).map_err(dataset_init::InitError::from)?;
            dataset_init::check_channel_map(&m, &recordings)?;
            Some(m)
        }
        None => None,
    };
    let mut r = String::new();
    for line in crate::session::annotation_import::import_beside(dir, &recordings)? {
        writeln!(r, "{line}")?;
    }
    let mut p = plan(dir, &recordings, table.as_ref(), task)?;
    if let (Some(f), Some(m)) = (channel_map, &map) {
        let rel = place_channel_map(dir, f)?;
        writeln!(
            r,
            "channel map {}: {} entries{}",
            rel.display(),
            m.entries.len(),
            if m.builtin {
                ", then the built-in dVRK / CRTK names"
            } else {
                ""
            }
        )?;
        p.manifest.channel_map = Some(rel);
    }
    if let Some(t) = &table {
        for (line, s) in &p.rows_without_recording {
            writeln!(
                r,
                "{}:{line}: session {s:?} has no recording under {}",
                t.path.display(),
                dir.display()
            )?;
        }
        for f in &p.recordings_without_row {
            writeln!(
                r,
                "{}: no row in {} (task, surgeon and skill unknown)",
                f.display(),
                t.path.display()
            )?;
        }
    }
    write_manifest(dir, &p.manifest)?;
    let annotated = p
        .manifest
        .sessions
        .iter()
        .filter(|e| !e.annotations.is_empty())
        .count();
    writeln!(
        r,
        "wrote {}: {} sessions, {annotated} annotated",
        manifest_path.display(),
        p.manifest.sessions.len()
    )?;
    r.push_str(&summary_table(&p.manifest));
    Ok(r)
}
