//! The gesture-wise skill model (`pipeline::gesture_skill`) on hand-made trials: feature values
//! with known answers, a classifier that must separate levels by a per-gesture cue under nested
//! leave-one-user-out, and bad input (one level, one trial per surgeon, unseen gestures, no
//! gestures, no surgeon).

use surgemark::core::linalg::Matrix;
use surgemark::pipeline::gesture_skill::{
    Family, GestureFeatures, GestureSkillError, GestureSkillParams, GestureSpan, GestureTrial,
    leave_one_user_out,
};
use surgemark::pipeline::skill::ChannelLayout;
use surgemark::session::Skill;

fn channels() -> Vec<String> {
    let mut c = Vec::new();
    for arm in ["PSM1", "PSM2"] {
        for x in ["x", "y", "z"] {
            c.push(format!("/{arm}/measured_cp/pose.position.{x}"));
        }
    }
    c.push("/PSM1/jaw/measured_js/position[0]".to_string());
    c.push("/PSM2/jaw/measured_js/position[0]".to_string());
    c
}

/// A trial at 10 Hz: gestures (label, frames) back to back; in each, tip 1 moves along x at
/// `speed` m/s (0 = still), tip 2 stays, jaw 1 opens at `jaw` rad/s.
fn trial(id: &str, surgeon: &str, skill: Skill, parts: &[(&str, usize, f64, f64)]) -> GestureTrial {
    let n: usize = parts.iter().map(|p| p.1).sum();
    let mut data = Matrix::zeros(n, 8);
    let (mut x, mut j, mut r) = (0.0, 0.0, 0);
    let mut segments = Vec::new();
    for &(label, len, speed, jaw) in parts {
        segments.push(GestureSpan {
            label: label.to_string(),
            start: r,
            end: r + len,
        });
        for _ in 0..len {
            data.set(r, 0, x);
            data.set(r, 6, j);
            x += speed / 10.0;
            j += jaw / 10.0;
            r += 1;
        }
    }
    GestureTrial {
        id: id.to_string(),
        surgeon: Some(surgeon.to_string()),
        skill: Some(skill),
        data,
        rate_hz: 10.0,
        segments,
    }
}

#[test]
fn features_have_known_values() {
    // G1: 20 frames still; G2: 30 frames at 0.1 m/s with the jaw at 0.5 rad/s; G1 again, 10 still.
    let t = trial(
        "t",
        "A",
        Skill::Novice,
        &[
            ("G1", 20, 0.0, 0.0),
            ("G2", 30, 0.1, 0.5),
            ("G1", 10, 0.0, 0.0),
        ],
    );
    let f = GestureFeatures {
        vocab: vec!["G1".into(), "G2".into(), "G3".into()],
        layout: ChannelLayout::from_names(&channels()),
        families: Family::ALL.to_vec(),
    };
    let names = f.names();
    let v = f.extract(&t).expect("features");
    assert_eq!(v.len(), names.len());
    let get = |n: &str| {
        v[names
            .iter()
            .position(|m| m == n)
            .unwrap_or_else(|| panic!("{n}"))]
    };
    assert!((get("global:ln T") - 6.0f64.ln()).abs() < 1e-12);
    assert!((get("share:G1") - 0.5).abs() < 1e-12 && (get("share:G2") - 0.5).abs() < 1e-12);
    assert_eq!(
        get("share:G3"),
        0.0,
        "a gesture never performed has share 0"
    );
    assert!(
        get("duration:G3").is_nan() && get("speed:G3:tip1").is_nan(),
        "and is missing"
    );
    assert!((get("counts:G1") - 2.0f64.ln_1p()).abs() < 1e-12);
    assert!((get("counts:ln segments") - 3.0f64.ln()).abs() < 1e-12);
    // Mean ln duration of G1: (ln 2 + ln 1) / 2.
    assert!((get("duration:G1") - 0.5 * 2.0f64.ln()).abs() < 1e-12);
    // x is 0 up to row 20, then grows 0.01 a row up to 0.29 at row 49 and stays at 0.30: the
    // central differences are 0.05 m/s at rows 20 and 50 (half a step), 0.1 at rows 21…49.
    let g2: f64 = (29.0 * 0.1 + 0.05) / 30.0;
    assert!((get("speed:G2:tip1") - (g2 + 1e-4).ln()).abs() < 1e-12);
    // Tip 2 never moves: ln(0 + 1e-4).
    assert!((get("speed:G2:tip2") - 1e-4f64.ln()).abs() < 1e-12);
    // Path of G2 per occurrence: Σ speed / rate over its one occurrence.
    assert!((get("path:G2") - (g2 * 30.0 / 10.0 + 1e-4).ln()).abs() < 1e-12);
    // Idle: every G1 frame but row 50 (0.05 m/s); no G2 frame.
    assert!((get("idle:G2") - 0.0).abs() < 1e-12);
    assert!((get("idle:G1") - 29.0 / 30.0).abs() < 1e-12);
    assert!((get("global:idle share") - 29.0 / 60.0).abs() < 1e-12);
    // Relative speed: G2's tip speed over the trial's mean.
    let trial_mean: f64 = (29.0 * 0.1 + 2.0 * 0.05) / 60.0;
    assert!((get("relative_speed:G2") - (g2 / trial_mean + 1e-3).ln()).abs() < 1e-12);
    assert!((get("jaw:G2:jaw1") - ((29.0 * 0.5 + 0.25) / 30.0 + 1e-3f64).ln()).abs() < 1e-12);
}

