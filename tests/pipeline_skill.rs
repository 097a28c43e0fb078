//! Skill classification (paper 000 §III-D) on simulated knot-tying trials of the paper protocol
//! (simulated data): one categorical HMM per level, trials and GMR reproductions classified by the
//! maximum log-likelihood; leave-one-user-out; `surgemark table1` end to end.
use assert_cmd::Command;
use std::ops::ControlFlow;
use surgemark::annotate::vocab::Vocabularies;
use surgemark::pipeline::features::{extract, gmr_groups};
use surgemark::pipeline::generative::{
    GenTrial, GenerativeParams, GmmStart, fit_generative, quiet,
};
use surgemark::pipeline::skill::*;
use surgemark::session::Skill;
use surgemark::session::dataset::Split;
use surgemark::simulate::{self, Task, protocol};

struct Set {
    experts: Vec<GenTrial>,
    eval: Vec<SkillTrial>,
    channels: Vec<String>,
}

fn knot_tying(seed: u64) -> Set {
    let plan = protocol::plan(protocol::Protocol::Paper, seed);
    let mut experts = Vec::new();
    let mut eval = Vec::new();
    let mut channels = Vec::new();
    for p in plan.iter().filter(|p| p.spec.task == Task::KnotTying) {
        // Kinematics and ground truth only: the endoscope frames are never looked at here.
        let mut sim = simulate::simulate_kinematics(&p.spec);
        sim.session.groups = surgemark::session::groups::find_groups(&sim.session.streams);
        if p.split == Split::Train {
            experts.push(
                GenTrial::from_session(&sim.session, &sim.annotation, &gmr_groups())
                    .expect("features"),
            );
        } else {
            let f = extract(&sim.session, &gmr_groups()).expect("features");
            channels = f.names.clone();
            eval.push(SkillTrial {
                id: p.spec.id.clone(),
                surgeon: Some(p.spec.surgeon.id.clone()),
                skill: p.spec.surgeon.skill,
                data: f.data,
                rate_hz: f.rate_hz,
                task_s: None,
            });
        }
    }
    Set {
        experts,
        eval,
        channels,
    }
}

fn never(_: surgemark::core::progress::Progress) -> ControlFlow<()> {
    ControlFlow::Continue(())
}

/// The predicted level is the one with the largest log-likelihood.
fn assert_predicts_the_maximum(s: &SkillScore) {
    let best = s
        .log_likelihoods
        .iter()
        .max_by(|a, b| a.1.total_cmp(&b.1))
        .expect("levels");
    assert_eq!(best.0, s.predicted);
}

#[test]
fn one_hmm_per_level_and_reproductions_get_three_log_likelihoods() {
    let set = knot_tying(1);
    assert_eq!(set.experts.len(), 5);
    assert_eq!(set.eval.len(), 15);
    let refs: Vec<&SkillTrial> = set.eval.iter().collect();
    let clf = SkillParams::default()
        .fit(&refs, &set.channels, &mut never)
        .expect("fit");
    assert_eq!(clf.levels, Skill::ALL);
    assert_eq!(clf.n_trials, [5, 5, 5]);
    // Resubstitution: the HMMs must at least recognise most of their own training trials.
    let mut correct = 0;
    for t in &set.eval {
        let s = clf.classify(&t.id, &t.data, t.rate_hz).expect("classify");
        assert_eq!(s.log_likelihoods.len(), 3);
        assert!(
            s.log_likelihoods
                .iter()
                .all(|(_, v)| v.is_finite() && *v < 0.0)
        );
        assert_predicts_the_maximum(&s);
        correct += usize::from(s.predicted == t.skill);
    }
    assert!(correct >= 10, "resubstitution {correct}/15");
    // The DTW-GMR reproduction of the 5 training experts, classified by the same HMMs.
    let vocab = Vocabularies::builtin();
    let seq = vocab
        .template_for_task("knot_tying")
        .expect("template")
        .sequence();
    let m = fit_generative(
        &set.experts,
        &seq,
        &GenerativeParams::default(),
        None,
        &mut quiet,
    )
    .expect("gmr");
    let r = &m.reproduction;
    let rate = 1.0 / (r.time_s[1] - r.time_s[0]);
    assert!((rate - 30.0).abs() < 1e-6);
    let s = clf
        .classify("reproduction", &r.mean, rate)
        .expect("classify");
    assert_eq!(s.log_likelihoods.len(), 3);
    assert!(s.n_windows >= 5);
    assert_predicts_the_maximum(&s);
    // (Which level wins for the reproduction is measured, not asserted: see README.md.)
}

