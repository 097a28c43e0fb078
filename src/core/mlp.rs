//! A small multilayer perceptron classifier: one ReLU hidden layer, softmax output, trained by
//! mini-batch Adam on the cross-entropy with an L2 penalty, as scikit-learn's `MLPClassifier`
//! (`activation="relu"`, `solver="adam"`) does.
//!
//! Used as the frame classifier of the hybrid segmenter (`pipeline::segmentation`): its
//! posteriors p(label | x) divided by the label priors are the "scaled likelihoods" of the hybrid
//! HMM/ANN approach (Bourlard & Morgan, *Connectionist Speech Recognition*, 1994, ch. 7), decoded
//! by the grammar HMM.
//!
//! Formulas (per mini-batch B of size b):
//! - forward: h = max(0, X W₁ + b₁), z = h W₂ + b₂, p = softmax(z) (row-wise, shifted by max z);
//! - loss: L = −(1/b) Σ ln p[y] + (α / 2b) (‖W₁‖² + ‖W₂‖²) (scikit-learn's `_backprop`);
//! - gradients: δ₂ = (p − onehot(y)) / b, ∇W₂ = hᵀ δ₂ + (α/b) W₂, δ₁ = (δ₂ W₂ᵀ) ⊙ [h > 0],
//!   ∇W₁ = Xᵀ δ₁ + (α/b) W₁;
//! - Adam (Kingma & Ba, ICLR 2015, Algorithm 1): m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g²,
//!   θ ← θ − η √(1−β₂ᵗ)/(1−β₁ᵗ) · m / (√v + ε);
//! - initialisation: Glorot uniform, U(±√(6 / (fan_in + fan_out))) (scikit-learn's `_init_coef`
//!   with the ReLU factor 6).
//!
//! Matrix products use `matrixmultiply::sgemm` (f32): the data are standardised features, f32 is
//! ample, and it halves memory traffic.

use crate::core::linalg::Matrix;
use crate::core::progress::{OnProgress, Progress};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MlpError {
    #[error("no training samples")]
    Empty,
    #[error("{what} has {got} rows, the features have {expected}")]
    Length {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("label {label} at sample {index} is out of range (n_classes = {n_classes})")]
    LabelOutOfRange {
        index: usize,
        label: usize,
        n_classes: usize,
    },
    #[error("sample {row} feature {col} is not finite: clean or drop the frame before training")]
    NonFinite { row: usize, col: usize },
    #[error("the model has {expected} inputs, got {got} feature columns")]
    Dimension { expected: usize, got: usize },
    #[error("invalid parameter {name} = {value}: {why}")]
    Param {
        name: &'static str,
        value: f64,
        why: &'static str,
    },
    #[error("training diverged (non-finite loss at epoch {epoch}): lower learning_rate")]
    Diverged { epoch: usize },
    #[error("cancelled")]
    Cancelled,
}

/// Training parameters (defaults close to scikit-learn's `MLPClassifier`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MlpParams {
    pub hidden: usize,
    /// L2 penalty α.
    pub alpha: f64,
    pub learning_rate: f64,
    pub batch_size: usize,
    pub max_epochs: usize,
    /// Stop when the validation loss has not improved by `tol` for this many epochs (only with
    /// validation data); the best epoch's weights are kept.
    pub patience: usize,
    pub tol: f64,
    pub seed: u64,
}

impl Default for MlpParams {
    fn default() -> Self {
        MlpParams {
            hidden: 128,
            alpha: 1e-3,
            learning_rate: 1e-3,
            batch_size: 200,
            max_epochs: 60,
            patience: 6,
            tol: 1e-4,
            seed: 0,
        }
    }
}

/// A fitted classifier.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MlpClassifier {
    n_in: usize,
    n_hidden: usize,
    n_classes: usize,
    /// n_in × n_hidden, row-major.
    w1: Vec<f32>,
    b1: Vec<f32>,
    /// n_hidden × n_classes, row-major.
    w2: Vec<f32>,
    b2: Vec<f32>,
    /// Training loss per epoch, and validation loss per epoch when validation data were given.
    pub loss_curve: Vec<f64>,
    pub validation_curve: Vec<f64>,
}

