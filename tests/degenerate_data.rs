//! Real-world numerics through the whole program: JIGSAWS task folders (the text layout `train`,
//! `segment`, `evaluate` and `table1` read directly) with constant channels, NaN / ±∞ samples, a
//! channel without any finite sample, a gesture seen once, a surgeon with one trial and a task with
//! one skill level, run through the four commands and through a retrain in the TUI. Each gives its
//! documented fallback or a named error, never a panic (docs/robustness.md lists them). The folders
//! are written here from a seeded generator: they are made-up motion in the JIGSAWS layout, not
//! recordings.

use crate::tui_support;

use assert_cmd::Command;
use proptest::prelude::*;
use ratatui::Terminal;
use ratatui::backend::TestBackend;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use surgemark::annotate::SURGEME_TRACK;
use surgemark::annotate::vocab::Vocabularies;
use surgemark::keymap::Keymap;
use surgemark::session::dataset::load_dataset;
use surgemark::train::retrain::AUTO_SURGEME_TRACK;
use surgemark::tui::app::{App, Config, Effect, Event, Opened};
use surgemark::tui::ml::{RetrainKind, TrainerState};
use surgemark::tui::theme::Theme;
use surgemark::tui::view;
use tui_support::{press, run_jobs};

/// What is wrong with a generated task folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Defect {
    /// The right patient-side arm (columns 58–76) and the left master's gripper never move.
    ConstantChannels,
    /// Every value of every trial is 0.5.
    AllConstant,
    /// NaN, +∞ and −∞ scattered over four trials (a few samples each, one at the very start, three
    /// at the very end).
    NonFinite,
    /// One column of Suturing_B002 is NaN from start to end.
    NonFiniteColumn,
    /// Suturing_B001's fifth gesture is G9, a gesture no other trial has.
    GestureSeenOnce,
    /// The last surgeon (G) has one trial.
    SurgeonWithOneTrial,
    /// Every trial is an expert's.
    OneSkillLevel,
}

const ALL: [Defect; 7] = [
    Defect::ConstantChannels,
    Defect::AllConstant,
    Defect::NonFinite,
    Defect::NonFiniteColumn,
    Defect::GestureSeenOnce,
    Defect::SurgeonWithOneTrial,
    Defect::OneSkillLevel,
];

/// SplitMix64: a seeded generator for the made-up motion.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn uniform(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform().max(1e-300), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

struct Trial {
    name: String,
    level: char,
    rows: Vec<[f64; 76]>,
    /// (first frame, last frame, gesture), frames from 1 as in the release.
    gestures: Vec<(usize, usize, String)>,
}

/// A suturing-like gesture sequence: G1 G5 G8, three throws of G2 G3 G6 G4, G11.
fn template() -> Vec<String> {
    let mut g: Vec<&str> = vec!["G1", "G5", "G8"];
    for _ in 0..3 {
        g.extend(["G2", "G3", "G6", "G4"]);
    }
    g.push("G11");
    g.into_iter().map(String::from).collect()
}

/// One trial: each gesture 30–60 frames (×1.5 for non-experts) of a per-gesture oscillation in
/// every column plus noise, 10 unlabelled frames at the end.
fn trial(rng: &mut Rng, name: String, level: char) -> Trial {
    let mut gestures = Vec::new();
    let mut f = 1;
    for g in template() {
        let n = ((30.0 + 30.0 * rng.uniform()) * if level == 'E' { 1.0 } else { 1.5 }) as usize;
        gestures.push((f, f + n - 1, g));
        f += n;
    }
    let n = f - 1 + 10;
    let mut rows = vec![[0.0; 76]; n];
    for (s, e, g) in &gestures {
        let gi: f64 = g[1..].parse().expect("G<number>");
        for (i, row) in rows.iter_mut().enumerate().take(*e).skip(s - 1) {
            let t = i as f64 / 30.0;
            for (c, v) in row.iter_mut().enumerate() {
                *v = (t * (0.5 + 0.1 * gi) + c as f64).sin() * 0.01 * gi + 1e-3 * rng.normal();
            }
        }
    }
    Trial {
        name,
        level,
        rows,
        gestures,
    }
}

