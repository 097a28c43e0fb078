//! Linear support vector classification, one-vs-rest, with the squared hinge loss and an L2
//! penalty: scikit-learn's `LinearSVC()` (liblinear) default.
//!
//! Per class k against the rest (labels yᵢ = +1 for class k, −1 otherwise) it minimises
//!   ½ ‖w̃‖² + C Σᵢ max(0, 1 − yᵢ w̃ᵀ x̃ᵢ)²,   x̃ = (x, s), w̃ = (w, b / s),
//! with the bias as one more feature of constant value s (`intercept_scaling`, 1: liblinear
//! penalises the bias like any weight), by dual coordinate descent (Hsieh, Chang, Lin, Keerthi
//! & Sundararajan, "A dual coordinate descent method for large-scale linear SVM", ICML 2008,
//! Algorithm 1 with the L2-loss diagonal Dᵢᵢ = 1 / (2C)):
//!   Gᵢ = yᵢ w̃ᵀ x̃ᵢ − 1 + αᵢ / (2C),  αᵢ ← max(αᵢ − Gᵢ / Q̄ᵢᵢ, 0),  Q̄ᵢᵢ = x̃ᵢᵀ x̃ᵢ + 1 / (2C),
//!   w̃ ← w̃ + (αᵢ,new − αᵢ,old) yᵢ x̃ᵢ,
//! sweeping the samples in order until the largest projected gradient is below `tol`. The
//! objective is strictly convex, so the minimiser is unique and a tight `tol` reaches
//! liblinear's (which visits the samples in a random order) to the tolerance of both.
//! The decision value of class k is fₖ(x) = wₖᵀ x + bₖ; the prediction is the argmax.

use serde::{Deserialize, Serialize};

use super::lda::argmax;
use super::linalg::Matrix;

/// Problems fitting or applying the classifier.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SvmError {
    #[error("C = {0} must be positive and finite")]
    C(f64),
    #[error("tol = {0} must be positive and finite")]
    Tol(f64),
    #[error("no training samples")]
    Empty,
    #[error("{labels} labels for {rows} samples: give one label per row")]
    Labels { rows: usize, labels: usize },
    #[error("label {label} is not below the number of classes {n_classes}")]
    Label { label: usize, n_classes: usize },
    #[error("one-vs-rest needs at least two classes with samples, found {0}")]
    OneClass(usize),
    #[error("sample {row}, feature {col} is not finite: impute or drop it before the fit")]
    NonFinite { row: usize, col: usize },
    #[error("{got} features, the model has {expected}")]
    Features { expected: usize, got: usize },
}

/// Settings of [`LinearSvc::fit`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LinearSvc {
    /// Inverse regularisation strength C.
    pub c: f64,
    /// Stop when every projected dual gradient is below this.
    pub tol: f64,
    /// Sweeps over the samples at most.
    pub max_iter: usize,
    /// The bias feature's value s (liblinear's `intercept_scaling`).
    pub intercept_scaling: f64,
}

impl Default for LinearSvc {
    fn default() -> Self {
        LinearSvc {
            c: 1.0,
            tol: 1e-8,
            max_iter: 100_000,
            intercept_scaling: 1.0,
        }
    }
}

/// A fitted one-vs-rest classifier: per class a weight vector and a bias.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SvmModel {
    /// n_classes × d weights.
    pub coef: Matrix,
    pub intercept: Vec<f64>,
    /// Whether each class's dual descent met `tol` within `max_iter` sweeps.
    pub converged: Vec<bool>,
}

impl LinearSvc {
    pub fn new(c: f64) -> Self {
        LinearSvc {
            c,
            ..Self::default()
        }
    }

