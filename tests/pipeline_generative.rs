//! The surgeme generative model (paper 000 §III-A…C, §IV): template mapping, DTW-GMR and its
//! no-DTW ablation, the per-surgeme cache, on hand-built trials and on simulated expert trials.
use std::ops::ControlFlow;
use surgemark::annotate::vocab::Vocabularies;
use surgemark::core::linalg::Matrix;
use surgemark::core::progress::Progress;
use surgemark::pipeline::generative::*;
use surgemark::session::dataset::Split;
use surgemark::simulate::{self, Task, protocol};
use surgemark::train::store::ModelCache;

const RATE: f64 = 30.0;

/// The shape of surgeme `h` on channel `c` at local time τ ∈ [0, 1] (continuous across surgemes:
/// every shape starts and ends at the previous one's end value).
fn shape(h: usize, c: usize, tau: f64) -> f64 {
    let base = h as f64 + c as f64 * 0.5;
    base + tau + 0.3 * (std::f64::consts::PI * tau).sin() * if c == 0 { 1.0 } else { -1.0 }
}

/// A trial of surgemes `labels` lasting `durs` seconds each; each surgeme's shape is traversed
/// with a warp τ^γ (γ per trial) plus deterministic small noise.
fn trial(id: &str, labels: &[&str], durs: &[f64], gamma: f64, noise: f64) -> GenTrial {
    let mut times = Vec::new();
    let mut rows: Vec<[f64; 2]> = Vec::new();
    let mut segments = Vec::new();
    let mut t0 = 0.0;
    let mut k = 0usize;
    for (h, (&l, &d)) in labels.iter().zip(durs).enumerate() {
        let n = (d * RATE).round() as usize;
        let start = (t0 * 1e9) as i64;
        for i in 0..n {
            let tau = (i as f64 / (n - 1) as f64).powf(gamma);
            let e = noise * ((k as f64 * 1.7).sin() + (k as f64 * 0.37).cos());
            rows.push([shape(h, 0, tau) + e, shape(h, 1, tau) - e]);
            times.push(((t0 + i as f64 / RATE) * 1e9) as i64);
            k += 1;
        }
        t0 += n as f64 / RATE;
        segments.push((l.to_string(), start, (t0 * 1e9) as i64));
    }
    GenTrial {
        id: id.to_string(),
        times_ns: times,
        data: Matrix::from_rows(&rows).expect("rows"),
        channels: vec!["/a/x".into(), "/a/y".into()],
        segments,
    }
}

fn synthetic() -> Vec<GenTrial> {
    let l = ["A", "B", "C"];
    vec![
        trial("t1", &l, &[2.0, 3.0, 2.5], 1.0, 0.01),
        trial("t2", &l, &[2.4, 2.6, 3.0], 0.8, 0.01),
        trial("t3", &l, &[1.8, 3.4, 2.2], 1.25, 0.01),
        trial("t4", &l, &[2.2, 3.1, 2.7], 0.9, 0.01),
        trial("t5", &l, &[2.1, 2.9, 2.4], 1.1, 0.01),
    ]
}

/// Identical noiseless demonstrations of `labels` (2 s each), each shifted by its own offset on
/// every channel (a surgeon's workspace offset).
fn offset_trials(labels: &[&str], offsets: &[f64]) -> Vec<GenTrial> {
    offsets
        .iter()
        .enumerate()
        .map(|(k, o)| {
            let mut t = trial(&format!("t{k}"), labels, &[2.0, 2.0, 2.0], 1.0, 0.0);
            for i in 0..t.data.rows() {
                t.data.row_mut(i).iter_mut().for_each(|v| *v += o);
            }
            t
        })
        .collect()
}

fn fixed(k: usize) -> GenerativeParams {
    GenerativeParams {
        components: Components::Fixed(k),
        ..Default::default()
    }
}

