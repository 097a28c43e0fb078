//! The simulator as a proxy for the real JIGSAWS release, checked: the statistics of
//! `tests/fixtures/calibration/jigsaws_stats.json` (numbers only, printed by
//! `python3 scripts/calibrate/calibrate_sim.py /work/realdata/jigsaws` from a local copy of JIGSAWS, Gao et al.,
//! M2CAI 2014) computed from simulated trials by `simulate::calibration`, compared with stated tolerances.
//! docs/simulator-calibration.md tables every statistic, real against simulated, and what is left off.
//!
//! The simulated design mirrors the real one (2 experts, 2 intermediates, 4 novices, 5 trials each) over
//! several dataset seeds, each seed drawing new surgeons, so that per-level medians rest on more surgeons
//! than the real ones do. Only Suturing and Knot_Tying are compared: Needle_Passing is the held-out task of
//! issue #15 and chooses nothing.

use std::collections::BTreeMap;
use surgemark::simulate::Task;
use surgemark::simulate::calibration::{self, Quartiles, TaskStats};

const SEEDS: [u64; 3] = [1, 2, 3];

#[derive(serde::Deserialize)]
struct Fixture {
    tasks: BTreeMap<String, TaskStats>,
}

fn real(task: &str) -> TaskStats {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/calibration/jigsaws_stats.json"
    );
    let text = std::fs::read_to_string(path).expect("fixture is committed");
    let mut f: Fixture = serde_json::from_str(&text).expect("fixture parses");
    f.tasks.remove(task).expect("task in fixture")
}

fn simulated(task: Task) -> TaskStats {
    let trials = calibration::simulate_design(task, &SEEDS, 5);
    calibration::task_stats(task, &trials)
}

fn q(stats: &BTreeMap<String, BTreeMap<String, Option<Quartiles>>>, k: &str, l: &str) -> Quartiles {
    stats[k][l].unwrap_or_else(|| panic!("{k} {l} has values"))
}

/// Prints every statistic, real against simulated (the table of docs/simulator-calibration.md comes from it:
/// `cargo test --test all sim_calibration:: -- --nocapture`).
#[test]
fn print_comparison() {
    let mut all = BTreeMap::new();
    for (name, task) in [
        ("Suturing", Task::Suturing),
        ("Knot_Tying", Task::KnotTying),
    ] {
        let r = real(name);
        let s = simulated(task);
        all.insert(name, s.clone());
        eprintln!(
            "== {name}: {} real trials, {} simulated",
            r.trials, s.trials
        );
        for (g, per) in &r.gesture_duration_s {
            for l in ["E", "I", "N"] {
                let (Some(a), Some(Some(b))) = (per[l], s.gesture_duration_s.get(g).map(|p| p[l]))
                else {
                    eprintln!("{g} {l}: real {:?} sim none", per[l].map(|x| x.median));
                    continue;
                };
                eprintln!(
                    "{g} {l}: real {:.2} [{:.2} {:.2}] n {}  sim {:.2} [{:.2} {:.2}] n {}  ratio {:.2}",
                    a.median,
                    a.q25,
                    a.q75,
                    a.n,
                    b.median,
                    b.q25,
                    b.q75,
                    b.n,
                    b.median / a.median
                );
            }
        }
        for k in r.per_level.keys() {
            for l in ["E", "I", "N"] {
                let (a, b) = (q(&r.per_level, k, l), q(&s.per_level, k, l));
                eprintln!(
                    "{k} {l}: real {:.3} [{:.3} {:.3}]  sim {:.3} [{:.3} {:.3}]",
                    a.median, a.q25, a.q75, b.median, b.q25, b.q75
                );
            }
        }
        for (k, c) in &r.variance {
            let d = &s.variance[k];
            eprintln!(
                "var {k}: real bl {:.4} bs {:.4} ws {:.4} ratio {:?} | sim bl {:.4} bs {:.4} ws {:.4} ratio {:?} means {:?}",
                c.between_level,
                c.between_surgeon_within_level,
                c.within_surgeon,
                c.ratio,
                d.between_level,
                d.between_surgeon_within_level,
                d.within_surgeon,
                d.ratio,
                d.level_means
            );
        }
        eprintln!(
            "labelling real {:?}\n          sim {:?}",
            r.labelling, s.labelling
        );
        eprintln!(
            "sequence real {:?}\n         sim {:?}",
            r.sequence, s.sequence
        );
    }
    // SIM_STATS_OUT=FILE writes the simulated statistics in the fixture's shape, next to which
    // tests/fixtures/calibration/jigsaws_stats.json gives the table of docs/simulator-calibration.md.
    if let Ok(path) = std::env::var("SIM_STATS_OUT") {
        let v = serde_json::json!({ "seeds": SEEDS, "tasks": all });
        std::fs::write(&path, serde_json::to_string_pretty(&v).expect("serialises"))
            .expect("SIM_STATS_OUT is writable");
    }
}

