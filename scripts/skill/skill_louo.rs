//! LOUO accuracy and Table I labels for a grid of skill settings (diagnosis for issue #5).
//! `cargo run --release --example skill_louo -- DATASET...`
//! (An earlier grid: whole recordings and no duration span; the shipped pipeline cuts trials to
//! their labels, `retrain::skill_frames`, and scores `SkillClassifier::classify_reproduction`.)
use std::ops::ControlFlow;
use std::path::Path;

use surgemark::annotate::vocab::Vocabularies;
use surgemark::core::spectral::Magnitude;
use surgemark::pipeline::features::{extract, gmr_groups};
use surgemark::pipeline::generative::{GenerativeParams, fit_generative, quiet};
use surgemark::pipeline::skill::{SkillFeatures, SkillParams, SkillTrial, leave_one_user_out};
use surgemark::session::Skill;
use surgemark::train::retrain::{gen_trials, gmr_experts, load_dataset};

fn grid() -> Vec<(String, SkillParams)> {
    let mut out = Vec::new();
    for pc in [0.0, 1.0] {
        let mut d = SkillParams::default();
        d.emission_pseudocount = pc;
        out.push((format!("default_pc{pc}"), d));
        let mut p = SkillParams::default();
        p.spectral.n_bins = Some(2);
        p.n_states = 3;
        p.emission_pseudocount = pc;
        out.push((format!("dt1_b2_s16_h3_pc{pc}"), p));
    }
    for (mname, mag) in [
        ("lin", Magnitude::Linear),
        ("log02", Magnitude::Log { floor: 0.02 }),
        ("log08", Magnitude::Log { floor: 0.08 }),
    ] {
        for nsym in [8usize, 16] {
            for nst in [3usize, 5] {
                for pc in [0.0, 1.0] {
                    let mut p = SkillParams::paper();
                    p.features = SkillFeatures::Speeds;
                    p.spectral.detrend = false;
                    p.spectral.n_bins = Some(1);
                    p.spectral.magnitude = mag;
                    p.spectral.n_symbols = nsym;
                    p.n_states = nst;
                    p.emission_pseudocount = pc;
                    out.push((format!("w32_{mname}_s{nsym}_h{nst}_pc{pc}"), p));
                }
            }
        }
    }
    if let Ok(f) = std::env::var("ONLY") {
        out.retain(|(n, _)| f.split(',').any(|x| x == n));
    }
    out
}

fn main() -> anyhow::Result<()> {
    let vocab = Vocabularies::load_default()?;
    let grid = grid();
    // per variant: (louo correct, total, repro dtw expert count, nodtw expert count, per-seed strings)
    let mut acc: Vec<(usize, usize, usize, usize, Vec<String>)> =
        grid.iter().map(|_| (0, 0, 0, 0, Vec::new())).collect();
    for ds in std::env::args().skip(1) {
        let loaded = load_dataset(Path::new(&ds), None, &mut |_, _| ControlFlow::Continue(()))?;
        let mut tasks: Vec<String> = loaded.items.iter().map(|i| i.task.clone()).collect();
        tasks.sort();
        tasks.dedup();
        tasks.retain(|t| t != "reconstructive_suturing");
        let mut per_variant_seed: Vec<String> = grid.iter().map(|_| String::new()).collect();
        for task in &tasks {
            let its: Vec<_> = loaded.items.iter().filter(|i| &i.task == task).collect();
            let gmr = gmr_experts(&its);
            let gt = gen_trials(&gmr, &gmr_groups())?;
            let tt = vocab.template_for_task(task).unwrap();
            let tpl = if std::env::var("FULL").is_ok() {
                tt.full_sequence()
            } else {
                tt.sequence()
            };
            let gp = GenerativeParams::default();
            let dtw = fit_generative(&gt, &tpl, &gp, None, &mut quiet)?;
            let nodtw = fit_generative(&gt, &tpl, &gp.without_dtw(), None, &mut quiet)?;
            let channels = dtw.reproduction.channels.clone();
            let mut all = Vec::new();
            for i in &its {
                let f = extract(&i.session, &gmr_groups())?;
                all.push(SkillTrial {
                    id: i.info.id.clone(),
                    surgeon: i.info.surgeon.clone(),
                    skill: i.session.meta.skill.unwrap(),
                    data: f.data,
                    rate_hz: f.rate_hz,
                    task_s: None,
                });
            }
            let hmm_set: Vec<&SkillTrial> = all
                .iter()
                .filter(|t| !gmr.iter().any(|g| g.info.id == t.id))
                .collect();
            for (k, (_, p)) in grid.iter().enumerate() {
                let l = leave_one_user_out(&all, &channels, p, &mut quiet)?;
                let clf = p.fit(&hmm_set, &channels, &mut quiet)?;
                let mut lab = String::new();
                for (j, m) in [&dtw, &nodtw].iter().enumerate() {
                    let r = &m.reproduction;
                    let rate = 1.0 / (r.time_s[1] - r.time_s[0]);
                    let s = clf.classify("r", &r.mean, rate)?;
                    lab.push(
                        s.predicted
                            .name()
                            .chars()
                            .next()
                            .unwrap()
                            .to_ascii_uppercase(),
                    );
                    if s.predicted == Skill::Expert {
                        if j == 0 { acc[k].2 += 1 } else { acc[k].3 += 1 }
                    }
                }
                acc[k].0 += l.correct;
                acc[k].1 += l.total;
                per_variant_seed[k].push_str(&format!(
                    "{}:{:.0}%/{} ",
                    &task[..4],
                    100.0 * l.accuracy(),
                    lab
                ));
            }
        }
        for (k, s) in per_variant_seed.into_iter().enumerate() {
            acc[k].4.push(s);
        }
    }
    for ((name, _), (c, t, e, e2, seeds)) in grid.iter().zip(&acc) {
        println!(
            "{name:<20} LOUO {:5.1}%  dtw→E {e:>2}  nodtw→E {e2:>2} | {}",
            100.0 * *c as f64 / *t as f64,
            seeds.join("| ")
        );
    }
    Ok(())
}