#[test]
fn reproduction_follows_the_expert_mean_on_a_synthetic_case() {
    let trials = synthetic();
    for dtw in [true, false] {
        let params = GenerativeParams { dtw, ..fixed(6) };
        let m = fit_generative(&trials, &["A", "B", "C"], &params, None, &mut quiet).expect("fit");
        let r = &m.reproduction;
        assert_eq!(r.dtw, dtw);
        assert_eq!(r.labels, ["A", "B", "C"]);
        assert_eq!(r.channels, ["/a/x", "/a/y"]);
        // Median durations 2.1, 3.0, 2.5 s.
        let b = &r.boundaries_s;
        for (x, e) in b.iter().zip([0.0, 2.1, 5.1, 7.6]) {
            assert!((x - e).abs() < 1e-9, "boundaries {b:?}");
        }
        assert_eq!(r.mean.rows(), r.time_s.len());
        assert_eq!(r.std.rows(), r.time_s.len());
        assert_eq!(r.mean.cols(), 2);
        // Inside each surgeme (away from the blended boundaries) the mean follows the experts:
        // without DTW the mean of the five warped shapes at the same local time; with DTW the
        // shape on the time axis of the surgeme's reference (median-duration) instance.
        let gammas = [
            ("t1", 1.0),
            ("t2", 0.8),
            ("t3", 1.25),
            ("t4", 0.9),
            ("t5", 1.1),
        ];
        let mut worst: f64 = 0.0;
        for (i, &t) in r.time_s.iter().enumerate() {
            let h = (0..3).find(|&h| t >= b[h] && t < b[h + 1]).unwrap_or(2);
            let tau = (t - b[h]) / (b[h + 1] - b[h]);
            if !(0.15..=0.85).contains(&tau) {
                continue;
            }
            let reference = &m.surgemes[h].reference;
            let g_ref = gammas
                .iter()
                .find(|g| g.0 == reference)
                .expect("reference")
                .1;
            for c in 0..2 {
                let expected = if dtw {
                    shape(h, c, tau.powf(g_ref))
                } else {
                    gammas
                        .iter()
                        .map(|g| shape(h, c, tau.powf(g.1)))
                        .sum::<f64>()
                        / 5.0
                };
                worst = worst.max((r.mean.get(i, c) - expected).abs());
            }
            assert!(r.std.get(i, 0) > 0.0 && r.std.get(i, 0) < 0.5);
        }
        eprintln!("dtw {dtw}: worst deviation {worst}");
        assert!(worst < 0.04, "dtw {dtw}: worst deviation {worst}");
        assert!(m.report.lines().is_empty(), "{:?}", m.report.lines());
    }
}

#[test]
fn template_mapping_reports_extra_and_missing_surgemes() {
    let mut trials = synthetic();
    // t2 lacks B, t3 has an extra X inside; nobody supplies D.
    trials[1] = trial("t2", &["A", "C"], &[2.4, 3.0], 1.0, 0.01);
    trials[2] = trial(
        "t3",
        &["A", "X", "B", "C"],
        &[1.8, 0.5, 3.4, 2.2],
        1.0,
        0.01,
    );
    let m =
        fit_generative(&trials, &["A", "B", "C", "D"], &fixed(3), None, &mut quiet).expect("fit");
    let t2 = m
        .report
        .trials
        .iter()
        .find(|t| t.trial == "t2")
        .expect("t2");
    assert_eq!(t2.missing, [(1, "B".to_string()), (3, "D".to_string())]);
    let t3 = m
        .report
        .trials
        .iter()
        .find(|t| t.trial == "t3")
        .expect("t3");
    assert_eq!(t3.extra, ["X"]);
    assert_eq!(m.report.unsupplied, [(3, "D".to_string())]);
    let b = m.surgemes.iter().find(|s| s.label == "B").expect("B");
    assert_eq!(b.trials, ["t1", "t3", "t4", "t5"]);
    assert_eq!(m.surgemes.len(), 3);
    assert_eq!(m.reproduction.labels, ["A", "B", "C"]);
    assert_eq!(m.reproduction.boundaries_s.len(), 4);
    let lines = m.report.lines();
    assert!(
        lines.iter().any(|l| l.starts_with("t2: missing B@1 D@3")),
        "{lines:?}"
    );
    assert!(
        lines.iter().any(|l| l.contains("no trial supplies D@3")),
        "{lines:?}"
    );
}