/// The trials of six surgeons B…G (levels E E I N N I), two each, with `defects` applied.
fn trials(seed: u64, defects: &[Defect]) -> Vec<Trial> {
    let mut rng = Rng(seed);
    let mut out = Vec::new();
    for (u, level) in "BCDEFG".chars().zip("EEINNI".chars()) {
        for k in 1..=2 {
            out.push(trial(&mut rng, format!("Suturing_{u}00{k}"), level));
        }
    }
    for d in defects {
        match d {
            Defect::ConstantChannels => {
                for t in &mut out {
                    for r in &mut t.rows {
                        r[57..76].fill(0.25);
                        r[37] = 0.1;
                    }
                }
            }
            Defect::AllConstant => {
                for t in &mut out {
                    for r in &mut t.rows {
                        r.fill(0.5);
                    }
                }
            }
            Defect::NonFinite => {
                for r in &mut out[0].rows[5..9] {
                    r[38..41].fill(f64::NAN);
                }
                out[1].rows[0][40] = f64::NAN;
                out[2].rows[3][50] = f64::INFINITY;
                out[3].rows[7][45] = f64::NEG_INFINITY;
                let n = out[3].rows.len();
                for r in &mut out[3].rows[n - 3..] {
                    r[45] = f64::NAN;
                }
            }
            Defect::NonFiniteColumn => {
                for r in &mut out[1].rows {
                    r[40] = f64::NAN;
                }
            }
            Defect::GestureSeenOnce => out[0].gestures[4].2 = "G9".into(),
            Defect::SurgeonWithOneTrial => {
                out.pop();
            }
            Defect::OneSkillLevel => {
                for t in &mut out {
                    t.level = 'E';
                }
            }
        }
    }
    out
}

/// Write the trials as a JIGSAWS task folder `dir/Suturing` (kinematics/AllGestures, transcriptions,
/// meta file; numbers formatted as the release does, non-finite values as `nan` / `inf` / `-inf`).
fn write_folder(dir: &Path, trials: &[Trial]) -> PathBuf {
    let root = dir.join("Suturing");
    let kin = root.join("kinematics/AllGestures");
    let tra = root.join("transcriptions");
    std::fs::create_dir_all(&kin).unwrap();
    std::fs::create_dir_all(&tra).unwrap();
    let mut meta = String::new();
    for t in trials {
        let mut k = String::new();
        for r in &t.rows {
            for v in r {
                let _ = write!(k, "   {v:.7}");
            }
            k.push('\n');
        }
        std::fs::write(kin.join(format!("{}.txt", t.name)), k).unwrap();
        let mut g = String::new();
        for (s, e, l) in &t.gestures {
            let _ = writeln!(g, "{s} {e} {l} ");
        }
        std::fs::write(tra.join(format!("{}.txt", t.name)), g).unwrap();
        let _ = writeln!(meta, "{}\t{}\t20\t3\t3\t3\t3\t3\t3", t.name, t.level);
    }
    std::fs::write(root.join("meta_file_Suturing.txt"), meta).unwrap();
    root
}

struct Run {
    code: i32,
    stdout: String,
    stderr: String,
}

