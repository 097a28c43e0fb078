//! Diagnosis of issue #5's Table I target: how does a GMR reproduction compare with the trials of
//! each skill level on the quantities the skill features see? Run:
//! `cargo run --release --example skill_diag -- DATASET [variant]` (simulated data only).
use std::ops::ControlFlow;
use std::path::Path;

use surgemark::annotate::vocab::Vocabularies;
use surgemark::core::linalg::Matrix;
use surgemark::core::spectral::SpectralSymbols;
use surgemark::pipeline::features::gmr_groups;
use surgemark::pipeline::generative::{
    AFTER_LABELS, BEFORE_LABELS, GenerativeParams, fit_generative, quiet,
};
use surgemark::pipeline::skill::{ChannelLayout, SkillParams, SkillTrial, skill_signals};
use surgemark::train::retrain::{gen_trials, gmr_experts, load_dataset, skill_frames, task_span_s};

fn pct(v: &mut Vec<f64>, p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * p).round() as usize]
}

struct Row {
    name: String,
    dur: f64,
    stats: Vec<f64>,
}

fn describe(name: &str, x: &Matrix, rate: f64, layout: &ChannelLayout, p: &SkillParams) -> Row {
    let s = skill_signals(p.features, layout, x, rate);
    let mut stats = Vec::new();
    // PSM1 and PSM2 tip speed (mm/s): mean, median, p90; path length (m); jaw speed mean
    for c in 0..2 {
        let mut v: Vec<f64> = (0..s.rows()).map(|t| s.get(t, c) * 1e3).collect();
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let path = v.iter().sum::<f64>() / rate / 1e3;
        let still = v.iter().filter(|&&a| a < 5.0).count() as f64 / v.len() as f64;
        stats.extend([mean, pct(&mut v, 0.5), pct(&mut v, 0.9), path, still]);
    }
    for c in 2..s.cols() {
        let v: Vec<f64> = (0..s.rows()).map(|t| s.get(t, c)).collect();
        stats.push(v.iter().sum::<f64>() / v.len() as f64);
    }
    // Mean linear spectral magnitude per bin of PSM1 speed (default windows).
    let mut cfg = p.spectral.clone();
    cfg.magnitude = surgemark::core::spectral::Magnitude::Linear;
    cfg.n_bins = None;
    cfg.normalize_spectra = false;
    let f = SpectralSymbols::features(&cfg, &s).expect("features");
    let bins = cfg.bins();
    for b in 0..6 {
        let m: f64 = (0..f.rows()).map(|w| f.get(w, b)).sum::<f64>() / f.rows() as f64;
        stats.push(m * 1e3);
    }
    Row {
        name: name.to_string(),
        dur: x.rows() as f64 / rate,
        stats,
    }
    .tap(bins)
}