#[test]
fn quick_retrain_refits_only_the_changed_surgeme() {
    let mut trials = synthetic();
    let params = fixed(3);
    let tpl = ["A", "B", "C"];
    let mut cache = ModelCache::new();
    let first = fit_generative(&trials, &tpl, &params, Some(&mut cache), &mut quiet).expect("fit");
    assert_eq!(cache.counts(), (0, 3));
    let again = fit_generative(&trials, &tpl, &params, Some(&mut cache), &mut quiet).expect("fit");
    assert_eq!(cache.counts(), (3, 3));
    assert_eq!(first, again);
    // Change t4's data inside its surgeme B only.
    cache.reset_counts();
    let (_, a, b) = trials[3].segments[1].clone();
    for i in 0..trials[3].times_ns.len() {
        let t = trials[3].times_ns[i];
        if t >= a && t < b {
            let v = trials[3].data.get(i, 0);
            trials[3].data.set(i, 0, v + 0.05);
        }
    }
    let changed =
        fit_generative(&trials, &tpl, &params, Some(&mut cache), &mut quiet).expect("fit");
    assert_eq!(cache.counts(), (2, 1), "only B is refitted");
    assert_ne!(changed.surgemes[1].gmm, first.surgemes[1].gmm);
    assert_eq!(changed.surgemes[0].gmm, first.surgemes[0].gmm);
    // Other parameters are other models.
    cache.reset_counts();
    fit_generative(
        &trials,
        &tpl,
        &params.without_dtw(),
        Some(&mut cache),
        &mut quiet,
    )
    .expect("fit");
    assert_eq!(cache.counts(), (0, 3));
}

#[test]
fn progress_reports_surgemes_and_em_and_cancel_stops() {
    let trials = synthetic();
    let mut seen: Vec<Progress> = Vec::new();
    fit_generative(&trials, &["A", "B", "C"], &fixed(2), None, &mut |p| {
        seen.push(p);
        ControlFlow::Continue(())
    })
    .expect("fit");
    let steps: Vec<(usize, Option<usize>)> = seen
        .iter()
        .filter(|p| p.phase == "surgeme")
        .map(|p| (p.step, p.total))
        .collect();
    assert_eq!(steps, [(1, Some(3)), (2, Some(3)), (3, Some(3))]);
    assert!(
        seen.iter()
            .any(|p| p.phase == "gmm em" && p.value.is_some_and(f64::is_finite))
    );
    let mut n = 0;
    let e = fit_generative(&trials, &["A", "B", "C"], &fixed(2), None, &mut |_| {
        n += 1;
        if n > 3 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    });
    assert!(matches!(e, Err(GenerativeError::Cancelled)), "{e:?}");
}

#[test]
fn bad_inputs_are_errors() {
    let trials = synthetic();
    assert!(matches!(
        fit_generative(&[], &["A"], &fixed(2), None, &mut quiet),
        Err(GenerativeError::NoTrials)
    ));
    assert!(matches!(
        fit_generative(&trials, &[], &fixed(2), None, &mut quiet),
        Err(GenerativeError::EmptyTemplate)
    ));
    assert!(matches!(
        fit_generative(&trials, &["Z"], &fixed(2), None, &mut quiet),
        Err(GenerativeError::NothingSupplied { .. })
    ));
    assert!(matches!(
        fit_generative(&trials, &["A"], &fixed(0), None, &mut quiet),
        Err(GenerativeError::Param { .. })
    ));
    let mut t = trials.clone();
    t[2].data = Matrix::zeros(t[2].data.rows(), 3);
    let e = fit_generative(&t, &["A"], &fixed(2), None, &mut quiet);
    assert!(matches!(e, Err(GenerativeError::Channels { ref trial, .. }) if trial == "t3"));
}