/// Cells with fewer real instances than this are not compared: their real median rests on one or two
/// trials of one or two surgeons.
const MIN_REAL: usize = 9;

/// Knot tying only: its gesture paces are calibrated (src/simulate/tasks.rs). Suturing's gesture
/// durations are a known gap (docs/simulator-calibration.md): its paces broke the seed-314 test of
/// tests/pipeline_segmentation.rs and were left off.
fn check_expert_gestures(name: &str, r: &TaskStats, s: &TaskStats, bad: &mut Vec<String>) {
    for (g, per) in &r.gesture_duration_s {
        let Some(a) = per["E"].filter(|a| a.n >= MIN_REAL) else {
            continue;
        };
        let Some(b) = s.gesture_duration_s.get(g).and_then(|p| p["E"]) else {
            bad.push(format!("{name} {g} E: no simulated instance"));
            continue;
        };
        // A typical simulated expert gesture is a typical real one: its median lies inside the real
        // interquartile range (the real medians rest on 2 expert surgeons, so the quartiles, not the
        // median's digits, are what the data pin down).
        if !(a.q25..=a.q75).contains(&b.median) {
            bad.push(format!(
                "{name} {g} E: simulated median {:.2} s outside the real IQR [{:.2}, {:.2}]",
                b.median, a.q25, a.q75
            ));
        }
    }
}

fn check_trials(name: &str, r: &TaskStats, s: &TaskStats, bad: &mut Vec<String>) {
    let (re, se) = (
        q(&r.per_level, "labelled_s", "E"),
        q(&s.per_level, "labelled_s", "E"),
    );
    // Experts' labelled task time within ±20 % of the real median (the real experts' own quartiles span
    // −9 … +9 % in suturing and −5 … +7 % in knot tying around it; ±20 % allows for their being 2 people).
    if (se.median / re.median - 1.0).abs() > 0.2 {
        bad.push(format!(
            "{name}: expert labelled time {:.1} s against real {:.1} s",
            se.median, re.median
        ));
    }
    // (Novices against experts and the variance components are known gaps: docs/simulator-calibration.md.)
}

fn check_labelling(name: &str, r: &TaskStats, s: &TaskStats, bad: &mut Vec<String>) {
    let (rl, sl) = (&r.labelling, &s.labelling);
    // Labelling starts at once in most real trials (median first frame 6.5 and 26.5): within a factor of 4
    // of the real median (the real medians of the two tasks differ by 4), and never after frame 241
    // (8 s; the real release's latest start is frame 239).
    let (rm, sm) = (
        rl.first_labelled_frame.median,
        sl.first_labelled_frame.median,
    );
    if !(rm / 4.0..=rm * 4.0).contains(&sm) || sl.first_labelled_frame.max > 241.0 {
        bad.push(format!(
            "{name}: first labelled frame median {sm} max {}, real median {rm} max {}",
            sl.first_labelled_frame.max, rl.first_labelled_frame.max
        ));
    }
    // The unlabelled tail: real medians 0 and 62.5 frames; the simulated median within 1 s (30 frames) of
    // the real range of medians, and at most 951 frames (the real longest tail).
    let st = &sl.tail_frames;
    if st.median > 62.5 + 30.0 || st.max > 951.0 || st.min < 0.0 {
        bad.push(format!("{name}: tail frames {st:?}"));
    }
    // An internal unlabelled gap longer than 1 s: 0 of 38 and 1 of 36 real trials. Simulated in at most
    // 10 % of the trials (with 1 in 74 real trials, a rate of 10 % has probability < 0.1 %).
    let frac = sl.trials_with_gap_over_30_frames as f64 / s.trials as f64;
    if frac > 0.1 {
        bad.push(format!("{name}: {frac:.3} of the trials have a gap"));
    }
}