/// C (m×n) = A (m×k) · B (k×n) + beta · C, all row-major; `ta`/`tb` use the transposes.
#[allow(clippy::too_many_arguments)] // mirrors BLAS gemm
fn gemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    ta: bool,
    b: &[f32],
    tb: bool,
    beta: f32,
    c: &mut [f32],
) {
    debug_assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    // Row-major A (m×k): row stride k, column stride 1; its transpose view is stored k×m.
    let (rsa, csa) = if ta { (1, m as isize) } else { (k as isize, 1) };
    let (rsb, csb) = if tb { (1, k as isize) } else { (n as isize, 1) };
    // SAFETY: the slices hold at least m·k, k·n and m·n elements (checked above in debug, and
    // by construction at every call site), and the strides describe those row-major layouts.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa,
            csa,
            b.as_ptr(),
            rsb,
            csb,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

impl MlpParams {
    fn check(&self) -> Result<(), MlpError> {
        let p = |name, value: f64, why| Err(MlpError::Param { name, value, why });
        if self.hidden == 0 {
            return p("hidden", 0.0, "needs at least one hidden unit");
        }
        if !(self.alpha.is_finite() && self.alpha >= 0.0) {
            return p("alpha", self.alpha, "must be finite and >= 0");
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return p(
                "learning_rate",
                self.learning_rate,
                "must be finite and > 0",
            );
        }
        if self.batch_size == 0 {
            return p("batch_size", 0.0, "must be >= 1");
        }
        if self.max_epochs == 0 {
            return p("max_epochs", 0.0, "must be >= 1");
        }
        if !(self.tol.is_finite() && self.tol >= 0.0) {
            return p("tol", self.tol, "must be finite and >= 0");
        }
        Ok(())
    }

    /// Train on `x` (n × d) with labels `y` in `0..n_classes`. With `validation`, training stops
    /// early on the validation loss and keeps the best epoch. Reports
    /// `Progress { phase: "mlp", step: epoch, value: training loss }`; `Break` cancels.
    pub fn fit(
        &self,
        x: &Matrix,
        y: &[usize],
        n_classes: usize,
        validation: Option<(&Matrix, &[usize])>,
        on_progress: OnProgress<'_>,
    ) -> Result<MlpClassifier, MlpError> {
        self.check()?;
        check_data(x, y, n_classes, "labels")?;
        if let Some((vx, vy)) = validation {
            check_data(vx, vy, n_classes, "validation labels")?;
            if vx.cols() != x.cols() {
                return Err(MlpError::Dimension {
                    expected: x.cols(),
                    got: vx.cols(),
                });
            }
        }
        let (n, d, h, c) = (x.rows(), x.cols(), self.hidden, n_classes);
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut init = |fan_in: usize, fan_out: usize| -> Vec<f32> {
            let bound = (6.0 / (fan_in + fan_out) as f64).sqrt();
            (0..fan_in * fan_out)
                .map(|_| rng.gen_range(-bound..bound) as f32)
                .collect()
        };
        let mut model = MlpClassifier {
            n_in: d,
            n_hidden: h,
            n_classes: c,
            w1: init(d, h),
            b1: vec![0.0; h],
            w2: init(h, c),
            b2: vec![0.0; c],
            loss_curve: Vec::new(),
            validation_curve: Vec::new(),
        };
        let xf: Vec<f32> = x.as_slice().iter().map(|&v| v as f32).collect();
        let n_params = d * h + h + h * c + c;
        let mut m_adam = vec![0.0f32; n_params];
        let mut v_adam = vec![0.0f32; n_params];
        let mut grad = vec![0.0f32; n_params];
        let (beta1, beta2, eps) = (0.9f64, 0.999f64, 1e-8f32);
        let mut order: Vec<usize> = (0..n).collect();
        let bs = self.batch_size.min(n);
        let mut xb = vec![0.0f32; bs * d];
        let mut hb = vec![0.0f32; bs * h];
        let mut zb = vec![0.0f32; bs * c];
        let mut dh = vec![0.0f32; bs * h];
        let mut t_step = 0i32;
        let mut best: Option<(f64, MlpClassifier)> = None;
        let mut since_best = 0usize;
        for epoch in 1..=self.max_epochs {
            order.shuffle(&mut rng);
            let mut loss_sum = 0.0f64;
            for chunk in order.chunks(bs) {
                let b = chunk.len();
                for (r, &i) in chunk.iter().enumerate() {
                    xb[r * d..(r + 1) * d].copy_from_slice(&xf[i * d..(i + 1) * d]);
                }
                model.forward(&xb[..b * d], b, &mut hb[..b * h], &mut zb[..b * c]);
                // δ₂ = (p − onehot) / b, in place of z.
                for (r, &i) in chunk.iter().enumerate() {
                    let z = &mut zb[r * c..(r + 1) * c];
                    let mx = z.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    let mut s = 0.0f32;
                    for v in z.iter_mut() {
                        *v = (*v - mx).exp();
                        s += *v;
                    }
                    let yi = y[i];
                    loss_sum -= ((z[yi] / s).max(1e-30) as f64).ln();
                    for v in z.iter_mut() {
                        *v /= s * b as f32;
                    }
                    z[yi] -= 1.0 / b as f32;
                }
                let (gw1, rest) = grad.split_at_mut(d * h);
                let (gb1, rest) = rest.split_at_mut(h);
                let (gw2, gb2) = rest.split_at_mut(h * c);
                let reg = (self.alpha / b as f64) as f32;
                // ∇W₂ = hᵀ δ₂ + (α/b) W₂
                gw2.copy_from_slice(&model.w2);
                gemm(h, b, c, &hb[..b * h], true, &zb[..b * c], false, reg, gw2);
                gb2.fill(0.0);
                for r in 0..b {
                    for (g, v) in gb2.iter_mut().zip(&zb[r * c..(r + 1) * c]) {
                        *g += v;
                    }
                }
                // δ₁ = (δ₂ W₂ᵀ) ⊙ [h > 0]
                gemm(
                    b,
                    c,
                    h,
                    &zb[..b * c],
                    false,
                    &model.w2,
                    true,
                    0.0,
                    &mut dh[..b * h],
                );
                for (g, &hv) in dh[..b * h].iter_mut().zip(&hb[..b * h]) {
                    if hv <= 0.0 {
                        *g = 0.0;
                    }
                }
                gw1.copy_from_slice(&model.w1);
                gemm(d, b, h, &xb[..b * d], true, &dh[..b * h], false, reg, gw1);
                gb1.fill(0.0);
                for r in 0..b {
                    for (g, v) in gb1.iter_mut().zip(&dh[r * h..(r + 1) * h]) {
                        *g += v;
                    }
                }
                t_step += 1;
                let lr = (self.learning_rate * (1.0 - beta2.powi(t_step)).sqrt()
                    / (1.0 - beta1.powi(t_step))) as f32;
                let (b1f, b2f) = (beta1 as f32, beta2 as f32);
                let params = model.params_mut();
                let mut k = 0;
                for p in params {
                    for w in p.iter_mut() {
                        let g = grad[k];
                        m_adam[k] = b1f * m_adam[k] + (1.0 - b1f) * g;
                        v_adam[k] = b2f * v_adam[k] + (1.0 - b2f) * g * g;
                        *w -= lr * m_adam[k] / (v_adam[k].sqrt() + eps);
                        k += 1;
                    }
                }
            }
            let train_loss = loss_sum / n as f64;
            if !train_loss.is_finite() {
                return Err(MlpError::Diverged { epoch });
            }
            model.loss_curve.push(train_loss);
            let mut stop = false;
            if let Some((vx, vy)) = validation {
                let vl = model.loss(vx, vy)?;
                model.validation_curve.push(vl);
                let improved = best.as_ref().is_none_or(|(b, _)| vl < *b - self.tol);
                if improved {
                    best = Some((vl, model.clone()));
                    since_best = 0;
                } else {
                    since_best += 1;
                    stop = since_best >= self.patience;
                }
            }
            let report = Progress {
                phase: "mlp",
                step: epoch,
                total: Some(self.max_epochs),
                value: Some(train_loss),
            };
            if let ControlFlow::Break(()) = on_progress(report) {
                return Err(MlpError::Cancelled);
            }
            if stop {
                break;
            }
        }
        Ok(match best {
            Some((_, mut b)) => {
                b.loss_curve = model.loss_curve;
                b.validation_curve = model.validation_curve;
                b
            }
            None => model,
        })
    }
}

fn check_data(
    x: &Matrix,
    y: &[usize],
    n_classes: usize,
    what: &'static str,
) -> Result<(), MlpError> {
    if x.rows() == 0 || x.cols() == 0 {
        return Err(MlpError::Empty);
    }
    if y.len() != x.rows() {
        return Err(MlpError::Length {
            what,
            expected: x.rows(),
            got: y.len(),
        });
    }
    if let Some((index, &label)) = y.iter().enumerate().find(|(_, l)| **l >= n_classes) {
        return Err(MlpError::LabelOutOfRange {
            index,
            label,
            n_classes,
        });
    }
    if let Some((row, col)) = x.first_non_finite() {
        return Err(MlpError::NonFinite { row, col });
    }
    Ok(())
}

impl MlpClassifier {
    /// Build a classifier from weights (row-major W₁ n_in × hidden, W₂ hidden × n_classes), for
    /// reference checks against other implementations.
    pub fn from_weights(
        n_in: usize,
        w1: Vec<f32>,
        b1: Vec<f32>,
        w2: Vec<f32>,
        b2: Vec<f32>,
    ) -> Result<Self, MlpError> {
        let h = b1.len();
        let c = b2.len();
        if n_in == 0 || h == 0 || c == 0 || w1.len() != n_in * h || w2.len() != h * c {
            return Err(MlpError::Dimension {
                expected: n_in * h,
                got: w1.len(),
            });
        }
        Ok(MlpClassifier {
            n_in,
            n_hidden: h,
            n_classes: c,
            w1,
            b1,
            w2,
            b2,
            loss_curve: Vec::new(),
            validation_curve: Vec::new(),
        })
    }

    pub fn n_features(&self) -> usize {
        self.n_in
    }
    pub fn n_classes(&self) -> usize {
        self.n_classes
    }

    fn params_mut(&mut self) -> [&mut Vec<f32>; 4] {
        [&mut self.w1, &mut self.b1, &mut self.w2, &mut self.b2]
    }

    /// h = relu(X W₁ + b₁), z = h W₂ + b₂ for a batch of `b` rows.
    fn forward(&self, x: &[f32], b: usize, hb: &mut [f32], zb: &mut [f32]) {
        let (d, h, c) = (self.n_in, self.n_hidden, self.n_classes);
        for r in 0..b {
            hb[r * h..(r + 1) * h].copy_from_slice(&self.b1);
            zb[r * c..(r + 1) * c].copy_from_slice(&self.b2);
        }
        gemm(b, d, h, x, false, &self.w1, false, 1.0, hb);
        for v in hb.iter_mut() {
            *v = v.max(0.0);
        }
        gemm(b, h, c, hb, false, &self.w2, false, 1.0, zb);
    }

    /// ln p(class | xₜ) for every row, row-major n × n_classes (log-softmax, computed stably).
    pub fn predict_log_proba(&self, x: &Matrix) -> Result<Vec<f64>, MlpError> {
        if x.cols() != self.n_in {
            return Err(MlpError::Dimension {
                expected: self.n_in,
                got: x.cols(),
            });
        }
        if let Some((row, col)) = x.first_non_finite() {
            return Err(MlpError::NonFinite { row, col });
        }
        let (n, d, h, c) = (x.rows(), self.n_in, self.n_hidden, self.n_classes);
        let mut out = Vec::with_capacity(n * c);
        const CHUNK: usize = 1024;
        let mut hb = vec![0.0f32; CHUNK * h];
        let mut zb = vec![0.0f32; CHUNK * c];
        let mut xb = vec![0.0f32; CHUNK * d];
        for start in (0..n).step_by(CHUNK) {
            let b = CHUNK.min(n - start);
            for (dst, &v) in xb[..b * d]
                .iter_mut()
                .zip(&x.as_slice()[start * d..(start + b) * d])
            {
                *dst = v as f32;
            }
            self.forward(&xb[..b * d], b, &mut hb[..b * h], &mut zb[..b * c]);
            for r in 0..b {
                let z = &zb[r * c..(r + 1) * c];
                let mx = z.iter().copied().fold(f32::NEG_INFINITY, f32::max) as f64;
                let lse = mx + z.iter().map(|&v| (v as f64 - mx).exp()).sum::<f64>().ln();
                out.extend(z.iter().map(|&v| v as f64 - lse));
            }
        }
        Ok(out)
    }

    /// Mean cross-entropy of `y` under the model (without the penalty).
    pub fn loss(&self, x: &Matrix, y: &[usize]) -> Result<f64, MlpError> {
        check_data(x, y, self.n_classes, "labels")?;
        let lp = self.predict_log_proba(x)?;
        let c = self.n_classes;
        Ok(-y
            .iter()
            .enumerate()
            .map(|(i, &l)| lp[i * c + l])
            .sum::<f64>()
            / y.len() as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::progress::no_progress;

    fn blobs(n: usize, seed: u64) -> (Matrix, Vec<usize>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let centres = [[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]];
        let mut data = Vec::new();
        let mut y = Vec::new();
        for i in 0..n {
            let k = i % 3;
            data.push(centres[k][0] + rng.gen_range(-0.5..0.5));
            data.push(centres[k][1] + rng.gen_range(-0.5..0.5));
            y.push(k);
        }
        (Matrix::new(n, 2, data).unwrap(), y)
    }

    #[test]
    fn separable_blobs_are_learnt_and_the_loss_falls() {
        let (x, y) = blobs(300, 1);
        let p = MlpParams {
            hidden: 16,
            max_epochs: 80,
            learning_rate: 1e-2,
            ..Default::default()
        };
        let m = p.fit(&x, &y, 3, None, &mut no_progress).unwrap();
        let lp = m.predict_log_proba(&x).unwrap();
        let correct = (0..300)
            .filter(|&i| {
                let r = &lp[i * 3..i * 3 + 3];
                let arg = (0..3).max_by(|&a, &b| r[a].total_cmp(&r[b])).unwrap();
                arg == y[i]
            })
            .count();
        assert_eq!(correct, 300);
        assert!(m.loss_curve.last().unwrap() < &(0.2 * m.loss_curve[0]));
        // Rows are log-probabilities.
        for i in 0..300 {
            let s: f64 = lp[i * 3..i * 3 + 3].iter().map(|v| v.exp()).sum();
            assert!((s - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn training_is_reproducible_for_a_seed() {
        let (x, y) = blobs(90, 2);
        let p = MlpParams {
            hidden: 8,
            max_epochs: 5,
            ..Default::default()
        };
        let a = p.fit(&x, &y, 3, None, &mut no_progress).unwrap();
        let b = p.fit(&x, &y, 3, None, &mut no_progress).unwrap();
        assert_eq!(a, b);
        let c = MlpParams { seed: 9, ..p }
            .fit(&x, &y, 3, None, &mut no_progress)
            .unwrap();
        assert_ne!(a.w1, c.w1);
    }

    #[test]
    fn early_stopping_keeps_the_best_validation_epoch() {
        let (x, y) = blobs(150, 3);
        let (vx, vy) = blobs(60, 4);
        let p = MlpParams {
            hidden: 8,
            max_epochs: 40,
            patience: 3,
            ..Default::default()
        };
        let m = p
            .fit(&x, &y, 3, Some((&vx, &vy)), &mut no_progress)
            .unwrap();
        let best = m
            .validation_curve
            .iter()
            .copied()
            .fold(f64::INFINITY, f64::min);
        assert!((m.loss(&vx, &vy).unwrap() - best).abs() < 1e-9);
    }

    #[test]
    fn bad_inputs_are_named_errors() {
        let (x, y) = blobs(30, 5);
        let ok = MlpParams::default();
        assert!(matches!(
            ok.fit(&x, &y[..10], 3, None, &mut no_progress),
            Err(MlpError::Length { .. })
        ));
        assert!(matches!(
            ok.fit(&x, &y, 2, None, &mut no_progress),
            Err(MlpError::LabelOutOfRange { .. })
        ));
        let mut bad = x.clone();
        bad.set(4, 1, f64::NAN);
        assert_eq!(
            ok.fit(&bad, &y, 3, None, &mut no_progress),
            Err(MlpError::NonFinite { row: 4, col: 1 })
        );
        for p in [
            MlpParams {
                hidden: 0,
                ..ok.clone()
            },
            MlpParams {
                alpha: -1.0,
                ..ok.clone()
            },
            MlpParams {
                learning_rate: 0.0,
                ..ok.clone()
            },
            MlpParams {
                batch_size: 0,
                ..ok.clone()
            },
            MlpParams {
                max_epochs: 0,
                ..ok.clone()
            },
            MlpParams {
                tol: f64::NAN,
                ..ok.clone()
            },
        ] {
            assert!(matches!(
                p.fit(&x, &y, 3, None, &mut no_progress),
                Err(MlpError::Param { .. })
            ));
        }
        let m = ok.fit(&x, &y, 3, None, &mut no_progress).unwrap();
        assert!(matches!(
            m.predict_log_proba(&Matrix::zeros(2, 3)),
            Err(MlpError::Dimension { .. })
        ));
    }

    #[test]
    fn a_cancel_stops_training() {
        let (x, y) = blobs(30, 6);
        let mut calls = 0;
        let r = MlpParams::default().fit(&x, &y, 3, None, &mut |_| {
            calls += 1;
            ControlFlow::Break(())
        });
        assert_eq!(r, Err(MlpError::Cancelled));
        assert_eq!(calls, 1);
    }

    #[test]
    fn models_are_send_and_sync() {
        fn check<T: Send + Sync>() {}
        check::<MlpClassifier>();
        check::<MlpParams>();
    }
}