#[test]
fn simulated_suturing_experts_dtw_and_ablation() {
    let plan = protocol::plan(protocol::Protocol::Paper, 2);
    let mut trials = Vec::new();
    for p in plan
        .iter()
        .filter(|p| p.spec.task == Task::Suturing && p.split == Split::Train)
    {
        // Kinematics and ground truth only: the endoscope frames are never looked at here.
        let mut sim = simulate::simulate_kinematics(&p.spec);
        sim.session.groups = surgemark::session::groups::find_groups(&sim.session.streams);
        trials.push(
            GenTrial::from_session(&sim.session, &sim.annotation, &default_groups())
                .expect("features"),
        );
    }
    assert_eq!(trials.len(), 5);
    assert_eq!(trials[0].data.cols(), 8, "2 × position + 2 × jaw");
    let vocab = Vocabularies::builtin();
    let tpl = vocab.template_for_task("suturing").expect("template");
    let seq = tpl.sequence();
    assert_eq!(seq.len(), 16);
    let params = fixed(3);
    let dtw = fit_generative(&trials, &seq, &params, None, &mut quiet).expect("dtw");
    let plain =
        fit_generative(&trials, &seq, &params.without_dtw(), None, &mut quiet).expect("no dtw");
    for m in [&dtw, &plain] {
        let r = &m.reproduction;
        assert_eq!(r.boundaries_s.len(), r.labels.len() + 1);
        assert!(r.boundaries_s.windows(2).all(|w| w[1] > w[0]));
        assert!(r.time_s.windows(2).all(|w| w[1] > w[0]));
        assert!(r.mean.as_slice().iter().all(|v| v.is_finite()));
        assert!(r.std.as_slice().iter().all(|v| v.is_finite() && *v >= 0.0));
        // The simulator, like real suturing, never shows the 16th surgeme (the last G4).
        assert_eq!(m.report.unsupplied, [(15, "G4".to_string())]);
        assert_eq!(r.labels.len(), 15);
        // Every trial reports its lead-in as extra.
        assert!(
            m.report
                .trials
                .iter()
                .all(|t| t.extra.starts_with(&["G1".to_string()]))
        );
        // Positions stay inside the range the experts visited.
        for c in 0..3 {
            let (lo, hi) = trials.iter().fold((f64::MAX, f64::MIN), |(lo, hi), t| {
                (0..t.data.rows()).fold((lo, hi), |(lo, hi), i| {
                    (lo.min(t.data.get(i, c)), hi.max(t.data.get(i, c)))
                })
            });
            for i in 0..r.mean.rows() {
                let v = r.mean.get(i, c);
                assert!(
                    v > lo - 0.005 && v < hi + 0.005,
                    "channel {c}: {v} ∉ [{lo}, {hi}]"
                );
            }
        }
    }
    assert!(dtw.reproduction.dtw && !plain.reproduction.dtw);
    assert!(dtw.surgemes.iter().all(|s| s.mean_dtw_distance > 0.0));
    assert!(plain.surgemes.iter().all(|s| s.mean_dtw_distance == 0.0));
    // Serde round trip (the model store persists it).
    let json = serde_json::to_string(&dtw).expect("serialise");
    let back: GenerativeModel = serde_json::from_str(&json).expect("deserialise");
    assert_eq!(back.reproduction, dtw.reproduction);
}

#[test]
fn centring_keeps_workspace_offsets_out_of_the_mean_and_in_the_spread() {
    // Five identical demonstrations held at different offsets (a surgeon's workspace offset):
    // centred, the GMR mean is the shared shape plus the mean offset (0 here), and the GMR
    // standard deviation keeps the offsets' spread, √0.08 ≈ 0.283.
    let l = ["A", "B", "C"];
    let trials = offset_trials(&l, &[0.0, 0.4, -0.4, 0.2, -0.2]);
    let params = GenerativeParams {
        dtw: false,
        centre_instances: true,
        ..fixed(4)
    };
    let m = fit_generative(&trials, &l, &params, None, &mut quiet).expect("fit");
    let r = &m.reproduction;
    let b = &r.boundaries_s;
    let mut checked = 0;
    for (i, &t) in r.time_s.iter().enumerate() {
        let h = (0..3).find(|&h| t >= b[h] && t < b[h + 1]).unwrap_or(2);
        let tau = (t - b[h]) / (b[h + 1] - b[h]);
        if !(0.15..=0.85).contains(&tau) {
            continue;
        }
        for c in 0..2 {
            let e = shape(h, c, tau);
            assert!(
                (r.mean.get(i, c) - e).abs() < 0.03,
                "t {t} c {c}: {} vs {e}",
                r.mean.get(i, c)
            );
            let sd = r.std.get(i, c);
            assert!((0.27..0.33).contains(&sd), "t {t} c {c}: std {sd}");
        }
        checked += 1;
    }
    assert!(checked > 60);
}

#[test]
fn a_time_binned_start_follows_the_shape_where_k_means_groups_by_offset() {
    // Five identical demonstrations at workspace offsets of ±1 and ±0.5 (no centring, no DTW):
    // k-means over [τ, x] splits the frames by offset as much as by time, and the GMR mean then
    // drifts between offsets; components started on time bins follow the shared shape (offsets
    // average to 0). Components of the time-binned fit stay in time order.
    let l = ["A", "B", "C"];
    let trials = offset_trials(&l, &[0.0, 1.0, -1.0, 0.5, -0.5]);
    let worst = |start: GmmStart| {
        let params = GenerativeParams {
            dtw: false,
            start,
            ..fixed(4)
        };
        let m = fit_generative(&trials, &l, &params, None, &mut quiet).expect("fit");
        let r = &m.reproduction;
        let b = &r.boundaries_s;
        let mut worst: f64 = 0.0;
        for (i, &t) in r.time_s.iter().enumerate() {
            let h = (0..3).find(|&h| t >= b[h] && t < b[h + 1]).unwrap_or(2);
            let tau = (t - b[h]) / (b[h + 1] - b[h]);
            if (0.15..=0.85).contains(&tau) {
                for c in 0..2 {
                    worst = worst.max((r.mean.get(i, c) - shape(h, c, tau)).abs());
                }
            }
        }
        (worst, m)
    };
    let (tb, m) = worst(GmmStart::TimeBins);
    let (km, _) = worst(GmmStart::KMeans);
    eprintln!("worst deviation: time bins {tb}, k-means {km}");
    assert!(tb < 0.03, "time bins {tb}");
    assert!(km > 1.5 * tb, "k-means {km} vs time bins {tb}");
    for s in &m.surgemes {
        let means = s.gmm.means();
        let taus: Vec<f64> = (0..means.rows()).map(|k| means.get(k, 0)).collect();
        assert!(
            taus.windows(2).all(|w| w[0] < w[1]),
            "{}: τ means {taus:?}",
            s.label
        );
    }
    assert_eq!(GenerativeParams::default().start, GmmStart::TimeBins);
}

