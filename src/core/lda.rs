//! Linear discriminant analysis with a shrunk pooled covariance, and the standardisation (with
//! mean imputation of missing values) that goes in front of it.
//!
//! [`ShrinkageLda`] follows scikit-learn's `LinearDiscriminantAnalysis(solver="lsqr",
//! shrinkage=α)` step for step (Hastie, Tibshirani & Friedman, *The Elements of Statistical
//! Learning*, 2nd ed., §4.3 and §4.3.1 "regularized discriminant analysis"; Ledoit & Wolf 2004
//! for the shrinkage target), so that both give the same coefficients and decision values:
//! * priors πₖ = nₖ / n (the class frequencies);
//! * per class the biased empirical covariance Sₖ = (1/nₖ) Σ (x − μₖ)(x − μₖ)ᵀ, shrunk towards
//!   a multiple of the identity, Ŝₖ = (1 − α) Sₖ + α (tr Sₖ / d) I;
//! * the within-class covariance Σ = Σₖ πₖ Ŝₖ;
//! * coefficients wₖ = Σ⁻¹ μₖ and intercepts bₖ = −½ μₖᵀ Σ⁻¹ μₖ + ln πₖ, so that the decision
//!   value δₖ(x) = wₖᵀ x + bₖ is ln πₖ p(x | k) up to a term common to all classes; the
//!   predicted class is the argmax and softmax(δ) is the posterior.
//!
//! α = 1 makes Σ a multiple of the identity: nearest centroid (Euclidean) with a prior term.
//! α must be in (0, 1] here so that Σ is positive definite (scikit-learn allows 0 and then
//! solves by least squares).

use serde::{Deserialize, Serialize};

use super::linalg::{
    Matrix, backward_substitute_transposed, cholesky_in_place, forward_substitute,
};

/// Problems fitting or applying the discriminant.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LdaError {
    #[error("shrinkage {0} is outside (0, 1]: choose a value in (0, 1] (1 = nearest centroid)")]
    Shrinkage(f64),
    #[error("no training samples")]
    Empty,
    #[error("{labels} labels for {rows} samples: give one label per row")]
    Labels { rows: usize, labels: usize },
    #[error("label {label} is not below the number of classes {n_classes}")]
    Label { label: usize, n_classes: usize },
    #[error("class {0} has no training samples: drop it or give it samples")]
    EmptyClass(usize),
    #[error("sample {row}, feature {col} is not finite: impute or drop it before the fit")]
    NonFinite { row: usize, col: usize },
    #[error(
        "the within-class covariance is singular (every feature constant within every class): give features that vary"
    )]
    Singular,
    #[error("{got} features, the model has {expected}")]
    Features { expected: usize, got: usize },
}

/// Settings of [`ShrinkageLda::fit`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShrinkageLda {
    /// α of Ŝₖ = (1 − α) Sₖ + α (tr Sₖ / d) I, in (0, 1].
    pub shrinkage: f64,
}

/// A fitted discriminant: per class its mean, coefficient vector and intercept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LdaModel {
    pub shrinkage: f64,
    /// n_classes × d class means.
    pub means: Matrix,
    /// n_classes × d coefficients wₖ = Σ⁻¹ μₖ.
    pub coef: Matrix,
    pub intercept: Vec<f64>,
    pub priors: Vec<f64>,
}

impl ShrinkageLda {
    pub fn new(shrinkage: f64) -> Self {
        ShrinkageLda { shrinkage }
    }