/// 4 surgeons per level, 2 trials each. Experts' G2 takes 20 frames (others 50), novices' G3
/// 60 (others 25), with a little per-trial variation, everything else alike: each level differs
/// from the rest along a line (a one-vs-rest linear model needs that; with one cue ordered
/// E < I < N the middle level would not be linearly separable from the rest).
fn cohort() -> Vec<GestureTrial> {
    let mut out = Vec::new();
    for (li, (level, g2, g3)) in [
        (Skill::Expert, 20, 25),
        (Skill::Intermediate, 50, 25),
        (Skill::Novice, 50, 60),
    ]
    .into_iter()
    .enumerate()
    {
        for s in 0..4 {
            for k in 0..2 {
                let u = format!("{}{s}", ["E", "I", "N"][li]);
                let jitter = (s * 2 + k) % 3;
                out.push(trial(
                    &format!("{u}_{k}"),
                    &u,
                    level,
                    &[
                        ("G1", 15 + (s + k) % 4, 0.0, 0.0),
                        ("G2", g2 + jitter, 0.05, 0.2),
                        ("G3", g3 + (s * k) % 5, 0.02, 0.0),
                    ],
                ));
            }
        }
    }
    out
}

#[test]
fn nested_louo_separates_levels_by_gesture_durations() {
    let trials = cohort();
    for params in [GestureSkillParams::default(), GestureSkillParams::lda()] {
        let r = leave_one_user_out(&trials, &channels(), &params).expect("louo");
        assert_eq!(r.total, 24);
        assert_eq!(r.correct, 24, "{:?}", params.classifier);
        assert_eq!(r.folds.len(), 12, "one fold per surgeon");
        assert_eq!(r.per_surgeon().iter().map(|p| p.2).sum::<usize>(), 24);
        for (_, _, level, s) in &r.trials {
            // The winner's score is the largest, the drivers are sorted and one of them is a
            // G2 / G3 or global duration cue.
            assert_eq!(s.predicted, *level);
            assert!(s.margin() > 0.0);
            assert!(s.drivers.windows(2).all(|w| w[0].2 >= w[1].2));
            assert_eq!(s.drivers.len(), 3);
            assert!(
                s.drivers
                    .iter()
                    .any(|d| d.0.contains("G2") || d.0.contains("G3") || d.0.contains("ln T")),
                "{:?}",
                s.drivers
            );
        }
        // Every fold chose from the grid.
        assert!(r.folds.iter().all(|f| params.grid.contains(&f.1)));
    }
}