/// A reproduction is classified as a trial is seen, from the first surgeme to the last: what the
/// whole-recording reproduction puts before and after the labels changes nothing.
#[test]
fn a_reproduction_is_classified_on_its_task_part() {
    use surgemark::pipeline::generative::{AFTER_LABELS, BEFORE_LABELS};
    let set = knot_tying(3);
    let refs: Vec<&SkillTrial> = set.eval.iter().collect();
    let clf = SkillParams::default()
        .fit(&refs, &set.channels, &mut never)
        .expect("fit");
    let vocab = Vocabularies::builtin();
    let mut seq = vocab
        .template_for_task("knot_tying")
        .expect("template")
        .full_sequence();
    seq.insert(0, BEFORE_LABELS);
    seq.push(AFTER_LABELS);
    let whole: Vec<GenTrial> = set
        .experts
        .iter()
        .map(|t| t.clone().with_unlabelled_ends())
        .collect();
    let m =
        fit_generative(&whole, &seq, &GenerativeParams::default(), None, &mut quiet).expect("gmr");
    let r = m.reproduction;
    assert_eq!(r.labels.first().map(String::as_str), Some(BEFORE_LABELS));
    let rows = r.task_rows();
    assert!(rows.start > 0 && rows.end < r.time_s.len(), "{rows:?}");
    let want = r.task_span_s() * r.rate_hz();
    assert!(
        (rows.len() as f64 - want).abs() <= 1.0,
        "{rows:?} vs {want}"
    );
    let s = clf.classify_reproduction(&r).expect("classify");
    assert!((s.duration_s - r.task_span_s()).abs() < 1e-12);
    assert_predicts_the_maximum(&s);
    // Whatever the unlabelled ends hold, the score is the same …
    let mut odd = r.clone();
    for i in (0..rows.start).chain(rows.end..r.time_s.len()) {
        odd.mean
            .row_mut(i)
            .iter_mut()
            .for_each(|v| *v = 1e3 * (i as f64).sin());
    }
    let o = clf.classify_reproduction(&odd).expect("classify");
    assert_eq!(o.log_likelihoods, s.log_likelihoods);
    // … and differs from scoring the whole reproduction, which sees them.
    let all = clf
        .classify_task("reproduction", &r.mean, r.rate_hz(), Some(r.task_span_s()))
        .expect("classify");
    assert!(all.n_windows > s.n_windows);
    assert_ne!(all.log_likelihoods, s.log_likelihoods);
}

#[test]
fn leave_one_user_out_holds_every_surgeon_out() {
    let set = knot_tying(2);
    let mut n = 0;
    let r = leave_one_user_out(
        &set.eval,
        &set.channels,
        &SkillParams::default(),
        &mut |p| {
            if p.phase == "baum-welch" && p.step == 1 {
                n += 1;
            }
            ControlFlow::Continue(())
        },
    )
    .expect("louo");
    assert_eq!(r.total, 15);
    assert_eq!(r.trials.len(), 15);
    let sum: usize = r.confusion.iter().flatten().sum();
    assert_eq!(sum, 15);
    let diag: usize = (0..3).map(|i| r.confusion[i][i]).sum();
    assert_eq!(diag, r.correct);
    // 8 surgeons (E3 E4 I1 I2 I3 N1 N2 N3): one fit per surgeon of n_models HMMs per level.
    assert_eq!(n, 8 * 3 * SkillParams::default().n_models);
    // Better than chance (1/3) over the 15 held-out trials.
    assert!(r.accuracy() > 0.4, "accuracy {}", r.accuracy());
}

#[test]
fn bad_inputs_are_errors() {
    let set = knot_tying(3);
    assert!(matches!(
        SkillParams::default().fit(&[], &set.channels, &mut never),
        Err(SkillError::NoTrials)
    ));
    let refs: Vec<&SkillTrial> = set.eval.iter().collect();
    let e = SkillParams::default().fit(&refs, &set.channels[..3], &mut never);
    assert!(matches!(e, Err(SkillError::Channels { .. })), "{e:?}");
    let mut t = set.eval.clone();
    t[0].surgeon = None;
    assert!(matches!(
        leave_one_user_out(&t, &set.channels, &SkillParams::default(), &mut never),
        Err(SkillError::NoSurgeon(_))
    ));
    assert!(SkillParams::variant("nope").is_none());
    for v in SkillParams::VARIANTS {
        assert!(SkillParams::variant(v).is_some());
    }
}