    /// Fit on samples `x` (one per row) with labels `y` in `0..n_classes`; every class needs
    /// at least one sample.
    pub fn fit(&self, x: &Matrix, y: &[usize], n_classes: usize) -> Result<LdaModel, LdaError> {
        let a = self.shrinkage;
        if !(a > 0.0 && a <= 1.0) {
            return Err(LdaError::Shrinkage(a));
        }
        let (n, d) = (x.rows(), x.cols());
        if n == 0 || n_classes == 0 {
            return Err(LdaError::Empty);
        }
        if y.len() != n {
            return Err(LdaError::Labels {
                rows: n,
                labels: y.len(),
            });
        }
        if let Some(&label) = y.iter().find(|&&l| l >= n_classes) {
            return Err(LdaError::Label { label, n_classes });
        }
        if let Some((row, col)) = x.first_non_finite() {
            return Err(LdaError::NonFinite { row, col });
        }
        let mut counts = vec![0usize; n_classes];
        let mut means = Matrix::zeros(n_classes, d);
        for (i, &k) in y.iter().enumerate() {
            counts[k] += 1;
            for (m, v) in means.row_mut(k).iter_mut().zip(x.row(i)) {
                *m += v;
            }
        }
        if let Some(k) = counts.iter().position(|&c| c == 0) {
            return Err(LdaError::EmptyClass(k));
        }
        for (k, &c) in counts.iter().enumerate() {
            for m in means.row_mut(k) {
                *m /= c as f64;
            }
        }
        let priors: Vec<f64> = counts.iter().map(|&c| c as f64 / n as f64).collect();
        // Σ = Σₖ πₖ [(1 − α) Sₖ + α (tr Sₖ / d) I]
        let mut sigma = vec![0.0; d * d];
        for k in 0..n_classes {
            let mut s = vec![0.0; d * d];
            for (i, _) in y.iter().enumerate().filter(|(_, l)| **l == k) {
                let r: Vec<f64> = x
                    .row(i)
                    .iter()
                    .zip(means.row(k))
                    .map(|(v, m)| v - m)
                    .collect();
                for p in 0..d {
                    for q in 0..d {
                        s[p * d + q] += r[p] * r[q];
                    }
                }
            }
            let nk = counts[k] as f64;
            let trace: f64 = (0..d).map(|p| s[p * d + p]).sum::<f64>() / nk;
            for p in 0..d {
                for q in 0..d {
                    let mut v = (1.0 - a) * s[p * d + q] / nk;
                    if p == q {
                        v += a * trace / d as f64;
                    }
                    sigma[p * d + q] += priors[k] * v;
                }
            }
        }
        cholesky_in_place(&mut sigma, d).map_err(|_| LdaError::Singular)?;
        let mut coef = Matrix::zeros(n_classes, d);
        let mut intercept = Vec::with_capacity(n_classes);
        for (k, prior) in priors.iter().enumerate() {
            let mut w = means.row(k).to_vec();
            forward_substitute(&sigma, d, &mut w);
            backward_substitute_transposed(&sigma, d, &mut w);
            let quad: f64 = w.iter().zip(means.row(k)).map(|(a, b)| a * b).sum();
            intercept.push(-0.5 * quad + prior.ln());
            coef.row_mut(k).copy_from_slice(&w);
        }
        Ok(LdaModel {
            shrinkage: a,
            means,
            coef,
            intercept,
            priors,
        })
    }
}

impl LdaModel {
    pub fn n_classes(&self) -> usize {
        self.intercept.len()
    }

    pub fn n_features(&self) -> usize {
        self.coef.cols()
    }

    /// δₖ(x) = wₖᵀ x + bₖ per class (scikit-learn's `decision_function`).
    pub fn decision_function(&self, x: &[f64]) -> Result<Vec<f64>, LdaError> {
        if x.len() != self.n_features() {
            return Err(LdaError::Features {
                expected: self.n_features(),
                got: x.len(),
            });
        }
        Ok(crate::core::linalg::linear_scores(
            &self.coef,
            &self.intercept,
            x,
        ))
    }

    /// softmax(δ(x)): the posterior P(k | x) under the model (`predict_proba`).
    pub fn predict_proba(&self, x: &[f64]) -> Result<Vec<f64>, LdaError> {
        let d = self.decision_function(x)?;
        let m = d.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let e: Vec<f64> = d.iter().map(|v| (v - m).exp()).collect();
        let s: f64 = e.iter().sum();
        Ok(e.into_iter().map(|v| v / s).collect())
    }

    /// The class of the largest decision value (the first on ties, as numpy's argmax).
    pub fn predict(&self, x: &[f64]) -> Result<usize, LdaError> {
        let d = self.decision_function(x)?;
        Ok(argmax(&d))
    }
}

/// Index of the largest value, the first on ties; 0 for an empty slice.
pub fn argmax(v: &[f64]) -> usize {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = i;
        }
    }
    best
}

