//! Gaussian mixture regression (paper 000 §III-C): condition a [`GmmModel`] on some of its
//! dimensions (time by default) and return, per query, the mean and covariance of the rest.
//!
//! With the input part t and the output part s of component k,
//! μₖ = (μ_t, μ_s), Σₖ = [[Σ_t, Σ_ts], [Σ_st, Σ_s]]:
//! * βₖ(t) = πₖ 𝒩(t | μ_t,ₖ, Σ_t,ₖ) / Σᵢ πᵢ 𝒩(t | μ_t,ᵢ, Σ_t,ᵢ), computed in the log domain;
//! * μ̂ₖ(t) = μ_s,ₖ + Σ_st,ₖ Σ_t,ₖ⁻¹ (t − μ_t,ₖ);
//! * Σ̂ₖ = Σ_s,ₖ − Σ_st,ₖ Σ_t,ₖ⁻¹ Σ_ts,ₖ (the Gaussian conditional; the paper prints "+", a
//!   sign typo — see shared/papers/README.md);
//! * μ̂(t) = Σₖ βₖ μ̂ₖ;
//! * covariance, by default the exact moment-matched one
//!   Σ̂(t) = Σₖ βₖ (Σ̂ₖ + μ̂ₖ μ̂ₖᵀ) − μ̂ μ̂ᵀ, evaluated as Σₖ βₖ Σ̂ₖ + Σₖ βₖ (μ̂ₖ − μ̂)(μ̂ₖ − μ̂)ᵀ
//!   (the same quantity without the cancellation), or the paper's Σₖ βₖ² Σ̂ₖ
//!   ([`MixtureCovariance::PaperApproximation`]).
//!
//! The regression matrices Aₖ = Σ_st,ₖ Σ_t,ₖ⁻¹, the conditional covariances Σ̂ₖ and the input
//! Cholesky factors are computed once in [`Gmr::new`]; queries are then evaluated in parallel
//! chunks without allocation per query.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::gmm::GmmModel;
use super::linalg::{
    Fused, Matrix, MulAdd, Unfused, backward_substitute_transposed, cholesky_in_place,
    exp_nonpositive, forward_substitute, has_avx2_fma, lower_triangular_inverse,
};

/// What went wrong when building a regression or evaluating queries.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GmrError {
    #[error("no input dimensions given: condition on at least one (time is dimension 0)")]
    NoInputs,
    #[error("no output dimensions left: the model has {n_features} features, all used as inputs")]
    NoOutputs { n_features: usize },
    #[error("dimension {dim} does not exist: the model has {n_features} features (0-based)")]
    DimOutOfRange { dim: usize, n_features: usize },
    #[error("dimension {dim} is listed twice among the inputs and outputs")]
    DuplicateDim { dim: usize },
    #[error("queries have {got} columns but the regression has {expected} input dimensions")]
    QueryDimension { expected: usize, got: usize },
    #[error("query {row}, column {col} is not finite")]
    NonFiniteQuery { row: usize, col: usize },
    #[error(
        "query {row} is so far from every component that all responsibilities underflow: rescale the inputs or query inside the data's range"
    )]
    QueryOutOfRange { row: usize },
    #[error(
        "input covariance of component {component} is not positive definite: refit the GMM with a larger reg_covar"
    )]
    SingularInput { component: usize },
}

/// How the per-component conditional covariances are combined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum MixtureCovariance {
    /// Σₖ βₖ (Σ̂ₖ + μ̂ₖ μ̂ₖᵀ) − μ̂ μ̂ᵀ: the covariance of the conditional mixture.
    #[default]
    MomentMatched,
    /// Σₖ βₖ² Σ̂ₖ (paper 000 §III-C; ignores the spread of the component means).
    PaperApproximation,
}

/// Per-component precomputed quantities.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Conditional {
    /// ln πₖ − ½ dᵢ ln 2π + ln det L_t⁻¹.
    log_const: f64,
    mean_in: Vec<f64>,
    /// L_t⁻¹ (lower triangular, dᵢ × dᵢ), Σ_t = L_t L_tᵀ.
    inv_chol_in: Vec<f64>,
    mean_out: Vec<f64>,
    /// Aₖ = Σ_st Σ_t⁻¹ (dₒ × dᵢ, row-major).
    regression: Vec<f64>,
    /// Σ̂ₖ = Σ_s − Aₖ Σ_ts (dₒ × dₒ).
    cond_cov: Vec<f64>,
}