#[test]
fn table1_cli_on_the_sample_sessions() {
    let o = Command::cargo_bin("surgemark")
        .expect("binary")
        .args([
            "table1",
            "--skill",
            "default",
            "--task",
            "knot_tying",
            "sample_sessions",
        ])
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("SIMULATED"), "{out}");
    let rows: Vec<&str> = out
        .lines()
        .filter(|l| l.starts_with("knot_tying "))
        .collect();
    assert_eq!(rows.len(), 2, "{out}");
    assert!(
        rows[0].contains(" DTW ") && rows[1].contains("no DTW"),
        "{out}"
    );
    // The sample set has no evaluation experts: no expert HMM, so the expert column is empty
    // and the class is one of the two trained levels.
    for r in &rows {
        assert!(r.contains('—'), "{r}");
        assert!(r.ends_with("intermediate") || r.ends_with("novice"), "{r}");
    }
    assert!(
        out.contains("leave-one-user-out skill accuracy, knot_tying"),
        "{out}"
    );
    let j = Command::cargo_bin("surgemark")
        .expect("binary")
        .args([
            "table1",
            "--skill",
            "default",
            "--json",
            "--task",
            "knot_tying",
            "sample_sessions",
        ])
        .output()
        .expect("run");
    assert!(j.status.success());
    let v: serde_json::Value = serde_json::from_slice(&j.stdout).expect("json");
    assert_eq!(v["simulated"], true);
    assert_eq!(v["table1"].as_array().map(Vec::len), Some(2));
    assert_eq!(v["table1"][0]["reproduction"], "whole");
    assert_eq!(v["table1"][0]["skill_features"], "default");
    assert_eq!(v["louo"][0]["total"], 7);
    // The GMR's 5 demonstrations (the training split's experts) classified by the same HMMs;
    // the sample set has no expert HMM, so none of them can read expert.
    let d = &v["demonstrations"][0];
    assert_eq!(d["task"], "knot_tying");
    let demos = d["predicted"].as_array().expect("demonstrations");
    assert_eq!(demos.len(), 5, "{d}");
    for p in demos {
        assert!(
            p[0].as_str()
                .is_some_and(|id| id.starts_with("knot_tying_E")),
            "{p}"
        );
        assert!(p[1] == "intermediate" || p[1] == "novice", "{p}");
    }
    assert_eq!(d["expert"], 0);
    assert!(
        out.contains("the GMR's demonstrations under the same HMMs, knot_tying: 0 of 5 read expert (knot_tying_E"),
        "{out}"
    );
    // The default's duration term: one part per trained level (intermediate, novice), each
    // included in its total, and the text says so.
    let parts = v["table1"][0]["duration_log_likelihoods"]
        .as_array()
        .expect("parts");
    assert_eq!(parts.len(), 2, "{v}");
    assert!(
        parts
            .iter()
            .all(|p| p[1].as_f64().is_some_and(f64::is_finite))
    );
    assert!(out.contains("ln P(O | HMM) + ln p(T | level)"), "{out}");
    assert!(
        rows[0].contains(" ["),
        "the duration part in brackets: {}",
        rows[0]
    );
    let t = Command::cargo_bin("surgemark")
        .expect("binary")
        .args([
            "table1",
            "--skill",
            "default",
            "--json",
            "--reproduction",
            "template",
            "--task",
            "knot_tying",
            "sample_sessions",
        ])
        .output()
        .expect("run");
    assert!(t.status.success(), "{}", String::from_utf8_lossy(&t.stderr));
    let v: serde_json::Value = serde_json::from_slice(&t.stdout).expect("json");
    assert_eq!(v["table1"][1]["reproduction"], "template");
    assert_eq!(v["table1"][1]["dtw"], false);
    // A reproduction of part of a recording is not scored on its length.
    for r in v["table1"].as_array().expect("rows") {
        assert_eq!(
            r["duration_log_likelihoods"].as_array().map(Vec::len),
            Some(0),
            "{r}"
        );
    }
    assert!(
        v["notes"].as_array().expect("notes").iter().any(|n| n
            .as_str()
            .is_some_and(|n| n.contains("the duration term is left out"))),
        "{v}"
    );
    let bad = Command::cargo_bin("surgemark")
        .expect("binary")
        .args(["table1", "--skill", "nope", "sample_sessions"])
        .output()
        .expect("run");
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown --skill nope"));
}