/// Per feature the training mean and standard deviation (population, ddof 0, as scikit-learn's
/// `StandardScaler`), with missing values (NaN) left out of both and replaced by the mean when
/// transforming (`SimpleImputer(strategy="mean")` before the scaler). A feature that is missing
/// in every training sample has mean 0; a constant one has scale 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Standardizer {
    pub mean: Vec<f64>,
    pub scale: Vec<f64>,
}

impl Standardizer {
    /// Fit on the rows of `x` (NaN = missing).
    pub fn fit(x: &Matrix) -> Standardizer {
        let d = x.cols();
        let mut mean = vec![0.0; d];
        let mut scale = vec![1.0; d];
        for j in 0..d {
            let v: Vec<f64> = x
                .iter_rows()
                .map(|r| r[j])
                .filter(|v| v.is_finite())
                .collect();
            if v.is_empty() {
                continue;
            }
            let m = v.iter().sum::<f64>() / v.len() as f64;
            mean[j] = m;
            // With imputation first, the imputed values sit at the mean: the variance is the
            // observed sum of squares over all n rows.
            let ss: f64 = v.iter().map(|a| (a - m).powi(2)).sum();
            let sd = (ss / x.rows() as f64).sqrt();
            // scikit-learn leaves a feature with (near-)zero variance unscaled.
            scale[j] = if sd > 10.0 * f64::EPSILON * m.abs().max(1.0) {
                sd
            } else {
                1.0
            };
        }
        Standardizer { mean, scale }
    }

    /// (x − mean) / scale, a missing or non-finite value at the mean (0).
    pub fn transform(&self, x: &[f64]) -> Vec<f64> {
        x.iter()
            .zip(self.mean.iter().zip(&self.scale))
            .map(|(v, (m, s))| if v.is_finite() { (v - m) / s } else { 0.0 })
            .collect()
    }

