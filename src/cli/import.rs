//! `surgemark import jigsaws TASK_DIR --out DIR`: a JIGSAWS task folder to MCAP sessions, their manual surgeme
//! annotations (`<trial>.jigsaws.annotation.json`) and a dataset manifest, with a report of what was skipped and
//! why.

use crate::annotate::store;
use crate::session::dataset::{self, Entry, Generator, Manifest};
use crate::session::jigsaws::{self, GRS_ITEMS, Sides, TaskLoad};
use crate::session::load::hash_bytes;
use crate::session::mcap::write::{WriteOptions, write_session};
use anyhow::Context;
use clap::{Subcommand, ValueEnum};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SlaveSides {
    /// Decide from the data: the patient-side block whose speed correlates with the right master's is PSM1.
    Auto,
    /// Columns 58–76 are the right-hand slave (PSM1), as the JIGSAWS readme lists them.
    Readme,
    /// Columns 39–57 are the right-hand slave (PSM1).
    Swapped,
}

#[derive(Debug, Subcommand)]
pub enum ImportCommand {
    /// Import a JIGSAWS task folder (kinematics/AllGestures, transcriptions, meta_file) to MCAP + annotations.
    #[command(
        after_help = "Writes OUT/<trial>.mcap (dVRK topics: MTML, MTMR, PSM1 = right-hand slave, PSM2 = \
left-hand slave), OUT/<trial>.jigsaws.annotation.json (the manual surgeme transcription), OUT/manifest.json \
(task, surgeon = user letter, skill from the meta file, GRS scores) and OUT/import_report.txt. Trials that \
cannot be imported (empty or malformed kinematics, a transcription beyond the end of the kinematics, a video \
whose frame count shows it is not the recording the kinematics are from, ...) are skipped and listed with the \
reason."
    )]
    Jigsaws {
        task_dir: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Which patient-side column block is the right hand.
        #[arg(long, value_enum, default_value_t = SlaveSides::Auto)]
        sides: SlaveSides,
        /// Also import annotated trials whose video's frame count does not match their kinematics
        /// (by more than 2 s or 5 %), with a warning; without it they are skipped and listed.
        #[arg(long)]
        keep_mismatched: bool,
    },
    /// Import the tiers of an ELAN .eaf file as the tracks of a session's annotation.
    #[command(
        after_help = "Writes <session>.<annotator>.annotation.json next to the session. ELAN time 0 is the \
session's first timestamp. Tiers named `surgemes` / `force_states` (or with surgemark's linguistic types) become \
the surgeme and force-state tracks, tiers ending in `(auto)` automatic tracks, all others free tracks. Overlaps \
within a tier, times outside the session and malformed files are refused with the file, line and tier; labels \
outside a track's vocabulary are warnings. An existing annotation is replaced only with --force, and then kept \
in .backups/ next to it."
    )]
    Eaf {
        file: PathBuf,
        /// The session (.mcap) the annotation belongs to.
        #[arg(long)]
        session: PathBuf,
        /// Annotator name of the annotation written (default: $USER). Letters, digits, `-` and `_`.
        #[arg(long)]
        annotator: Option<String>,
        /// Replace an existing annotation (its old version is kept in .backups/).
        #[arg(long)]
        force: bool,
    },
    /// Write the annotation embedded in an MCAP file (made by `export mcap`) as an annotation file.
    #[command(
        after_help = "Writes <session>.<annotator>.annotation.json next to the session: by default FILE itself \
(the annotated copy is a session like any other), or --session, e.g. the original recording. The annotation \
comes from FILE's attachment *.annotation.json, or, when there is none that can be read, is rebuilt from its \
/surgemark/annotation/<annotator>/<track> topics. Segments outside the session are refused (nothing is written); \
labels outside a vocabulary and a --session that is not the recording FILE was copied from are warnings. An \
existing annotation is replaced only with --force, and then kept in .backups/ next to it."
    )]
    Mcap {
        file: PathBuf,
        /// The session to write the annotation for (default: FILE).
        #[arg(long)]
        session: Option<PathBuf>,
        /// Which embedded annotation (default: the only one); the file written is this annotator's.
        #[arg(long)]
        annotator: Option<String>,
        /// Replace an existing annotation (its old version is kept in .backups/).
        #[arg(long)]
        force: bool,
    },
    /// Import Label Studio's JSON export of tasks made by `export labelstudio` into the sessions' annotations.
    #[command(
        after_help = "Each task's data.session_id names its session under --dataset; its last annotation that \
was not cancelled becomes <session>.<annotator>.annotation.json next to the session (controls `surgemes` / \
`force_states` -> the surgeme and force-state tracks, other controls -> free tracks; predictions made by \
surgemark -> automatic tracks). Region times are seconds from the session's first timestamp. Overlapping \
regions of one control, times outside the session and malformed JSON are refused with file and place (nothing \
is written then); labels outside a vocabulary are warnings. Existing annotations are replaced only with --force, \
and then kept in .backups/ next to them."
    )]
    Labelstudio {
        file: PathBuf,
        /// The dataset folder (or session file) the tasks were exported from.
        #[arg(long)]
        dataset: PathBuf,
        /// Annotator name of the annotations written (default: $USER). Letters, digits, `-` and `_`.
        #[arg(long)]
        annotator: Option<String>,
        /// Replace existing annotations (their old versions are kept in .backups/).
        #[arg(long)]
        force: bool,
    },
}