/// The channel names of the generative model's default features for `arms`: each tool tip's
/// position x, y, z, then each jaw angle.
fn tip_and_jaw_channels(arms: &[&str]) -> Vec<String> {
    let tips = arms
        .iter()
        .flat_map(|a| ["x", "y", "z"].map(|c| format!("/{a}/measured_cp/pose.position.{c}")));
    let jaws = arms
        .iter()
        .map(|a| format!("/{a}/jaw/measured_js/position[0]"));
    tips.chain(jaws).collect()
}

#[test]
fn tempo_features_are_the_log_of_each_windows_mean_speed() {
    // A straight line at 0.01 m/s on PSM1, PSM2 still, both jaws still: every full window's
    // feature is ln(X₀ + 0.08) with X₀ = Σₙ w[n]·v = (N/2)·v for the periodic Hann window.
    let names = tip_and_jaw_channels(&["PSM1", "PSM2"]);
    let rate = 30.0;
    let v = 0.01;
    let rows: Vec<[f64; 8]> = (0..200)
        .map(|i| {
            let d = v * i as f64 / rate;
            [0.6 * d, 0.8 * d, 0.0, 0.1, 0.2, 0.3, 0.5, 0.4]
        })
        .collect();
    let x = surgemark::core::linalg::Matrix::from_rows(&rows).expect("rows");
    let p = SkillParams::variant("tempo").expect("tempo");
    assert_eq!(
        SkillParams {
            features: SkillFeatures::Displacements { half_span_ms: 1000 },
            ..p.clone()
        },
        SkillParams::default(),
        "the default is tempo of ±1 s displacements"
    );
    let layout = ChannelLayout::from_names(&names);
    let s = skill_signals(p.features, &layout, &x, rate);
    let f =
        surgemark::core::spectral::SpectralSymbols::features(&p.spectral, &s).expect("features");
    assert_eq!(f.cols(), 4, "one value per signal");
    assert_eq!(f.rows(), (200 - 32) / 16 + 1);
    let n = p.spectral.window_size as f64;
    for w in 0..f.rows() {
        assert!((f.get(w, 0) - (n / 2.0 * v + 0.08).ln()).abs() < 1e-9);
        for c in 1..4 {
            assert!((f.get(w, c) - 0.08f64.ln()).abs() < 1e-9);
        }
    }
}

#[test]
fn displacement_features_keep_a_reachs_progress_and_drop_the_wiggle_on_it() {
    // PSM1 moves along x at 0.02 m/s with a 5 Hz, 2 mm lateral wiggle on y (a tremor or a
    // corrective submovement's to-and-fro); the jaw opens at 0.1 rad/s with a 5 Hz wiggle too.
    // Over ±1 s (h = 30 frames at 30 Hz, a whole number of wiggle periods) the displacement
    // rate is the drift exactly, everywhere the span fits; the frame-to-frame speed is
    // dominated by the wiggle.
    let names = tip_and_jaw_channels(&["PSM1"]);
    let rate = 30.0;
    let wiggle = |i: usize| (2.0 * std::f64::consts::PI * 5.0 * i as f64 / rate).sin();
    let rows: Vec<[f64; 4]> = (0..150)
        .map(|i| {
            let t = i as f64 / rate;
            [0.02 * t, 0.002 * wiggle(i), 0.0, 0.1 * t + 0.05 * wiggle(i)]
        })
        .collect();
    let x = surgemark::core::linalg::Matrix::from_rows(&rows).expect("rows");
    let layout = ChannelLayout::from_names(&names);
    let d = skill_signals(
        SkillFeatures::Displacements { half_span_ms: 1000 },
        &layout,
        &x,
        rate,
    );
    let v = skill_signals(SkillFeatures::Speeds, &layout, &x, rate);
    assert_eq!((d.rows(), d.cols()), (150, 2));
    for t in 30..120 {
        assert!((d.get(t, 0) - 0.02).abs() < 1e-12, "t {t}: {}", d.get(t, 0));
        assert!((d.get(t, 1) - 0.1).abs() < 1e-12, "t {t}: {}", d.get(t, 1));
    }
    // At the ends the span is one-sided: frames 0…30 for t = 0, exactly the drift again.
    assert!((d.get(0, 0) - 0.02).abs() < 1e-12);
    assert!((d.get(149, 1) - 0.1).abs() < 1e-12);
    // The speed sees the wiggle: 2 mm · 2π · 5 Hz ≈ 63 mm/s peaks against a 20 mm/s drift.
    let mean_speed: f64 = (0..150).map(|t| v.get(t, 0)).sum::<f64>() / 150.0;
    assert!(mean_speed > 0.04, "{mean_speed}");
    // Half a frame rounds to one frame: the frame-to-frame speed.
    let one = skill_signals(
        SkillFeatures::Displacements { half_span_ms: 10 },
        &layout,
        &x,
        rate,
    );
    assert_eq!(one, v);
}