    /// Fit on samples `x` (one per row) with labels `y` in `0..n_classes`. A class without
    /// samples gets a classifier of itself against all (its decision is always negative).
    pub fn fit(&self, x: &Matrix, y: &[usize], n_classes: usize) -> Result<SvmModel, SvmError> {
        if !(self.c > 0.0 && self.c.is_finite()) {
            return Err(SvmError::C(self.c));
        }
        if !(self.tol > 0.0 && self.tol.is_finite()) {
            return Err(SvmError::Tol(self.tol));
        }
        let (n, d) = (x.rows(), x.cols());
        if n == 0 {
            return Err(SvmError::Empty);
        }
        if y.len() != n {
            return Err(SvmError::Labels {
                rows: n,
                labels: y.len(),
            });
        }
        if let Some(&label) = y.iter().find(|&&l| l >= n_classes) {
            return Err(SvmError::Label { label, n_classes });
        }
        let present = (0..n_classes).filter(|k| y.contains(k)).count();
        if present < 2 {
            return Err(SvmError::OneClass(present));
        }
        if let Some((row, col)) = x.first_non_finite() {
            return Err(SvmError::NonFinite { row, col });
        }
        let s = self.intercept_scaling;
        let diag = 1.0 / (2.0 * self.c);
        let qii: Vec<f64> = x
            .iter_rows()
            .map(|r| r.iter().map(|v| v * v).sum::<f64>() + s * s + diag)
            .collect();
        let mut coef = Matrix::zeros(n_classes, d);
        let mut intercept = Vec::with_capacity(n_classes);
        let mut converged = Vec::with_capacity(n_classes);
        for k in 0..n_classes {
            let yk: Vec<f64> = y.iter().map(|&l| if l == k { 1.0 } else { -1.0 }).collect();
            // w̃ = (w, w_b): the bias is b = w_b · s.
            let mut w = vec![0.0; d];
            let mut wb = 0.0;
            let mut alpha = vec![0.0; n];
            let mut done = false;
            for _ in 0..self.max_iter {
                let mut max_pg = 0.0f64;
                for i in 0..n {
                    let xi = x.row(i);
                    let dot: f64 = w.iter().zip(xi).map(|(a, b)| a * b).sum::<f64>() + wb * s;
                    let g = yk[i] * dot - 1.0 + alpha[i] * diag;
                    // Projected gradient: at the bound αᵢ = 0 only a negative G may move it.
                    let pg = if alpha[i] == 0.0 { g.min(0.0) } else { g };
                    max_pg = max_pg.max(pg.abs());
                    if pg != 0.0 {
                        let old = alpha[i];
                        alpha[i] = (old - g / qii[i]).max(0.0);
                        let step = (alpha[i] - old) * yk[i];
                        for (wj, xj) in w.iter_mut().zip(xi) {
                            *wj += step * xj;
                        }
                        wb += step * s;
                    }
                }
                if max_pg < self.tol {
                    done = true;
                    break;
                }
            }
            coef.row_mut(k).copy_from_slice(&w);
            intercept.push(wb * s);
            converged.push(done);
        }
        Ok(SvmModel {
            coef,
            intercept,
            converged,
        })
    }
}

impl SvmModel {
    pub fn n_classes(&self) -> usize {
        self.intercept.len()
    }

    pub fn n_features(&self) -> usize {
        self.coef.cols()
    }