/// A GMM conditioned on a set of input dimensions, ready for batched queries.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Gmr {
    inputs: Vec<usize>,
    outputs: Vec<usize>,
    covariance: MixtureCovariance,
    components: Vec<Conditional>,
}

/// Means (`queries × outputs`) and covariances (`queries × outputs × outputs`, row-major).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GmrPrediction {
    pub means: Matrix,
    covariances: Vec<f64>,
}

impl GmrPrediction {
    /// Number of queries.
    pub fn len(&self) -> usize {
        self.means.rows()
    }

    pub fn is_empty(&self) -> bool {
        self.means.rows() == 0
    }

    /// Output dimension.
    pub fn n_outputs(&self) -> usize {
        self.means.cols()
    }

    /// Covariance of query `i`, row-major `outputs × outputs`.
    pub fn covariance(&self, i: usize) -> &[f64] {
        let d = self.n_outputs();
        &self.covariances[i * d * d..(i + 1) * d * d]
    }

    /// Standard deviations (square roots of the covariance diagonal) of query `i`.
    pub fn std_devs(&self, i: usize) -> Vec<f64> {
        let d = self.n_outputs();
        let c = self.covariance(i);
        (0..d).map(|j| c[j * d + j].max(0.0).sqrt()).collect()
    }
}

/// Fewest queries per parallel work item: about 0.4 ms of work at K = 8, 1 → 6 dimensions on
/// this project's machine, far above the cost of a rayon split and steal (microseconds), so
/// a second thread only ever takes whole slices of real work. A query's result does not
/// depend on the chunk it is evaluated in, so the chunking is free to follow the thread count.
const MIN_CHUNK: usize = 2048;

/// Queries per parallel work item for `q` queries on `threads` threads: one chunk on one
/// thread (no split at all), otherwise at least [`MIN_CHUNK`] and about four chunks per
/// thread so that a thread that is descheduled on a loaded machine holds back little work.
fn chunk_len(q: usize, threads: usize) -> usize {
    if threads <= 1 {
        q.max(1)
    } else {
        MIN_CHUNK.max(q.div_ceil(4 * threads))
    }
}

impl Gmr {
    /// Conditions on dimension 0 (time), predicting every other dimension.
    pub fn on_time(model: &GmmModel) -> Result<Self, GmrError> {
        Self::new(model, &[0])
    }

    /// Conditions on `inputs`, predicting all other dimensions in increasing order.
    pub fn new(model: &GmmModel, inputs: &[usize]) -> Result<Self, GmrError> {
        let outputs: Vec<usize> = (0..model.n_features())
            .filter(|d| !inputs.contains(d))
            .collect();
        Self::with_outputs(model, inputs, &outputs)
    }