#[test]
fn params_from_files_without_the_new_fields_load_with_the_old_behaviour() {
    let mut j = serde_json::to_value(SkillParams::default()).expect("json");
    assert_eq!(j["emission_pseudocount"], 1.0);
    j.as_object_mut()
        .expect("object")
        .remove("emission_pseudocount");
    j.as_object_mut().expect("object").remove("n_init");
    j.as_object_mut().expect("object").remove("n_models");
    assert_eq!(j["duration"], "log_normal");
    j.as_object_mut().expect("object").remove("duration");
    let p: SkillParams = serde_json::from_value(j).expect("old file");
    assert_eq!(p.duration, DurationTerm::None);
    assert_eq!(p.emission_pseudocount, 0.0);
    assert_eq!(p.n_init, 1);
    assert_eq!(p.n_models, 1);
    let mut g = serde_json::to_value(GenerativeParams::default()).expect("json");
    g.as_object_mut()
        .expect("object")
        .remove("centre_instances");
    assert_eq!(g["start"], "time_bins");
    g.as_object_mut().expect("object").remove("start");
    let p: GenerativeParams = serde_json::from_value(g).expect("old file");
    assert!(!p.centre_instances);
    // Models written before the option were started by k-means.
    assert_eq!(p.start, GmmStart::KMeans);
}

#[test]
fn more_baum_welch_starts_never_fit_the_training_trials_worse() {
    let set = knot_tying(2);
    let refs: Vec<&SkillTrial> = set.eval.iter().collect();
    let one = SkillParams::default();
    let four = SkillParams {
        n_init: 4,
        ..one.clone()
    };
    let a = one.fit(&refs, &set.channels, &mut never).expect("fit");
    let b = four.fit(&refs, &set.channels, &mut never).expect("fit");
    assert_eq!(
        a.symbols, b.symbols,
        "the codebook does not depend on n_init"
    );
    for (k, level) in a.levels.iter().enumerate() {
        let total = |c: &SkillClassifier| -> f64 {
            set.eval
                .iter()
                .filter(|t| t.skill == *level)
                .map(|t| {
                    let s = skill_signals(c.params.features, &c.layout, &t.data, t.rate_hz);
                    let seq = c.symbols.transform(&s).expect("symbols");
                    c.hmms[k].score(&seq).expect("score")
                })
                .sum()
        };
        assert!(total(&b) >= total(&a) - 1e-9, "{level:?}");
    }
}

/// `n_models` HMMs per level: each level's score is ln((1/M) Σₘ P(O | λₘ)) over its members,
/// the members are different fits, the first member is the single-model classifier's HMM, and a
/// classifier saved before the ensemble existed (no `more_hmms`) scores with its one HMM.
#[test]
fn an_ensemble_scores_the_mean_likelihood_of_its_members() {
    let set = knot_tying(2);
    let refs: Vec<&SkillTrial> = set.eval.iter().collect();
    let single = SkillParams {
        n_models: 1,
        ..SkillParams::default()
    };
    let m = SkillParams::default();
    assert!(m.n_models > 1, "the default is an ensemble");
    let one = single.fit(&refs, &set.channels, &mut never).expect("fit");
    let ens = m.fit(&refs, &set.channels, &mut never).expect("fit");
    assert_eq!(one.hmms, ens.hmms, "member 0 is the single-model fit");
    assert!(one.more_hmms.iter().all(Vec::is_empty));
    assert_eq!(ens.more_hmms.len(), ens.levels.len());
    let t = &set.eval[0];
    let s = skill_signals(ens.params.features, &ens.layout, &t.data, t.rate_hz);
    let seq = ens.symbols.transform(&s).expect("symbols");
    let got = ens.classify(&t.id, &t.data, t.rate_hz).expect("classify");
    for (k, level) in ens.levels.iter().enumerate() {
        assert_eq!(ens.more_hmms[k].len(), m.n_models - 1);
        let lls: Vec<f64> = std::iter::once(&ens.hmms[k])
            .chain(&ens.more_hmms[k])
            .map(|h| h.score(&seq).expect("score"))
            .collect();
        assert!(
            lls.iter().any(|v| (v - lls[0]).abs() > 1e-6),
            "{level:?}: members from different starts differ"
        );
        // Direct sum in f64 (these lengths do not underflow exp): ln of the mean likelihood.
        let shift = lls[0];
        let want =
            shift + (lls.iter().map(|v| (v - shift).exp()).sum::<f64>() / lls.len() as f64).ln();
        let have = got.hmm_log_likelihood(*level).expect("scored");
        assert!((have - want).abs() < 1e-9, "{level:?}: {have} vs {want}");
        let lo = lls.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = lls.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert!(have >= lo - 1e-9 && have <= hi + 1e-9);
    }
    let mut j = serde_json::to_value(&ens).expect("json");
    j.as_object_mut().expect("object").remove("more_hmms");
    let old: SkillClassifier = serde_json::from_value(j).expect("old file");
    let o = old.classify(&t.id, &t.data, t.rate_hz).expect("classify");
    let a = one.classify(&t.id, &t.data, t.rate_hz).expect("classify");
    assert_eq!(o.log_likelihoods, a.log_likelihoods);
}