#[test]
fn unlabelled_ends_become_two_pseudo_surgemes_of_a_whole_recording_reproduction() {
    // Each trial's labels cover 1.0 s … 8.5 s of frames from 0 s to ~10 s; t5's labels start
    // at its first frame, so it supplies no "before" part (the report says so).
    let l = ["A", "B", "C"];
    let trials: Vec<GenTrial> = synthetic()
        .into_iter()
        .map(|mut t| {
            if t.id != "t5" {
                let shift = 1_000_000_000;
                t.times_ns.iter_mut().for_each(|x| *x += shift);
                t.segments.iter_mut().for_each(|s| {
                    s.1 += shift;
                    s.2 += shift;
                });
                // 30 still frames before (at the first labelled value) and 45 after.
                let d = t.data.cols();
                let first = t.data.row(0).to_vec();
                let last = t.data.row(t.data.rows() - 1).to_vec();
                let mut rows: Vec<f64> = first.repeat(30);
                rows.extend_from_slice(t.data.as_slice());
                rows.extend(last.repeat(45));
                let mut times: Vec<i64> = (0..30).map(|i| i * 1_000_000_000 / 30).collect();
                let end = *t.times_ns.last().expect("frames");
                times.extend(&t.times_ns);
                times.extend((1..=45).map(|i| end + i * 1_000_000_000 / 30));
                t.data = Matrix::new(rows.len() / d, d, rows).expect("rows");
                t.times_ns = times;
            }
            t.with_unlabelled_ends()
        })
        .collect();
    let t1 = &trials[0];
    assert_eq!(t1.segments.len(), 5);
    assert_eq!(t1.segments[0].0, BEFORE_LABELS);
    assert_eq!((t1.segments[0].1, t1.segments[0].2), (0, 1_000_000_000));
    assert_eq!(t1.segments[4].0, AFTER_LABELS);
    assert_eq!(t1.segments[4].2, t1.times_ns.last().unwrap() + 1);
    assert_eq!(t1.segments[4].1, t1.segments[3].2);
    // t5: labels from its first frame — no "before"; its last frame ends the last label, so
    // fewer than 2 frames after it: no "after" either.
    assert_eq!(trials[4].segments.len(), 3);

    let mut tpl = vec![BEFORE_LABELS];
    tpl.extend(l);
    tpl.push(AFTER_LABELS);
    let m = fit_generative(&trials, &tpl, &fixed(3), None, &mut quiet).expect("fit");
    let r = &m.reproduction;
    assert_eq!(r.labels.first().map(String::as_str), Some(BEFORE_LABELS));
    assert_eq!(r.labels.last().map(String::as_str), Some(AFTER_LABELS));
    // Median durations: before 1.0 s, then A, B, C as before (2.1, 3.0, 2.5 s), after 1.5 s.
    let b = &r.boundaries_s;
    for (x, e) in b.iter().zip([0.0, 1.0, 3.1, 6.1, 8.6, 10.1]) {
        assert!((x - e).abs() < 0.05, "boundaries {b:?}");
    }
    // The still start is reproduced still, at the first labelled value of the shape.
    let i = r.time_s.iter().position(|&t| t >= 0.5).expect("frame");
    assert!((r.mean.get(i, 0) - shape(0, 0, 0.0)).abs() < 0.05);
    let lines = m.report.lines().join("\n");
    assert!(
        lines.contains("t5") && lines.contains(BEFORE_LABELS),
        "{lines}"
    );
}