    /// [`Standardizer::transform`] of every row.
    pub fn transform_rows(&self, x: &Matrix) -> Matrix {
        let mut out = Matrix::zeros(x.rows(), x.cols());
        for i in 0..x.rows() {
            out.row_mut(i).copy_from_slice(&self.transform(x.row(i)));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(rows: &[&[f64]]) -> Matrix {
        Matrix::from_rows(rows).expect("rows")
    }

    #[test]
    fn two_points_per_class_known_answer() {
        // Class 0 at (0, ±1), class 1 at (4, ±1): S₀ = S₁ = diag(0, 1), tr/d = ½.
        // α = ½: Σ = diag(¼, ¾); w₀ = 0, w₁ = (16, 0); b₀ = ln ½, b₁ = −32 + ln ½.
        let x = m(&[&[0.0, 1.0], &[0.0, -1.0], &[4.0, 1.0], &[4.0, -1.0]]);
        let f = ShrinkageLda::new(0.5)
            .fit(&x, &[0, 0, 1, 1], 2)
            .expect("fit");
        assert!(f.coef.row(0).iter().all(|v| v.abs() < 1e-12));
        assert!((f.coef.get(1, 0) - 16.0).abs() < 1e-12 && f.coef.get(1, 1).abs() < 1e-12);
        assert!((f.intercept[0] - 0.5f64.ln()).abs() < 1e-12);
        assert!((f.intercept[1] - (-32.0 + 0.5f64.ln())).abs() < 1e-12);
        // The boundary is x = 2: δ₁ − δ₀ = 16 x − 32.
        assert_eq!(f.predict(&[1.9, 5.0]).expect("predict"), 0);
        assert_eq!(f.predict(&[2.1, -5.0]).expect("predict"), 1);
        let p = f.predict_proba(&[2.0, 0.0]).expect("proba");
        assert!((p[0] - 0.5).abs() < 1e-12 && (p[1] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn full_shrinkage_is_nearest_centroid() {
        // α = 1: Σ = σ² I with σ² = Σₖ πₖ tr Sₖ / d. Class 0: (0, 0), (1, 3), mean (½, 3/2), variances
        // ¼ and 9/4; class 1: (5, 1), (6, 2), variances ¼, ¼; class 2: one point. σ² = (0.4 · 2.5 +
        // 0.4 · 0.5) / 2 = 0.6. Then δₖ − δⱼ = −(‖x − μₖ‖² − ‖x − μⱼ‖²) / (2σ²) + ln(πₖ / πⱼ).
        let x = m(&[
            &[0.0, 0.0],
            &[1.0, 3.0],
            &[5.0, 1.0],
            &[6.0, 2.0],
            &[3.0, 9.0],
        ]);
        let f = ShrinkageLda::new(1.0)
            .fit(&x, &[0, 0, 1, 1, 2], 3)
            .expect("fit");
        let s2 = 0.6;
        for probe in [[0.5, 1.0], [4.0, 4.0], [2.0, 8.0]] {
            let d = f.decision_function(&probe).expect("δ");
            let q = |k: usize| -> f64 {
                probe
                    .iter()
                    .zip(f.means.row(k))
                    .map(|(a, b)| (a - b).powi(2))
                    .sum()
            };
            for k in 1..3 {
                let want = -(q(k) - q(0)) / (2.0 * s2) + (f.priors[k] / f.priors[0]).ln();
                assert!(
                    (d[k] - d[0] - want).abs() < 1e-9,
                    "{k}: {} vs {want}",
                    d[k] - d[0]
                );
            }
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let x = m(&[&[0.0], &[1.0]]);
        assert_eq!(
            ShrinkageLda::new(0.0).fit(&x, &[0, 1], 2),
            Err(LdaError::Shrinkage(0.0))
        );
        assert_eq!(
            ShrinkageLda::new(1.5).fit(&x, &[0, 1], 2),
            Err(LdaError::Shrinkage(1.5))
        );
        assert!(matches!(
            ShrinkageLda::new(f64::NAN).fit(&x, &[0, 1], 2),
            Err(LdaError::Shrinkage(_))
        ));
        assert_eq!(
            ShrinkageLda::new(0.5).fit(&x, &[0], 2),
            Err(LdaError::Labels { rows: 2, labels: 1 })
        );
        assert_eq!(
            ShrinkageLda::new(0.5).fit(&x, &[0, 0], 2),
            Err(LdaError::EmptyClass(1))
        );
        assert_eq!(
            ShrinkageLda::new(0.5).fit(&x, &[0, 2], 2),
            Err(LdaError::Label {
                label: 2,
                n_classes: 2
            })
        );
        let nan = m(&[&[0.0], &[f64::NAN]]);
        assert_eq!(
            ShrinkageLda::new(0.5).fit(&nan, &[0, 1], 2),
            Err(LdaError::NonFinite { row: 1, col: 0 })
        );
        // One sample per class: every Sₖ is 0, so is Σ.
        assert_eq!(
            ShrinkageLda::new(0.5).fit(&x, &[0, 1], 2),
            Err(LdaError::Singular)
        );
        let f = ShrinkageLda::new(0.5)
            .fit(&m(&[&[0.0], &[1.0], &[5.0], &[7.0]]), &[0, 0, 1, 1], 2)
            .expect("fit");
        assert_eq!(
            f.decision_function(&[1.0, 2.0]),
            Err(LdaError::Features {
                expected: 1,
                got: 2
            })
        );
    }

    #[test]
    fn standardizer_imputes_and_scales_like_scikit_learn() {
        // Column 0: 1, 3, NaN → mean 2, imputed row at 2, sd √(2/3). Column 1 constant → scale 1.
        // Column 2 all missing → mean 0, scale 1.
        let x = m(&[
            &[1.0, 5.0, f64::NAN],
            &[3.0, 5.0, f64::NAN],
            &[f64::NAN, 5.0, f64::NAN],
        ]);
        let s = Standardizer::fit(&x);
        assert_eq!(s.mean, vec![2.0, 5.0, 0.0]);
        assert!((s.scale[0] - (2.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(&s.scale[1..], &[1.0, 1.0]);
        let t = s.transform(&[3.0, 6.0, f64::NAN]);
        assert!((t[0] - 1.0 / (2.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(&t[1..], &[1.0, 0.0]);
    }

    #[test]
    fn models_are_send_and_sync() {
        fn ok<T: Send + Sync>() {}
        ok::<LdaModel>();
        ok::<Standardizer>();
    }
}