/// The default's duration term: per level ln T ~ N(μ_l, σ²) with σ pooled over the levels, fitted
/// on the same trials as the HMMs; every score is the HMM's ln P(O | λ) plus ln p(T | level), the
/// HMMs themselves are those of the symbols-only classifier, and a classifier saved before the
/// term existed scores with the symbols only.
#[test]
fn the_duration_term_adds_a_pooled_log_normal_density_of_the_recording_length() {
    let set = knot_tying(2);
    let refs: Vec<&SkillTrial> = set.eval.iter().collect();
    let with = SkillParams::default();
    assert_eq!(with.duration, DurationTerm::LogNormal, "the default");
    assert_eq!(SkillParams::paper().duration, DurationTerm::None);
    let without = SkillParams {
        duration: DurationTerm::None,
        ..with.clone()
    };
    let a = with.fit(&refs, &set.channels, &mut never).expect("fit");
    let b = without.fit(&refs, &set.channels, &mut never).expect("fit");
    assert_eq!(a.hmms, b.hmms, "the duration term does not change the HMMs");
    assert!(b.durations.is_none());
    let d = a.durations.as_ref().expect("a duration model");
    // By hand: mean ln T per level and the pooled within-level variance over N − L = 12 dof.
    let ln_t = |t: &SkillTrial| (t.data.rows() as f64 / t.rate_hz).ln();
    let mut ss = 0.0;
    for (k, level) in a.levels.iter().enumerate() {
        let mine: Vec<f64> = set
            .eval
            .iter()
            .filter(|t| t.skill == *level)
            .map(ln_t)
            .collect();
        let mu = mine.iter().sum::<f64>() / mine.len() as f64;
        assert!((d.mean_ln_s[k] - mu).abs() < 1e-12, "{level:?}");
        ss += mine.iter().map(|x| (x - mu).powi(2)).sum::<f64>();
    }
    let sd = (ss / (set.eval.len() - 3) as f64)
        .sqrt()
        .max(DurationModel::MIN_SD);
    assert!((d.sd_ln - sd).abs() < 1e-12, "{} vs {sd}", d.sd_ln);
    // The simulated levels differ in tempo (surgeon.rs): experts are the quickest.
    assert!(d.mean_ln_s[0] < d.mean_ln_s[1] && d.mean_ln_s[1] < d.mean_ln_s[2]);
    for t in &set.eval {
        let s = a.classify(&t.id, &t.data, t.rate_hz).expect("classify");
        let h = b.classify(&t.id, &t.data, t.rate_hz).expect("classify");
        assert!(h.duration_log_likelihoods.is_empty());
        let secs = t.data.rows() as f64 / t.rate_hz;
        assert!((s.duration_s - secs).abs() < 1e-12);
        for (k, level) in a.levels.iter().enumerate() {
            let z = (secs.ln() - d.mean_ln_s[k]) / d.sd_ln;
            let want =
                -secs.ln() - d.sd_ln.ln() - 0.5 * (2.0 * std::f64::consts::PI).ln() - 0.5 * z * z;
            let part = s.duration_log_likelihoods[k];
            assert_eq!(part.0, *level);
            assert!((part.1 - want).abs() < 1e-9, "{level:?}");
            let hmm = h.log_likelihood(*level).expect("scored");
            let total = s.log_likelihood(*level).expect("scored");
            assert!((total - (hmm + want)).abs() < 1e-9, "{level:?}");
            assert!((s.hmm_log_likelihood(*level).expect("scored") - hmm).abs() < 1e-9);
            let w = s.without_duration();
            assert!(w.duration_log_likelihoods.is_empty());
            assert!((w.log_likelihood(*level).expect("scored") - hmm).abs() < 1e-9);
        }
        assert_eq!(s.without_duration().predicted, h.predicted, "{}", t.id);
        assert_predicts_the_maximum(&s);
    }
    // A file written before the term: no `durations`, no `duration` in its parameters.
    let mut j = serde_json::to_value(&a).expect("json");
    let o = j.as_object_mut().expect("object");
    o.remove("durations");
    o.get_mut("params")
        .and_then(|p| p.as_object_mut())
        .expect("params")
        .remove("duration");
    let old: SkillClassifier = serde_json::from_value(j).expect("old file");
    assert_eq!(old.params.duration, DurationTerm::None);
    let t = &set.eval[0];
    let x = old.classify(&t.id, &t.data, t.rate_hz).expect("classify");
    let y = b.classify(&t.id, &t.data, t.rate_hz).expect("classify");
    assert_eq!(x.log_likelihoods, y.log_likelihoods);
}