fn run(args: &[&str], folder: &Path) -> Run {
    let out = Command::cargo_bin("surgemark")
        .unwrap()
        .args(args)
        .arg(folder)
        .output()
        .unwrap();
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// The commands every folder goes through.
const COMMANDS: [&[&str]; 5] = [
    &["train"],
    &["segment"],
    &["evaluate", "--protocol", "louo", "--segmenters", "quick"],
    &["table1"],
    &["table1", "--skill", "paper"],
];

/// Run every command; none may panic, and a failure is one `error:` line naming what failed.
fn run_all(folder: &Path) -> Vec<Run> {
    COMMANDS
        .iter()
        .map(|c| {
            let r = run(c, folder);
            assert!(
                !r.stderr.contains("panicked"),
                "{c:?} panicked on {}:\n{}",
                folder.display(),
                r.stderr
            );
            assert!(
                r.code == 0 || (r.code == 1 && r.stderr.lines().any(|l| l.starts_with("error: "))),
                "{c:?} on {}: exit {}\n{}",
                folder.display(),
                r.code,
                r.stderr
            );
            r
        })
        .collect()
}

/// Every defect alone: all four commands succeed, with the fallback each one documents.
#[test]
fn each_defect_gives_its_documented_fallback_in_train_segment_evaluate_and_table1() {
    for d in ALL {
        let dir = tempfile::tempdir().unwrap();
        let folder = write_folder(dir.path(), &trials(7, &[d]));
        let runs = run_all(&folder);
        for (c, r) in COMMANDS.iter().zip(&runs) {
            assert_eq!(r.code, 0, "{d:?}: {c:?} failed:\n{}", r.stderr);
        }
        let [train, segment, evaluate, gesture, hmm] = &runs[..] else {
            unreachable!()
        };
        let saved = folder.join(".surgemark/models/suturing-segmentation.json");
        assert!(saved.is_file(), "{d:?}: the segmenter is saved");
        let trained = std::fs::read_to_string(&saved).unwrap();
        assert!(trained.contains("G2"), "{d:?}");
        match d {
            Defect::NonFinite => {
                for r in &runs {
                    assert!(
                        r.stderr.contains(
                            "Suturing_B001: 12 non-finite samples (NaN or infinite) in 3 channels"
                        ) && r.stderr.contains(
                            "Suturing_C002: 16 non-finite samples (NaN or infinite) in 4 channels"
                        ) && r.stderr.contains("interpolate them"),
                        "{}",
                        r.stderr
                    );
                }
                assert!(evaluate.stdout.contains("Suturing_B001 "));
            }
            Defect::NonFiniteColumn => {
                for r in &runs {
                    assert!(
                        r.stderr.contains("skipped Suturing_B002: ")
                            && r.stderr.contains("has no finite sample"),
                        "{}",
                        r.stderr
                    );
                }
                // The trial is left out; the others are evaluated.
                assert!(!evaluate.stdout.contains("Suturing_B002 "));
                assert!(evaluate.stdout.contains("Suturing_B001 "));
                assert!(gesture.stdout.contains("/11)"), "{}", gesture.stdout);
            }
            Defect::GestureSeenOnce => {
                let g9 = evaluate
                    .stdout
                    .lines()
                    .find(|l| l.trim_start().starts_with("G9 "))
                    .unwrap_or_else(|| panic!("a G9 row:\n{}", evaluate.stdout));
                assert!(g9.contains("support"), "{g9}");
            }
            Defect::SurgeonWithOneTrial => {
                let row = evaluate
                    .stdout
                    .lines()
                    .find(|l| l.starts_with("Suturing_G001 "))
                    .expect("the surgeon with one trial is evaluated");
                assert!(row.ends_with("held out"), "{row}");
                assert!(!evaluate.stdout.contains("Suturing_G002"));
            }
            Defect::OneSkillLevel => {
                assert!(
                    gesture.stderr.contains("one skill level only (expert)"),
                    "{}",
                    gesture.stderr
                );
                assert!(
                    hmm.stderr
                        .contains("every trial is expert: the skill HMMs have one level"),
                    "{}",
                    hmm.stderr
                );
                // No accuracy is claimed: with one level it would be 100 % by construction.
                assert!(!hmm.stdout.contains("skill accuracy"), "{}", hmm.stdout);
                assert!(
                    train.stderr.contains("skill HMMs (expert "),
                    "{}",
                    train.stderr
                );
            }
            Defect::ConstantChannels | Defect::AllConstant => {
                assert!(
                    segment.stdout.contains("automatic segments"),
                    "{}",
                    segment.stdout
                );
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 6, failure_persistence: None, ..ProptestConfig::default() })]

    /// Any combination of the defects, any seed: no command panics, each succeeds or fails with a
    /// named error, and a trial left out is always named.
    #[test]
    fn any_combination_of_defects_never_panics(
        seed in 0u64..1_000_000,
        mask in 1u8..(1 << ALL.len()),
    ) {
        let defects: Vec<Defect> = ALL
            .iter()
            .enumerate()
            .filter(|(k, _)| mask & (1 << k) != 0)
            .map(|(_, d)| *d)
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let folder = write_folder(dir.path(), &trials(seed, &defects));
        let runs = run_all(&folder);
        if defects.contains(&Defect::NonFiniteColumn) {
            prop_assert!(runs[0].stderr.contains("skipped Suturing_B002: "), "{}", runs[0].stderr);
        }
        if defects.contains(&Defect::NonFinite) {
            prop_assert!(runs[0].stderr.contains("non-finite sample"), "{}", runs[0].stderr);
        }
    }
}

/// The TUI on each folder: the first trial open, `R` retrains everything (then the held-out job
/// follows), the review panel opens and the screen draws. The automatic track appears; the review
/// panel reports the fallbacks instead of failing.
#[test]
fn the_tui_retrains_and_reviews_each_defective_folder() {
    for d in ALL {
        let dir = tempfile::tempdir().unwrap();
        let folder = write_folder(dir.path(), &trials(11, &[d]));
        let loaded = load_dataset(&folder, None, &mut |_, _| {
            std::ops::ControlFlow::Continue(())
        })
        .expect("the folder loads");
        let item = &loaded.items[0];
        let config = Config {
            annotator: "tester".into(),
            dataset: Some(folder.clone()),
            ..Config::default()
        };
        let mut app = App::new(
            Keymap::default_keymap(),
            Theme::colored(),
            Vocabularies::builtin(),
            config,
            vec![item.path.clone()],
        );
        app.update(Event::Resize(120, 40));
        let start = app.start();
        let mut opened = Opened::new((*item.session).clone(), "tester");
        let mut gt = item
            .truth
            .as_ref()
            .and_then(|a| a.track(SURGEME_TRACK))
            .expect("the transcription")
            .clone();
        gt.name = format!("jigsaws:{SURGEME_TRACK}");
        gt.read_only = true;
        opened.read_only_tracks.push(gt);
        app.update(Event::Loaded {
            session: 0,
            result: Ok(Box::new(opened)),
        });
        let mut state = TrainerState::new(Some(folder.clone()), "tester", Vocabularies::builtin());
        if let Some(req) = start.into_iter().find_map(|e| match e {
            Effect::StartRetrain(r) => Some(r),
            _ => None,
        }) {
            assert_eq!(req.kind, RetrainKind::LoadSaved);
            run_jobs(&mut app, &mut state, req);
        }
        let req = press(&mut app, "R")
            .into_iter()
            .find_map(|e| match e {
                Effect::StartRetrain(r) => Some(r),
                _ => None,
            })
            .expect("R starts a retrain");
        let messages = run_jobs(&mut app, &mut state, req);
        let joined = messages.join(" | ");
        assert!(messages[0].contains("tasks refitted"), "{d:?}: {joined}");
        assert!(
            messages
                .iter()
                .any(|m| m.contains("held-out automatic tracks")),
            "{d:?}: the held-out job ran: {joined}"
        );
        let doc = app.doc().expect("doc");
        let auto = doc
            .read_only_tracks
            .iter()
            .find(|t| t.name == AUTO_SURGEME_TRACK)
            .unwrap_or_else(|| panic!("{d:?}: an automatic track"));
        assert!(!auto.segments.is_empty(), "{d:?}");
        press(&mut app, "v");
        assert!(app.ml.review_open);
        let review = app.ml.review.join("\n");
        assert!(review.contains("POOLED"), "{d:?}: {review}");
        if d == Defect::OneSkillLevel {
            assert!(review.contains("one skill level"), "{d:?}: {review}");
        }
        let mut term = Terminal::new(TestBackend::new(120, 40)).unwrap();
        term.draw(|f| view::draw(f, &app)).unwrap();
        let screen: String = term
            .backend()
            .buffer()
            .content()
            .iter()
            .map(|c| c.symbol())
            .collect();
        assert!(screen.contains("review"), "{d:?}");
    }
}