trait Tap {
    fn tap(self, _b: usize) -> Self;
}
impl Tap for Row {
    fn tap(self, _b: usize) -> Self {
        self
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let ds = Path::new(&args[1]);
    let variant = args.get(2).map(String::as_str).unwrap_or("default");
    let params = SkillParams::variant(variant).expect("variant");
    let loaded = load_dataset(ds, None, &mut |_, _| ControlFlow::Continue(()))?;
    let vocab = Vocabularies::load_default()?;
    let mut tasks: Vec<String> = loaded.items.iter().map(|i| i.task.clone()).collect();
    tasks.sort();
    tasks.dedup();
    for task in tasks {
        if task == "reconstructive_suturing" {
            continue;
        }
        let its: Vec<_> = loaded.items.iter().filter(|i| i.task == task).collect();
        let gmr = gmr_experts(&its);
        let mut gt = gen_trials(&gmr, &gmr_groups())?;
        let tt = vocab.template_for_task(&task).unwrap();
        let whole = std::env::var("WHOLE").is_ok();
        let mut tpl = if std::env::var("FULL").is_ok() || whole {
            tt.full_sequence()
        } else {
            tt.sequence()
        };
        // WHOLE=1: the whole recording, as `table1 --reproduction whole` (the default).
        if whole {
            tpl.insert(0, BEFORE_LABELS);
            tpl.push(AFTER_LABELS);
            gt = gt.into_iter().map(|t| t.with_unlabelled_ends()).collect();
        }
        let mut gp = GenerativeParams::default();
        if let Ok(k) = std::env::var("GK") {
            let v: Vec<usize> = k.split(',').map(|x| x.parse().unwrap()).collect();
            gp.components = if v.len() == 1 {
                surgemark::pipeline::generative::Components::Fixed(v[0])
            } else {
                surgemark::pipeline::generative::Components::Bic {
                    min: v[0],
                    max: v[1],
                }
            };
        }
        let t0 = std::time::Instant::now();
        let dtw = fit_generative(&gt, &tpl, &gp, None, &mut quiet)?;
        let nodtw = fit_generative(&gt, &tpl, &gp.without_dtw(), None, &mut quiet)?;
        eprintln!(
            "{task}: fit both {:.2} s; K chosen {:?}",
            t0.elapsed().as_secs_f64(),
            dtw.surgemes
                .iter()
                .map(|s| s.gmm.n_components())
                .collect::<Vec<_>>()
        );
        let channels = dtw.reproduction.channels.clone();
        let layout = ChannelLayout::from_names(&channels);
        let mut trials = Vec::new();
        for i in &its {
            let f = skill_frames(i, &gmr_groups())?;
            let is_gmr = gmr.iter().any(|g| g.info.id == i.info.id);
            trials.push((
                is_gmr,
                SkillTrial {
                    id: i.info.id.clone(),
                    surgeon: i.info.surgeon.clone(),
                    skill: i.session.meta.skill.unwrap(),
                    data: f.data,
                    rate_hz: f.rate_hz,
                    task_s: task_span_s(i),
                },
            ));
        }
        let hmm_set: Vec<&SkillTrial> = trials.iter().filter(|(g, _)| !g).map(|(_, t)| t).collect();
        let clf = params.fit(&hmm_set, &channels, &mut quiet)?;
        println!("== {task}  (variant {variant})");
        println!(
            "{:<26} {:>6} | PSM1 mean med p90 path still | PSM2 mean med p90 path still | jaw1 jaw2 | PSM1 spec bins0-5 (lin) | LL/win E I N -> class | symbol hist",
            "trial", "dur"
        );
        let show = |name: &str, x: &Matrix, rate: f64, span: Option<f64>| {
            let r = describe(name, x, rate, &layout, &params);
            let sc = clf.classify_task(name, x, rate, span).unwrap();
            let s = clf.params.features;
            let sig = skill_signals(s, &layout, x, rate);
            let seq = clf.symbols.transform(&sig).unwrap();
            let mut h = vec![0usize; clf.symbols.n_symbols()];
            for &k in &seq {
                h[k] += 1;
            }
            let st: Vec<String> = r.stats.iter().map(|v| format!("{v:.3}")).collect();
            let ll: Vec<String> = sc
                .log_likelihoods
                .iter()
                .map(|(_, v)| format!("{:.2}", v / sc.n_windows as f64))
                .collect();
            println!(
                "{:<26} {:>6.1} | {} | {} -> {} | {:?}",
                r.name,
                r.dur,
                st.join(" "),
                ll.join(" "),
                sc.predicted.name(),
                h
            );
        };
        for (g, t) in &trials {
            let tag = if *g { "gmr:" } else { "" };
            show(&format!("{tag}{}", t.id), &t.data, t.rate_hz, t.task_s);
        }
        for m in [&dtw, &nodtw] {
            // The task part, as `SkillClassifier::classify_reproduction` scores it.
            let r = &m.reproduction;
            show(
                if r.dtw { "REPRO dtw" } else { "REPRO nodtw" },
                &r.mean.row_range(r.task_rows()),
                r.rate_hz(),
                Some(r.task_span_s()),
            );
        }
        // Per-surgeme durations: reproduction vs instances.
        let d: Vec<String> = dtw
            .surgemes
            .iter()
            .map(|s| format!("{}:{:.2}", s.label, s.duration_s))
            .collect();
        println!("surgeme median durations (s): {}", d.join(" "));
    }
    Ok(())
}