#[test]
fn the_duration_term_takes_the_task_span_where_a_trial_has_one() {
    // Spans stand in for the annotations' (any positive seconds): every trial's span is 60 % of
    // its recording plus 1 s, so the fit's means are of ln(span), not of ln(length).
    let mut set = knot_tying(2);
    for t in &mut set.eval {
        t.task_s = Some(0.6 * t.data.rows() as f64 / t.rate_hz + 1.0);
    }
    let refs: Vec<&SkillTrial> = set.eval.iter().collect();
    let clf = SkillParams::default()
        .fit(&refs, &set.channels, &mut never)
        .expect("fit");
    let d = clf.durations.as_ref().expect("a duration model");
    for (k, level) in clf.levels.iter().enumerate() {
        let mine: Vec<f64> = set
            .eval
            .iter()
            .filter(|t| t.skill == *level)
            .map(|t| t.duration_s().ln())
            .collect();
        let mu = mine.iter().sum::<f64>() / mine.len() as f64;
        assert!((d.mean_ln_s[k] - mu).abs() < 1e-12, "{level:?}");
    }
    let t = &set.eval[0];
    let span = t.task_s.expect("span");
    let s = clf
        .classify_task(&t.id, &t.data, t.rate_hz, t.task_s)
        .expect("classify");
    assert!((s.duration_s - span).abs() < 1e-12);
    for (k, (level, part)) in s.duration_log_likelihoods.iter().enumerate() {
        assert_eq!(*level, clf.levels[k]);
        let want = d.log_density(k, span).expect("density");
        assert!((part - want).abs() < 1e-12, "{level:?}");
    }
    // Without a span: the recording's length, and the same HMM parts.
    let r = clf.classify(&t.id, &t.data, t.rate_hz).expect("classify");
    assert!((r.duration_s - t.data.rows() as f64 / t.rate_hz).abs() < 1e-12);
    for level in &clf.levels {
        let (a, b) = (
            s.hmm_log_likelihood(*level).expect("scored"),
            r.hmm_log_likelihood(*level).expect("scored"),
        );
        assert!((a - b).abs() < 1e-9);
    }
    // Leave-one-user-out scores each held-out trial on its own span.
    let louo = leave_one_user_out(
        &set.eval,
        &set.channels,
        &SkillParams::default(),
        &mut never,
    )
    .expect("louo");
    for (id, _, score) in &louo.trials {
        let t = set.eval.iter().find(|t| &t.id == id).expect("trial");
        assert!(
            (score.duration_s - t.task_s.expect("span")).abs() < 1e-12,
            "{id}"
        );
    }
}