pub fn run(c: ImportCommand) -> anyhow::Result<()> {
    match c {
        ImportCommand::Jigsaws {
            task_dir,
            out,
            sides,
            keep_mismatched,
        } => {
            let sides = match sides {
                SlaveSides::Auto => None,
                SlaveSides::Readme => Some(Sides::RightIsSecond),
                SlaveSides::Swapped => Some(Sides::RightIsFirst),
            };
            let report = import_jigsaws_with(&task_dir, &out, sides, keep_mismatched)?;
            print!("{report}");
            Ok(())
        }
        ImportCommand::Eaf {
            file,
            session,
            annotator,
            force,
        } => {
            let annotator = super::open::annotator_name(annotator);
            let o = super::import_eaf::import_eaf(&file, &session, &annotator, force)?;
            for w in &o.warnings {
                eprintln!("warning: {w}");
            }
            print!("{}", super::import_eaf::report(&file, &o));
            Ok(())
        }
        ImportCommand::Mcap {
            file,
            session,
            annotator,
            force,
        } => {
            let (o, load) = super::mcap_annotation::import_mcap(
                &file,
                session.as_deref(),
                annotator.as_deref(),
                force,
            )?;
            for w in load.iter().chain(&o.warnings) {
                eprintln!("warning: {w}");
            }
            print!("{}", super::mcap_annotation::import_report(&file, &o));
            Ok(())
        }
        ImportCommand::Labelstudio {
            file,
            dataset,
            annotator,
            force,
        } => {
            let annotator = super::open::annotator_name(annotator);
            let (outcomes, general) =
                super::labelstudio::import_labelstudio(&file, &dataset, &annotator, force)?;
            for w in general
                .iter()
                .chain(outcomes.iter().flat_map(|o| &o.warnings))
            {
                eprintln!("warning: {w}");
            }
            print!("{}", super::labelstudio::import_report(&file, &outcomes));
            Ok(())
        }
    }
}

/// Import a task folder into `out`; returns the report (also written to `out/import_report.txt`).
pub fn import_jigsaws(task_dir: &Path, out: &Path, sides: Option<Sides>) -> anyhow::Result<String> {
    import_jigsaws_with(task_dir, out, sides, false)
}

