//! Per-surgeme speed profiles: instances vs DTW-aligned mean vs DBA mean vs GMR reproduction.
use std::ops::ControlFlow;
use std::path::Path;

use surgemark::annotate::vocab::Vocabularies;
use surgemark::core::dtw::{Dtw, align_to_median, warp_onto_reference};
use surgemark::core::linalg::Matrix;
use surgemark::pipeline::features::{Standardiser, gmr_groups};
use surgemark::pipeline::generative::{
    GenerativeParams, fit_generative, quiet, template_instances, time_space_rows,
};
use surgemark::pipeline::skill::{ChannelLayout, SkillFeatures, skill_signals};
use surgemark::train::retrain::{gen_trials, gmr_experts, load_dataset};

fn speeds(x: &Matrix, layout: &ChannelLayout, rate: f64) -> Vec<Vec<f64>> {
    let s = skill_signals(SkillFeatures::Speeds, layout, x, rate);
    (0..2)
        .map(|c| (0..s.rows()).map(|t| s.get(t, c) * 1e3).collect())
        .collect()
}
fn stat(v: &[f64]) -> String {
    let mut w = v.to_vec();
    w.sort_by(f64::total_cmp);
    let n = w.len();
    let q = |p: f64| w[((n - 1) as f64 * p).round() as usize];
    let mean = w.iter().sum::<f64>() / n as f64;
    let still = w.iter().filter(|&&a| a < 5.0).count() as f64 / n as f64;
    format!(
        "mean {mean:5.2} med {:5.2} p90 {:5.2} p99 {:6.2} still {still:.2}",
        q(0.5),
        q(0.9),
        q(0.99)
    )
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let loaded = load_dataset(Path::new(&args[1]), None, &mut |_, _| {
        ControlFlow::Continue(())
    })?;
    let vocab = Vocabularies::load_default()?;
    for task in ["knot_tying", "needle_passing", "suturing"] {
        let its: Vec<_> = loaded.items.iter().filter(|i| i.task == task).collect();
        let gmr = gmr_experts(&its);
        let gt = gen_trials(&gmr, &gmr_groups())?;
        let tpl = vocab.template_for_task(task).unwrap().sequence();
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
        if let Ok(r) = std::env::var("REG") {
            gp.reg_covar = r.parse().unwrap();
        }
        let t0 = std::time::Instant::now();
        let model = fit_generative(&gt, &tpl, &gp, None, &mut quiet)?;
        eprintln!("fit {:.2}s", t0.elapsed().as_secs_f64());
        let layout = ChannelLayout::from_names(&model.reproduction.channels);
        let rate = 30.0;
        let mut inst_all = vec![Vec::new(), Vec::new()];
        let mut med_all = vec![Vec::new(), Vec::new()];
        let mut dba_all = vec![Vec::new(), Vec::new()];
        let mut lin_all = vec![Vec::new(), Vec::new()];
        let mut ga_all = vec![Vec::new(), Vec::new()];
        let mut gc_all = vec![Vec::new(), Vec::new()];
        let mut gm_all = vec![Vec::new(), Vec::new()];
        let (instances, _) = template_instances(&gt, &tpl);
        for (h, label) in tpl.iter().enumerate() {
            let xs = instances[h].data.clone();
            if xs.is_empty() {
                continue;
            }
            for x in &xs {
                for (c, v) in speeds(x, &layout, rate).into_iter().enumerate() {
                    inst_all[c].extend(v);
                }
            }
            let st = Standardiser::fit(xs.iter());
            let z: Vec<Matrix> = xs.iter().map(|x| st.transform(x)).collect();
            let al = align_to_median(&z, &Dtw::default())?;
            let n = z[al.reference].rows();
            let avg = |ws: &[Matrix]| {
                let mut m = Matrix::zeros(n, ws[0].cols());
                for w in ws {
                    for i in 0..n {
                        for c in 0..w.cols() {
                            m.set(i, c, m.get(i, c) + w.get(i, c) / ws.len() as f64);
                        }
                    }
                }
                m
            };
            let destd = |m: &Matrix| {
                let mut o = m.clone();
                for i in 0..o.rows() {
                    st.inverse_row(o.row_mut(i));
                }
                o
            };
            let mean_med = avg(&al.warped);
            // DBA: re-align every instance to the current mean, average, 10 iterations.
            let mut dba = mean_med.clone();
            for _ in 0..10 {
                let ws: Vec<Matrix> = z
                    .iter()
                    .map(|x| {
                        let a = Dtw::default().align(&dba, x).unwrap();
                        warp_onto_reference(x, &a.path, n)
                    })
                    .collect();
                dba = avg(&ws);
            }
            let lin: Vec<Matrix> = z
                .iter()
                .map(|x| surgemark::pipeline::generative::resample_linear(x, n))
                .collect();
            let lin_m = avg(&lin);
            for (dst, m) in [
                (&mut med_all, &mean_med),
                (&mut dba_all, &dba),
                (&mut lin_all, &lin_m),
            ] {
                for (c, v) in speeds(&destd(m), &layout, rate).into_iter().enumerate() {
                    dst[c].extend(v);
                }
            }
            let _ = label;
            let k = std::env::var("EK")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(6usize);
            let fitgmr = |ws: &[Matrix]| -> Matrix {
                let x = time_space_rows(ws, n);
                let g = surgemark::core::gmm::GaussianMixture::new(k)
                    .reg_covar(1e-3)
                    .max_iter(200)
                    .tol(1e-4)
                    .seed(0)
                    .fit(&x, &mut quiet)
                    .unwrap();
                let q = Matrix::new(
                    n,
                    1,
                    (0..n).map(|i| i as f64 / (n - 1).max(1) as f64).collect(),
                )
                .unwrap();
                surgemark::core::gmr::Gmr::on_time(&g)
                    .unwrap()
                    .predict(&q)
                    .unwrap()
                    .means
            };
            let g_all = fitgmr(&al.warped);
            // per-instance offsets removed, the mean offset added back
            let offs: Vec<Vec<f64>> = al
                .warped
                .iter()
                .map(|w| {
                    (0..w.cols())
                        .map(|c| (0..n).map(|i| w.get(i, c)).sum::<f64>() / n as f64)
                        .collect()
                })
                .collect();
            let d = z[0].cols();
            let moff: Vec<f64> = (0..d)
                .map(|c| offs.iter().map(|o| o[c]).sum::<f64>() / offs.len() as f64)
                .collect();
            let centred: Vec<Matrix> = al
                .warped
                .iter()
                .zip(&offs)
                .map(|(w, o)| {
                    let mut m = w.clone();
                    for i in 0..n {
                        for c in 0..d {
                            m.set(i, c, w.get(i, c) - o[c] + moff[c]);
                        }
                    }
                    m
                })
                .collect();
            let g_cen = fitgmr(&centred);
            let g_mean = fitgmr(std::slice::from_ref(&mean_med));
            for (dst, m) in [
                (&mut ga_all, &g_all),
                (&mut gc_all, &g_cen),
                (&mut gm_all, &g_mean),
            ] {
                for (c, v) in speeds(&destd(m), &layout, rate).into_iter().enumerate() {
                    dst[c].extend(v);
                }
            }
        }
        let r = &model.reproduction;
        let rs = speeds(&r.mean, &layout, rate);
        println!("== {task}");
        for c in 0..2 {
            println!(" PSM{} instances    {}", c + 1, stat(&inst_all[c]));
            println!(" PSM{} aligned mean {}", c + 1, stat(&med_all[c]));
            println!(" PSM{} DBA mean     {}", c + 1, stat(&dba_all[c]));
            println!(" PSM{} linear mean  {}", c + 1, stat(&lin_all[c]));
            println!(" PSM{} GMR repro    {}", c + 1, stat(&rs[c]));
            println!(" PSM{} gmr all      {}", c + 1, stat(&ga_all[c]));
            println!(" PSM{} gmr centred  {}", c + 1, stat(&gc_all[c]));
            println!(" PSM{} gmr of mean  {}", c + 1, stat(&gm_all[c]));
        }
    }
    Ok(())
}