/// `--gmr-features` chooses the spatial features of the generative model and the skill HMMs: a
/// positions-only run works and says so in its JSON channels; a bad list is refused before any data is
/// read, naming the option and the item.
#[test]
fn table1_and_train_take_a_feature_list() {
    // `surgemark CMD --json --task knot_tying --gmr-features "PSM1 position, PSM2 position"
    // sample_sessions`, which must succeed; its JSON.
    let positions_only = |cmd: &str| -> serde_json::Value {
        let o = Command::cargo_bin("surgemark")
            .expect("binary")
            .args([
                cmd,
                "--json",
                "--task",
                "knot_tying",
                "--gmr-features",
                "PSM1 position, PSM2 position",
                "sample_sessions",
            ])
            .output()
            .expect("run");
        assert!(
            o.status.success(),
            "{cmd}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        serde_json::from_slice(&o.stdout).expect("json")
    };
    let v = positions_only("table1");
    assert_eq!(v["table1"].as_array().map(Vec::len), Some(2), "{v}");
    assert_eq!(
        v["gmr_features"],
        serde_json::json!(["PSM1 position", "PSM2 position"])
    );
    // evaluate's dtw-gmr-transfer reference on positions only.
    let v = positions_only("evaluate");
    let transfer = v["results"]
        .as_array()
        .expect("results")
        .iter()
        .find(|r| r["method"] == "dtw-gmr-transfer")
        .expect("a dtw-gmr-transfer result");
    let acc = transfer["pooled"]["accuracy"].as_f64().expect("accuracy");
    assert!(acc > 0.3 && acc <= 1.0, "{transfer}");
    for cmd in ["table1", "train", "evaluate", "segment", "open"] {
        let o = Command::cargo_bin("surgemark")
            .expect("binary")
            .args([
                cmd,
                "--gmr-features",
                "PSM1 position, PSM1 elbow",
                "no_such_folder",
            ])
            .output()
            .expect("run");
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("--gmr-features: feature 2 \"PSM1 elbow\": unknown group \"elbow\""),
            "{cmd}: {err}"
        );
    }
}

/// `table1`'s default skill model is the gesture-wise one (`pipeline::gesture_skill`): each
/// reproduction and each leave-one-user-out trial comes with its per-level decision values and
/// the features that drove it; on the simulated sample set (no evaluation experts) the
/// reproductions cannot read expert.
#[test]
fn table1_gesture_model_shows_its_evidence() {
    let j = Command::cargo_bin("surgemark")
        .expect("binary")
        .args([
            "table1",
            "--json",
            "--task",
            "knot_tying",
            "sample_sessions",
        ])
        .output()
        .expect("run");
    assert!(j.status.success(), "{}", String::from_utf8_lossy(&j.stderr));
    let v: serde_json::Value = serde_json::from_slice(&j.stdout).expect("json");
    assert_eq!(v["skill"], "gesture");
    assert_eq!(v["simulated"], true);
    let rows = v["table1"].as_array().expect("rows");
    assert_eq!(rows.len(), 2);
    for r in rows {
        let scores = r["score"]["scores"].as_array().expect("scores");
        assert_eq!(scores.len(), 2, "intermediate and novice only: {r}");
        assert!(r["score"]["predicted"] != "expert", "{r}");
        let drivers = r["score"]["drivers"].as_array().expect("drivers");
        assert_eq!(drivers.len(), 3, "{r}");
        assert!(
            drivers[0][0].as_str().is_some_and(|n| n.contains(':')),
            "{r}"
        );
    }
    let l = &v["louo"][0];
    assert_eq!(l["total"], 7);
    let per: usize = l["per_surgeon"]
        .as_array()
        .expect("per surgeon")
        .iter()
        .map(|p| p[2].as_u64().expect("n") as usize)
        .sum();
    assert_eq!(per, 7);
    assert_eq!(l["trials"].as_array().map(Vec::len), Some(7));
    // One fold per surgeon, each with a C from the grid.
    for f in l["folds"].as_array().expect("folds") {
        let c = f[1].as_f64().expect("C");
        assert!([0.003, 0.01, 0.03, 0.1].contains(&c), "{f}");
    }
    let t = Command::cargo_bin("surgemark")
        .expect("binary")
        .args(["table1", "--task", "knot_tying", "sample_sessions"])
        .output()
        .expect("run");
    assert!(t.status.success());
    let out = String::from_utf8_lossy(&t.stdout);
    assert!(out.contains("SIMULATED"), "{out}");
    assert!(
        out.contains("leave-one-user-out skill accuracy (nested), knot_tying"),
        "{out}"
    );
    assert!(out.contains("drivers: "), "{out}");
    assert!(out.contains("C chosen without the surgeon"), "{out}");
}