/// [`import_jigsaws`], keeping annotated trials whose video does not match their kinematics when
/// `keep_mismatched` ([`jigsaws::load_task_with`]).
pub fn import_jigsaws_with(
    task_dir: &Path,
    out: &Path,
    sides: Option<Sides>,
    keep_mismatched: bool,
) -> anyhow::Result<String> {
    let load = jigsaws::load_task_with(task_dir, sides, keep_mismatched)?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut manifest = Manifest::new(
        false,
        Some(Generator {
            name: "surgemark import jigsaws".into(),
            simulator_version: None,
            seed: None,
            protocol: None,
            source: Some(task_dir.display().to_string()),
        }),
    );
    for t in &load.trials {
        let path = out.join(format!("{}.mcap", t.name));
        // The file carries its task, surgeon and skill itself (metadata `surgemark.session`), not only the manifest.
        let mut session = t.session.clone();
        session.meta.task = Some(t.parsed.task_id());
        session.meta.surgeon = Some(t.parsed.user.clone());
        session.meta.skill = t.meta.as_ref().map(|m| m.skill);
        write_session(&session, &path, WriteOptions::default())
            .with_context(|| format!("cannot write {}", path.display()))?;
        let bytes =
            std::fs::read(&path).with_context(|| format!("cannot read back {}", path.display()))?;
        let hash = hash_bytes(&bytes);
        let mut annotations = Vec::new();
        if let Some(a) = &t.annotation {
            let mut a = a.clone();
            a.session_hash = hash.clone();
            let ap = store::annotation_path(&path, jigsaws::ANNOTATOR);
            store::save(&ap, &a, 1, 0, 0)?;
            annotations.push(dataset::relative(out, &ap));
        }
        let mut scores = BTreeMap::new();
        if let Some(m) = &t.meta {
            if m.grs_total.is_finite() {
                scores.insert("grs_total".to_string(), m.grs_total);
            }
            for (name, v) in GRS_ITEMS.iter().zip(&m.grs_items) {
                scores.insert(name.to_string(), *v);
            }
        }
        manifest.sessions.push(Entry {
            id: t.name.clone(),
            file: dataset::relative(out, &path),
            annotations,
            task: t.parsed.task_id(),
            surgeon: Some(t.parsed.user.clone()),
            skill: t.meta.as_ref().map(|m| m.skill),
            split: None,
            simulated: false,
            scores,
            metadata: BTreeMap::new(),
        });
    }
    dataset::write_manifest(out, &manifest)?;
    let report = report(&load, out, sides.is_some());
    let rp = out.join("import_report.txt");
    std::fs::write(&rp, &report).with_context(|| format!("cannot write {}", rp.display()))?;
    Ok(report)
}

fn report(load: &TaskLoad, out: &Path, forced: bool) -> String {
    let mut r = String::new();
    let annotated = load
        .trials
        .iter()
        .filter(|t| t.annotation.is_some())
        .count();
    let _ = writeln!(
        r,
        "imported {} trial(s) from {} to {} ({annotated} with a surgeme transcription); skipped {}",
        load.trials.len(),
        load.dir.display(),
        out.display(),
        load.skipped.len()
    );
    let which = match load.sides {
        Sides::RightIsSecond => "columns 58-76 -> PSM1 (right hand), 39-57 -> PSM2 (left hand)",
        Sides::RightIsFirst => "columns 39-57 -> PSM1 (right hand), 58-76 -> PSM2 (left hand)",
    };
    match (&load.evidence, forced) {
        (_, true) => {
            let _ = writeln!(r, "patient-side arms: {which} (as requested)");
        }
        (Some(e), false) => {
            let _ = writeln!(
                r,
                "patient-side arms: {which}, decided from the data: speed correlation over {} frames \
                 MTML~39-57 {:.3}, MTML~58-76 {:.3}, MTMR~39-57 {:.3}, MTMR~58-76 {:.3}",
                e.frames, e.corr[0][0], e.corr[0][1], e.corr[1][0], e.corr[1][1]
            );
        }
        (None, false) => {
            let _ = writeln!(
                r,
                "patient-side arms: {which} (no trial loaded, nothing to decide from)"
            );
        }
    }
    for w in &load.warnings {
        let _ = writeln!(r, "warning: {w}");
    }
    for s in &load.skipped {
        let _ = writeln!(r, "skipped {}: {}", s.trial, s.reason);
    }
    for t in &load.trials {
        for w in &t.warnings {
            let _ = writeln!(r, "note {}: {w}", t.name);
        }
    }
    r
}