    /// Conditions on `inputs` and predicts `outputs` (in that order). Dimensions in neither
    /// list are marginalised out.
    pub fn with_outputs(
        model: &GmmModel,
        inputs: &[usize],
        outputs: &[usize],
    ) -> Result<Self, GmrError> {
        let nf = model.n_features();
        if inputs.is_empty() {
            return Err(GmrError::NoInputs);
        }
        if outputs.is_empty() {
            return Err(GmrError::NoOutputs { n_features: nf });
        }
        let mut seen = vec![false; nf];
        for &dim in inputs.iter().chain(outputs) {
            if dim >= nf {
                return Err(GmrError::DimOutOfRange {
                    dim,
                    n_features: nf,
                });
            }
            if seen[dim] {
                return Err(GmrError::DuplicateDim { dim });
            }
            seen[dim] = true;
        }
        let (di, dout) = (inputs.len(), outputs.len());
        let log2pi = 0.5 * di as f64 * (2.0 * std::f64::consts::PI).ln();
        let mut components = Vec::with_capacity(model.n_components());
        for k in 0..model.n_components() {
            let mean = model.means().row(k);
            let cov = &model.covariances()[k];
            let sub = |rows: &[usize], cols: &[usize]| -> Vec<f64> {
                let mut v = Vec::with_capacity(rows.len() * cols.len());
                for &r in rows {
                    for &c in cols {
                        v.push(cov.get(r, c));
                    }
                }
                v
            };
            let mut l = sub(inputs, inputs);
            cholesky_in_place(&mut l, di).map_err(|_| GmrError::SingularInput { component: k })?;
            let inv = lower_triangular_inverse(&l, di);
            let log_det_inv: f64 = (0..di).map(|i| -l[i * di + i].ln()).sum();
            // Aₖᵀ = Σ_t⁻¹ Σ_ts: one Cholesky solve per output column.
            let sigma_ts = sub(inputs, outputs); // dᵢ × dₒ
            let mut regression = vec![0.0; dout * di];
            let mut col = vec![0.0; di];
            for o in 0..dout {
                for i in 0..di {
                    col[i] = sigma_ts[i * dout + o];
                }
                forward_substitute(&l, di, &mut col);
                backward_substitute_transposed(&l, di, &mut col);
                regression[o * di..(o + 1) * di].copy_from_slice(&col);
            }
            let sigma_s = sub(outputs, outputs);
            let mut cond_cov = vec![0.0; dout * dout];
            for a in 0..dout {
                for b in 0..=a {
                    let mut v = sigma_s[a * dout + b];
                    for i in 0..di {
                        v -= regression[a * di + i] * sigma_ts[i * dout + b];
                    }
                    cond_cov[a * dout + b] = v;
                    cond_cov[b * dout + a] = v;
                }
            }
            components.push(Conditional {
                log_const: model.weights()[k].ln() - log2pi + log_det_inv,
                mean_in: inputs.iter().map(|&i| mean[i]).collect(),
                inv_chol_in: inv,
                mean_out: outputs.iter().map(|&o| mean[o]).collect(),
                regression,
                cond_cov,
            });
        }
        Ok(Self {
            inputs: inputs.to_vec(),
            outputs: outputs.to_vec(),
            covariance: MixtureCovariance::default(),
            components,
        })
    }

    /// Chooses how the mixture covariance is formed.
    pub fn mixture_covariance(mut self, c: MixtureCovariance) -> Self {
        self.covariance = c;
        self
    }

    pub fn inputs(&self) -> &[usize] {
        &self.inputs
    }

    pub fn outputs(&self) -> &[usize] {
        &self.outputs
    }

    /// The per-component quantities laid out component-minor (index `… · K + k`), so the
    /// per-query loops over the components vectorise.
    fn packed(&self) -> Packed {
        let (di, dout, k) = (self.inputs.len(), self.outputs.len(), self.components.len());
        let ntri = dout * (dout + 1) / 2;
        let mut p = Packed {
            k,
            log_const: self.components.iter().map(|c| c.log_const).collect(),
            mean_in: vec![0.0; di * k],
            mean_out: vec![0.0; dout * k],
            regression: vec![0.0; dout * di * k],
            cond: vec![0.0; ntri * k],
        };
        for (kk, c) in self.components.iter().enumerate() {
            for i in 0..di {
                p.mean_in[i * k + kk] = c.mean_in[i];
            }
            for o in 0..dout {
                p.mean_out[o * k + kk] = c.mean_out[o];
                for i in 0..di {
                    p.regression[(o * di + i) * k + kk] = c.regression[o * di + i];
                }
            }
            let mut t = 0;
            for a in 0..dout {
                for e in 0..=a {
                    p.cond[t * k + kk] = c.cond_cov[a * dout + e];
                    t += 1;
                }
            }
        }
        p
    }

    /// Mean and covariance for each query row (`queries × inputs`).
    pub fn predict(&self, queries: &Matrix) -> Result<GmrPrediction, GmrError> {
        let (di, dout) = (self.inputs.len(), self.outputs.len());
        if queries.rows() > 0 && queries.cols() != di {
            return Err(GmrError::QueryDimension {
                expected: di,
                got: queries.cols(),
            });
        }
        if let Some((row, col)) = queries.first_non_finite() {
            return Err(GmrError::NonFiniteQuery { row, col });
        }
        let q = queries.rows();
        let packed = self.packed();
        let mut means = vec![0.0; q * dout];
        let mut covs = vec![0.0; q * dout * dout];
        let chunk = chunk_len(q, rayon::current_num_threads());
        let bad: Option<usize> = if q <= chunk {
            // One chunk: evaluated on the calling thread, no rayon job at all.
            self.predict_chunk(&packed, queries.as_slice(), &mut means, &mut covs)
                .err()
        } else {
            queries
                .as_slice()
                .par_chunks(chunk * di)
                .zip(means.par_chunks_mut(chunk * dout))
                .zip(covs.par_chunks_mut(chunk * dout * dout))
                .enumerate()
                .map(|(c, ((qs, ms), cs))| {
                    self.predict_chunk(&packed, qs, ms, cs)
                        .err()
                        .map(|local| c * chunk + local)
                })
                .reduce(|| None, |a, b| a.or(b))
        };
        if let Some(row) = bad {
            return Err(GmrError::QueryOutOfRange { row });
        }
        Ok(GmrPrediction {
            means: Matrix::new(q, dout, means).expect("q × outputs"),
            covariances: covs,
        })
    }

