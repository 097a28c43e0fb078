//! Force states on the evaluation split of simulated paper-protocol datasets (diagnosis for
//! issue #5's force-state target): per dataset the test accuracy of the GMM named by statistics and
//! by the Hungarian assignment, per feature set, and each cluster's statistics and naming.
//! `cargo run --release --example force_diag -- DIR...`  (`FEATS=paper,engineered`, `NINIT=k`)
use std::ops::ControlFlow;
use std::path::Path;

use surgemark::pipeline::force_states::*;
use surgemark::pipeline::protocol::Role;
use surgemark::train::retrain::{force_series, is_force_task, load_dataset};

fn main() -> anyhow::Result<()> {
    let feats = std::env::var("FEATS").unwrap_or_else(|_| "paper".into());
    let n_init: usize = std::env::var("NINIT").ok().map_or(2, |v| v.parse().unwrap());
    let verbose = std::env::var("VERBOSE").is_ok();
    for dir in std::env::args().skip(1) {
        let loaded = load_dataset(Path::new(&dir), None, &mut |_, _| ControlFlow::Continue(()))?;
        let its: Vec<_> = loaded.items.iter().collect();
        let force: Vec<_> = its.iter().copied().filter(|i| is_force_task(&[*i])).collect();
        let train: Vec<_> = force.iter().copied().filter(|i| i.info.role == Some(Role::Train)).collect();
        let test: Vec<_> = force.iter().copied().filter(|i| i.info.role != Some(Role::Train)).collect();
        let tr: Vec<ArmSeries> = force_series(&train)?.into_iter().flatten().collect();
        let te: Vec<ArmSeries> = force_series(&test)?.into_iter().flatten().collect();
        let mut line = format!("{dir}:");
        for f in feats.split(',') {
            let mut p = ForceStateParams::default();
            p.n_init = n_init;
            p.features = match f {
                "paper" => ForceFeatures::paper(),
                "engineered" => ForceFeatures::engineered(),
                "vf" => vec![ForceFeature::Velocity, ForceFeature::Force],
                other => anyhow::bail!("unknown FEATS {other}"),
            };
            let m = p.fit(&tr, &mut |_| ControlFlow::Continue(()))?;
            let sticky = Smoothing::Sticky { dwell_s: 2.0 };
            for (naming, smoothing) in [
                (Naming::Statistics, Smoothing::None),
                (Naming::Statistics, sticky),
                (Naming::Hungarian, Smoothing::None),
            ] {
                let (mut ok, mut n) = (0usize, 0usize);
                for s in &te {
                    let Some(t) = &s.truth else { continue };
                    let pred = m.states(s, naming, smoothing)?;
                    for (a, b) in pred.iter().zip(t) {
                        if let Some(b) = b {
                            n += 1;
                            ok += usize::from(a == b);
                        }
                    }
                }
                let tag = if smoothing == Smoothing::None { "" } else { "+sticky" };
                line.push_str(&format!(" {f}/{naming:?}{tag} {:.4}", ok as f64 / n.max(1) as f64));
            }
            if verbose {
                for g in &m.models {
                    for (c, s) in g.stats.iter().enumerate() {
                        println!(
                            "  {f} cluster {c}: |f| {:.3} N, |v| {:.4} m/s, share {:.3} -> {} (hungarian {:?})",
                            s.force_norm,
                            s.speed,
                            s.share,
                            STATE_NAMES[g.naming[c]],
                            g.hungarian.as_ref().map(|h| STATE_NAMES[h[c]])
                        );
                    }
                }
            }
        }
        println!("{line}");
    }
    Ok(())
}