    /// fₖ(x) = wₖᵀ x + bₖ per class (scikit-learn's `decision_function`).
    pub fn decision_function(&self, x: &[f64]) -> Result<Vec<f64>, SvmError> {
        if x.len() != self.n_features() {
            return Err(SvmError::Features {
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

    /// The class of the largest decision value (the first on ties).
    pub fn predict(&self, x: &[f64]) -> Result<usize, SvmError> {
        Ok(argmax(&self.decision_function(x)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(rows: &[&[f64]]) -> Matrix {
        Matrix::from_rows(rows).expect("rows")
    }

    /// The primal objective ½‖w̃‖² + C Σ max(0, 1 − y w̃ᵀx̃)² of class k's problem.
    fn primal(x: &Matrix, y: &[usize], k: usize, c: f64, w: &[f64], b: f64) -> f64 {
        let mut v = 0.5 * (w.iter().map(|a| a * a).sum::<f64>() + b * b);
        for (i, &l) in y.iter().enumerate() {
            let yi = if l == k { 1.0 } else { -1.0 };
            let f: f64 = w.iter().zip(x.row(i)).map(|(a, b)| a * b).sum::<f64>() + b;
            v += c * (1.0 - yi * f).max(0.0).powi(2);
        }
        v
    }

    #[test]
    fn one_point_each_side_known_answer() {
        // x = −1 (class 0), +1 (class 1), C = 1, s = 1. By symmetry b = 0 and for class 1 the
        // objective ½w² + 2(1 − w)² is least at w = 4/5.
        let x = m(&[&[-1.0], &[1.0]]);
        let f = LinearSvc::new(1.0).fit(&x, &[0, 1], 2).expect("fit");
        assert!(
            (f.coef.get(1, 0) - 0.8).abs() < 1e-9,
            "{}",
            f.coef.get(1, 0)
        );
        assert!(f.intercept[1].abs() < 1e-9);
        // Two classes: the rest-classifier of class 0 is the mirror image.
        assert!((f.coef.get(0, 0) + 0.8).abs() < 1e-9);
        assert_eq!(f.converged, vec![true, true]);
        assert_eq!(f.predict(&[0.3]).expect("predict"), 1);
        assert_eq!(f.predict(&[-0.3]).expect("predict"), 0);
    }

    #[test]
    fn the_solution_is_a_minimum_of_the_primal() {
        let x = m(&[
            &[0.0, 1.0],
            &[1.0, 0.5],
            &[2.0, 2.0],
            &[3.0, 1.0],
            &[0.5, 3.0],
            &[1.5, 2.5],
        ]);
        let y = [0, 0, 1, 1, 2, 2];
        let c = 0.7;
        let f = LinearSvc::new(c).fit(&x, &y, 3).expect("fit");
        for k in 0..3 {
            let w = f.coef.row(k).to_vec();
            let b = f.intercept[k];
            let at = primal(&x, &y, k, c, &w, b);
            // Every small step in every coordinate (and the bias) raises the objective.
            for j in 0..3 {
                for h in [1e-4, -1e-4] {
                    let (mut w2, mut b2) = (w.clone(), b);
                    if j < 2 {
                        w2[j] += h;
                    } else {
                        b2 += h;
                    }
                    assert!(
                        primal(&x, &y, k, c, &w2, b2) >= at - 1e-12,
                        "class {k} coord {j}"
                    );
                }
            }
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let x = m(&[&[0.0], &[1.0]]);
        assert_eq!(
            LinearSvc::new(0.0).fit(&x, &[0, 1], 2),
            Err(SvmError::C(0.0))
        );
        assert_eq!(
            LinearSvc::new(f64::INFINITY).fit(&x, &[0, 1], 2),
            Err(SvmError::C(f64::INFINITY))
        );
        let bad_tol = LinearSvc {
            tol: 0.0,
            ..LinearSvc::default()
        };
        assert_eq!(bad_tol.fit(&x, &[0, 1], 2), Err(SvmError::Tol(0.0)));
        assert_eq!(
            LinearSvc::new(1.0).fit(&x, &[0, 0], 2),
            Err(SvmError::OneClass(1))
        );
        assert_eq!(
            LinearSvc::new(1.0).fit(&x, &[0], 2),
            Err(SvmError::Labels { rows: 2, labels: 1 })
        );
        assert_eq!(
            LinearSvc::new(1.0).fit(&x, &[0, 3], 2),
            Err(SvmError::Label {
                label: 3,
                n_classes: 2
            })
        );
        assert_eq!(
            LinearSvc::new(1.0).fit(&m(&[&[0.0], &[f64::NAN]]), &[0, 1], 2),
            Err(SvmError::NonFinite { row: 1, col: 0 })
        );
        assert_eq!(
            LinearSvc::new(1.0).fit(&Matrix::zeros(0, 1), &[], 2),
            Err(SvmError::Empty)
        );
        let f = LinearSvc::new(1.0).fit(&x, &[0, 1], 2).expect("fit");
        assert_eq!(
            f.decision_function(&[1.0, 2.0]),
            Err(SvmError::Features {
                expected: 1,
                got: 2
            })
        );
    }
}