fn check_sequence(name: &str, r: &TaskStats, s: &TaskStats, bad: &mut Vec<String>) {
    let (rs, ss) = (&r.sequence, &s.sequence);
    let mut near = |fact: &str, tol: f64| {
        let (a, b) = (rs.facts[fact], ss.facts[fact]);
        if (a - b).abs() > tol {
            bad.push(format!(
                "{name}: {fact} simulated {b:.3}, real {a:.3} (± {tol})"
            ));
        }
    };
    // Every real trial of both tasks ends with G11.
    near("ends_G11", 0.0);
    if name == "Suturing" {
        // Fractions of trials: ± 0.1 (one real trial is 0.026 of 38; ± 4 trials). Counts per trial: ± 0.25
        // of a gesture (the real rates have standard errors of about 0.1).
        near("ends_G6_G11", 0.1);
        near("G4_per_trial", 0.25);
        // (G8 and G9 per trial are known gaps: docs/simulator-calibration.md.)
        // Segments per trial inside the real range, 17–29.
        let sp = &ss.segments_per_trial;
        if sp.min < rs.segments_per_trial.min || sp.max > rs.segments_per_trial.max {
            bad.push(format!("{name}: segments per trial {sp:?}"));
        }
    } else {
        near("G13_per_trial", 0.25);
        near("G15_per_trial", 0.25);
        // Median segments per trial within one of the real median (10).
        let (a, b) = (rs.segments_per_trial.median, ss.segments_per_trial.median);
        if (a - b).abs() > 1.0 {
            bad.push(format!("{name}: median segments per trial {b}, real {a}"));
        }
    }
}

#[test]
fn simulator_reproduces_the_real_release_within_tolerances() {
    let mut bad = Vec::new();
    for (name, task) in [
        ("Suturing", Task::Suturing),
        ("Knot_Tying", Task::KnotTying),
    ] {
        let (r, s) = (real(name), simulated(task));
        assert_eq!(
            s.trials,
            SEEDS.len() * 40,
            "{name}: every simulated trial reduces"
        );
        if task == Task::KnotTying {
            check_expert_gestures(name, &r, &s, &mut bad);
        }
        check_trials(name, &r, &s, &mut bad);
        check_labelling(name, &r, &s, &mut bad);
        check_sequence(name, &r, &s, &mut bad);
    }
    assert!(bad.is_empty(), "off the real release:\n{}", bad.join("\n"));
}

#[test]
fn the_statistics_of_a_known_trial() {
    use nalgebra::Vector3;
    use surgemark::session::Skill;
    use surgemark::simulate::calibration::TrialRecord;
    // 10 frames; the right tool moves 1 mm per frame (30 mm/s) on frames 3..8, the left stays still.
    let pos: Vec<Vector3<f64>> = (0..10)
        .map(|k| Vector3::new(1e-3 * (k.clamp(2, 7) as f64), 0.0, 0.0))
        .collect();
    let t = TrialRecord {
        surgeon: "A".into(),
        level: Skill::Expert,
        rows: 10,
        segments: vec![(2, 5, "G1".into()), (6, 8, "G11".into())],
        tools: [
            (pos, vec![0.5; 10]),
            (vec![Vector3::zeros(); 10], vec![-1.0; 10]),
        ],
    };
    let s = calibration::task_stats(Task::Suturing, &[t]);
    assert_eq!(s.labelling.first_labelled_frame.median, 3.0);
    assert_eq!(s.labelling.tail_frames.median, 2.0);
    assert_eq!(s.labelling.max_gap_frames.median, 1.0);
    assert_eq!(q(&s.gesture_duration_s, "G1", "E").median, 0.1);
    // Labelled frames 2..8: the steps to frames 3..7 each move 1 mm (30 mm/s).
    let speed = q(&s.per_level, "speed_PSM1", "E").median;
    assert!((speed - 30.0 * 5.0 / 5.0).abs() < 1e-9, "{speed}");
    assert_eq!(q(&s.per_level, "still_PSM2", "E").median, 1.0);
    assert_eq!(q(&s.per_level, "jaw_mean_PSM2", "E").median, -1.0);
    assert_eq!(s.sequence.facts["ends_G11"], 1.0);
    assert_eq!(s.sequence.facts["starts_G1"], 1.0);
}