#[test]
fn a_task_with_one_level_is_an_error_naming_it() {
    let trials: Vec<GestureTrial> = cohort()
        .into_iter()
        .filter(|t| t.skill == Some(Skill::Novice))
        .collect();
    let refs: Vec<&GestureTrial> = trials.iter().collect();
    let e = GestureSkillParams::default()
        .fit(&refs, &channels())
        .expect_err("one level");
    assert!(
        matches!(e, GestureSkillError::OneLevel(Skill::Novice)),
        "{e}"
    );
    assert!(e.to_string().contains("at least two levels"));
}

#[test]
fn a_surgeon_with_one_trial_and_an_unseen_gesture_are_classified() {
    let mut trials = cohort();
    // Surgeon N3 keeps one trial; it also performs a gesture nobody else does.
    trials.retain(|t| t.id != "N3_1");
    let lone = trials.iter_mut().find(|t| t.id == "N3_0").expect("N3_0");
    lone.segments.push(GestureSpan {
        label: "G99".into(),
        start: lone.data.rows() - 5,
        end: lone.data.rows(),
    });
    let train: Vec<&GestureTrial> = trials.iter().filter(|t| t.id != "N3_0").collect();
    let m = GestureSkillParams::default()
        .fit(&train, &channels())
        .expect("fit");
    assert!(!m.features.vocab.contains(&"G99".to_string()));
    let lone = trials.iter().find(|t| t.id == "N3_0").expect("N3_0");
    let s = m.classify(lone).expect("classify");
    assert_eq!(s.predicted, Skill::Novice);
    assert_eq!(s.n_segments, 4);
    let r = leave_one_user_out(&trials, &channels(), &GestureSkillParams::default()).expect("louo");
    assert_eq!(r.total, 23);
    assert!(r.per_surgeon().iter().any(|(u, _, n)| u == "N3" && *n == 1));
}

#[test]
fn a_gesture_missing_from_a_trial_takes_the_training_mean() {
    let trials = cohort();
    let refs: Vec<&GestureTrial> = trials.iter().collect();
    let m = GestureSkillParams::default()
        .fit(&refs, &channels())
        .expect("fit");
    let mut t = trials[0].clone();
    t.segments.retain(|s| s.label != "G3");
    let x = m.features.extract(&t).expect("features");
    let z = m.scaler.transform(&x);
    let names = m.features.names();
    for (n, v) in names.iter().zip(&z) {
        if n.starts_with("duration:G3") || n.starts_with("speed:G3") {
            assert_eq!(*v, 0.0, "{n}");
        }
    }
    assert!(m.classify(&t).is_ok());
}

#[test]
fn bad_input_is_an_error() {
    let trials = cohort();
    let mut none = trials[0].clone();
    none.segments.clear();
    let refs = vec![&none, &trials[10]];
    assert!(matches!(
        GestureSkillParams::default().fit(&refs, &channels()),
        Err(GestureSkillError::NoGestures(id)) if id == "E0_0"
    ));
    let mut anon = trials.clone();
    anon[3].surgeon = None;
    assert!(matches!(
        leave_one_user_out(&anon, &channels(), &GestureSkillParams::default()),
        Err(GestureSkillError::NoSurgeon(_))
    ));
    let refs: Vec<&GestureTrial> = trials.iter().collect();
    assert!(matches!(
        GestureSkillParams::default().fit(&refs, &channels()[..6]),
        Err(GestureSkillError::Channels {
            expected: 6,
            got: 8,
            ..
        })
    ));
    let empty = GestureSkillParams {
        grid: vec![],
        ..GestureSkillParams::default()
    };
    assert!(matches!(
        empty.fit(&refs, &channels()),
        Err(GestureSkillError::EmptyGrid)
    ));
    assert!(matches!(
        GestureSkillParams::default().fit(&[], &channels()),
        Err(GestureSkillError::NoTrials)
    ));
    let bad_c = GestureSkillParams {
        grid: vec![-1.0],
        ..GestureSkillParams::default()
    };
    assert!(matches!(
        bad_c.fit(&refs, &channels()),
        Err(GestureSkillError::Svm(_))
    ));
    // Segments beyond the frames are clipped, not a panic.
    let mut long = trials[0].clone();
    long.segments[2].end += 1000;
    let m = GestureSkillParams::default()
        .fit(&refs, &channels())
        .expect("fit");
    assert!(m.classify(&long).is_ok());
}