    fn predict_chunk(
        &self,
        p: &Packed,
        qs: &[f64],
        ms: &mut [f64],
        cs: &mut [f64],
    ) -> Result<(), usize> {
        #[cfg(target_arch = "x86_64")]
        if has_avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            return unsafe { self.predict_chunk_fma(p, qs, ms, cs) };
        }
        self.predict_chunk_impl::<Unfused>(p, qs, ms, cs)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn predict_chunk_fma(
        &self,
        p: &Packed,
        qs: &[f64],
        ms: &mut [f64],
        cs: &mut [f64],
    ) -> Result<(), usize> {
        self.predict_chunk_impl::<Fused>(p, qs, ms, cs)
    }

    /// Evaluates one chunk; `Err(local row)` when a query's responsibilities all underflow.
    ///
    /// Queries are evaluated [`LANES`] at a time with one query per lane, looping over the
    /// components: every step is the same operation on `LANES` independent queries, so the
    /// loops vectorise without horizontal sums. The last group is padded by repeating its
    /// last query; padded lanes are computed and discarded. Scratch buffers are allocated
    /// once per chunk.
    #[inline(always)]
    fn predict_chunk_impl<M: MulAdd>(
        &self,
        p: &Packed,
        qs: &[f64],
        ms: &mut [f64],
        cs: &mut [f64],
    ) -> Result<(), usize> {
        const G: usize = LANES;
        let (di, dout, k) = (self.inputs.len(), self.outputs.len(), p.k);
        let nq = qs.len() / di;
        // dt[(kk·di + i)·G + g] = t_g,i − μ_t,ₖ,i
        let mut dt = vec![0.0; k * di * G];
        // logb then β, [kk·G + g]
        let mut beta = vec![0.0; k * G];
        // μ̂ₖ − μ̂ per output: dev[(o·K + kk)·G + g]
        let mut dev = vec![0.0; dout * k * G];
        let mut tq = vec![0.0; di * G];
        let mut y = vec![0.0; di * G];
        for g0 in (0..nq).step_by(G) {
            let gn = (nq - g0).min(G);
            // Query inputs, lane-major: tq[i·G + g].
            for g in 0..G {
                let r = g0 + g.min(gn - 1);
                for i in 0..di {
                    tq[i * G + g] = qs[r * di + i];
                }
            }
            // log βₖ up to a constant: ln πₖ + ln 𝒩(t | μ_t, Σ_t) = log_const − ½ ‖L_t⁻¹ (t − μ_t)‖².
            for kk in 0..k {
                let w = &self.components[kk].inv_chol_in;
                for i in 0..di {
                    let mu = p.mean_in[i * k + kk];
                    let dst = &mut dt[(kk * di + i) * G..(kk * di + i + 1) * G];
                    for (v, &t) in dst.iter_mut().zip(&tq[i * G..(i + 1) * G]) {
                        *v = t - mu;
                    }
                }
                let lb = &mut beta[kk * G..(kk + 1) * G];
                lb.fill(p.log_const[kk]);
                let dk = &dt[kk * di * G..(kk + 1) * di * G];
                for j in 0..di {
                    // v = (L_t⁻¹ (t − μ_t))_j, lanes over queries
                    let v = &mut y[..G];
                    v.fill(0.0);
                    for l in 0..=j {
                        let c = w[j * di + l];
                        for (vv, &x) in v.iter_mut().zip(&dk[l * G..(l + 1) * G]) {
                            *vv = M::madd(c, x, *vv);
                        }
                    }
                    for (b, &vv) in lb.iter_mut().zip(v.iter()) {
                        *b = M::madd(-0.5 * vv, vv, *b);
                    }
                }
            }
            let mut mx = [f64::NEG_INFINITY; G];
            for kk in 0..k {
                for (x, &b) in mx.iter_mut().zip(&beta[kk * G..(kk + 1) * G]) {
                    *x = if b > *x { b } else { *x };
                }
            }
            if let Some(g) = mx[..gn].iter().position(|x| !x.is_finite()) {
                return Err(g0 + g);
            }
            let mut sum = [0.0; G];
            for kk in 0..k {
                for ((b, s), &x) in beta[kk * G..(kk + 1) * G]
                    .iter_mut()
                    .zip(sum.iter_mut())
                    .zip(&mx)
                {
                    *b = exp_nonpositive::<M>(*b - x);
                    *s += *b;
                }
            }
            let inv: [f64; G] = std::array::from_fn(|g| 1.0 / sum[g]);
            for kk in 0..k {
                for (b, &s) in beta[kk * G..(kk + 1) * G].iter_mut().zip(&inv) {
                    *b *= s;
                }
            }
            // μ̂ₖ = μ_s,ₖ + Aₖ (t − μ_t,ₖ), then μ̂ = Σ βₖ μ̂ₖ and the deviations μ̂ₖ − μ̂.
            for o in 0..dout {
                let dv = &mut dev[o * k * G..(o + 1) * k * G];
                let mut mean = [0.0; G];
                for kk in 0..k {
                    let row = &mut dv[kk * G..(kk + 1) * G];
                    row.fill(p.mean_out[o * k + kk]);
                    for i in 0..di {
                        let a = p.regression[(o * di + i) * k + kk];
                        for (v, &x) in row
                            .iter_mut()
                            .zip(&dt[(kk * di + i) * G..(kk * di + i + 1) * G])
                        {
                            *v = M::madd(a, x, *v);
                        }
                    }
                    for ((mm, &v), &b) in mean
                        .iter_mut()
                        .zip(row.iter())
                        .zip(&beta[kk * G..(kk + 1) * G])
                    {
                        *mm = M::madd(b, v, *mm);
                    }
                }
                for kk in 0..k {
                    for (v, &mm) in dv[kk * G..(kk + 1) * G].iter_mut().zip(&mean) {
                        *v -= mm;
                    }
                }
                for g in 0..gn {
                    ms[(g0 + g) * dout + o] = mean[g];
                }
            }
            let mut tri = 0;
            for a in 0..dout {
                for e in 0..=a {
                    let cc = &p.cond[tri * k..(tri + 1) * k];
                    let mut acc = [0.0; G];
                    match self.covariance {
                        MixtureCovariance::MomentMatched => {
                            // Σ βₖ (Σ̂ₖ + (μ̂ₖ − μ̂)(μ̂ₖ − μ̂)ᵀ)
                            for kk in 0..k {
                                let da = &dev[(a * k + kk) * G..(a * k + kk + 1) * G];
                                let de = &dev[(e * k + kk) * G..(e * k + kk + 1) * G];
                                let b = &beta[kk * G..(kk + 1) * G];
                                for g in 0..G {
                                    acc[g] = M::madd(b[g], M::madd(da[g], de[g], cc[kk]), acc[g]);
                                }
                            }
                        }
                        MixtureCovariance::PaperApproximation => {
                            // Σ βₖ² Σ̂ₖ
                            for kk in 0..k {
                                let b = &beta[kk * G..(kk + 1) * G];
                                for g in 0..G {
                                    acc[g] = M::madd(b[g] * b[g], cc[kk], acc[g]);
                                }
                            }
                        }
                    }
                    for g in 0..gn {
                        let c = &mut cs[(g0 + g) * dout * dout..(g0 + g + 1) * dout * dout];
                        c[a * dout + e] = acc[g];
                        c[e * dout + a] = acc[g];
                    }
                    tri += 1;
                }
            }
        }
        Ok(())
    }
}

/// Queries evaluated together, one per SIMD lane (two AVX2 vectors of f64).
const LANES: usize = 8;

/// Component-minor copies of the per-component quantities (see [`Gmr::packed`]).
struct Packed {
    k: usize,
    log_const: Vec<f64>,
    mean_in: Vec<f64>,
    mean_out: Vec<f64>,
    regression: Vec<f64>,
    cond: Vec<f64>,
}
