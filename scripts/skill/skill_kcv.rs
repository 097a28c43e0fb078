//! Held-out choice of the GMR's K and EM start: leave-one-instance-out over the 5 GMR experts of each task,
//! the held-out instance DTW-aligned to the training median; prints per task the held-out ln p(x | τ) per frame
//! for each K in KS (and for K by BIC over 2..=6, last column). `TIME_INIT=1`: EM from K time bins instead of
//! k-means; `MSE=1`: minus the squared error of the GMR mean instead. `... --example skill_kcv -- DIR...`
use std::ops::ControlFlow;
use std::path::Path;

use surgemark::annotate::vocab::Vocabularies;
use surgemark::core::dtw::{Dtw, align_to_median, warp_onto_reference};
use surgemark::core::gmm::{GaussianMixture, GmmInit, GmmModel};
use surgemark::core::linalg::Matrix;
use surgemark::pipeline::features::{Standardiser, gmr_groups};
use surgemark::pipeline::generative::{quiet, template_instances, time_space_rows};
use surgemark::train::retrain::{gen_trials, gmr_experts, load_dataset};

fn lse(v: &[f64]) -> f64 {
    let m = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// Σ over frames of log p(x|τ) = log p(τ, x) − log p(τ).
fn cond_ll(g: &GmmModel, x: &Matrix) -> f64 {
    let joint = g.score_samples(x).unwrap();
    let k = g.n_components();
    let mut tot = 0.0;
    for (i, j) in joint.iter().enumerate() {
        let t = x.get(i, 0);
        let lp: Vec<f64> = (0..k)
            .map(|c| {
                let mu = g.means().get(c, 0);
                let var = g.covariances()[c].get(0, 0);
                g.weights()[c].ln()
                    - 0.5 * ((2.0 * std::f64::consts::PI * var).ln() + (t - mu).powi(2) / var)
            })
            .collect();
        tot += j - lse(&lp);
    }
    tot
}

fn main() -> anyhow::Result<()> {
    let ks: Vec<usize> = std::env::var("KS")
        .unwrap_or("2,3,4,5,6,8,10,12,15,20".into())
        .split(',')
        .map(|x| x.parse().unwrap())
        .collect();
    let vocab = Vocabularies::load_default()?;
    let mut grand = vec![0.0; ks.len() + 1];
    let mut grand_n = 0usize;
    for dir in std::env::args().skip(1) {
        let loaded = load_dataset(Path::new(&dir), None, &mut |_, _| ControlFlow::Continue(()))?;
        for task in ["knot_tying", "needle_passing", "suturing"] {
            let its: Vec<_> = loaded.items.iter().filter(|i| i.task == task).collect();
            let gmr = gmr_experts(&its);
            let gt = gen_trials(&gmr, &gmr_groups())?;
            let tpl = vocab.template_for_task(task).unwrap().full_sequence();
            let mut tot = vec![0.0; ks.len() + 1];
            let mut nfr = 0usize;
            let (instances, _) = template_instances(&gt, &tpl);
            for h in 0..tpl.len() {
                let xs = instances[h].data.clone();
                if xs.len() < 3 {
                    continue;
                }
                for out in 0..xs.len() {
                    let train: Vec<Matrix> = xs
                        .iter()
                        .enumerate()
                        .filter(|(i, _)| *i != out)
                        .map(|(_, x)| x.clone())
                        .collect();
                    let st = Standardiser::fit(train.iter());
                    let z: Vec<Matrix> = train.iter().map(|x| st.transform(x)).collect();
                    let al = align_to_median(&z, &Dtw::default())?;
                    let n = z[al.reference].rows();
                    let x = time_space_rows(&al.warped, n);
                    let zo = st.transform(&xs[out]);
                    let a = Dtw::default().align(&z[al.reference], &zo)?;
                    let wo = warp_onto_reference(&zo, &a.path, n);
                    let xo = time_space_rows(&[wo], n);
                    let mut best_bic = (f64::INFINITY, 0.0);
                    for (j, &k) in ks.iter().enumerate() {
                        let mut gm = GaussianMixture::new(k)
                            .reg_covar(1e-3)
                            .max_iter(200)
                            .tol(1e-4)
                            .seed(0);
                        if std::env::var("TIME_INIT").is_ok() {
                            let nr = x.rows();
                            let mut r = Matrix::zeros(nr, k);
                            for i in 0..nr {
                                let b = ((x.get(i, 0) * k as f64).floor() as usize).min(k - 1);
                                r.set(i, b, 1.0);
                            }
                            gm = gm.init(GmmInit::Responsibilities(r));
                        }
                        let g = gm.fit(&x, &mut quiet)?;
                        let ll = if std::env::var("MSE").is_ok() {
                            let q =
                                Matrix::new(n, 1, (0..n).map(|i| xo.get(i, 0)).collect()).unwrap();
                            let pr = surgemark::core::gmr::Gmr::on_time(&g)
                                .unwrap()
                                .predict(&q)
                                .unwrap();
                            let mut e = 0.0;
                            for i in 0..n {
                                for c in 1..xo.cols() {
                                    e -= (pr.means.get(i, c - 1) - xo.get(i, c)).powi(2);
                                }
                            }
                            e
                        } else {
                            cond_ll(&g, &xo)
                        };
                        tot[j] += ll;
                        if (2..=6).contains(&k) {
                            let b = g.bic(&x)?;
                            if b < best_bic.0 {
                                best_bic = (b, ll);
                            }
                        }
                    }
                    tot[ks.len()] += best_bic.1;
                    nfr += n;
                }
            }
            let line: Vec<String> = tot
                .iter()
                .map(|v| format!("{:7.3}", v / nfr as f64))
                .collect();
            println!("{dir} {task:15} {}", line.join(" "));
            for (g, v) in grand.iter_mut().zip(&tot) {
                *g += v;
            }
            grand_n += nfr;
        }
    }
    let kl: Vec<String> = ks.iter().map(|k| format!("{k:>7}")).collect();
    println!("K {} BIC2-6", kl.join(" "));
    let line: Vec<String> = grand
        .iter()
        .map(|v| format!("{:7.3}", v / grand_n as f64))
        .collect();
    println!("all {}", line.join(" "));
    Ok(())
}
