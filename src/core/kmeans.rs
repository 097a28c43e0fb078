//! k-means clustering: greedy k-means++ seeding, Lloyd iterations to convergence, seeded
//! restarts, empty-cluster relocation. Used to initialise the GMM (paper 000 §III-B: "This
//! algorithm requires an initial estimation, which is done through k-means clustering") and
//! as the codebook of the spectral symbols (paper 000 §III-D).
//!
//! The algorithm follows scikit-learn's `KMeans(algorithm="lloyd")` step for step so that,
//! given the same initial centres, both give the same centres, labels and inertia:
//! * the data are centred on their column means before clustering (centres shifted back);
//! * `tol` is relative: the absolute threshold is `tol · mean_j Var(x_j)`, compared with the
//!   total squared centre shift Σₖ ‖cₖ⁽ⁱ⁺¹⁾ − cₖ⁽ⁱ⁾‖²;
//! * an iteration whose labels equal the previous iteration's labels stops at once
//!   ("strict convergence"); otherwise the labels are recomputed from the final centres;
//! * a cluster left empty is re-seeded with the point farthest from its own centre (the
//!   farthest points go to the empty clusters in decreasing distance order), and that point is
//!   removed from its old cluster's mean;
//! * k-means++ is the greedy variant (Arthur & Vassilvitskii 2007 with `2 + ⌊ln K⌋` local
//!   trials per centre, keeping the candidate that lowers the potential most).
//!
//! Work is split into fixed chunks of rows processed in parallel with rayon and reduced in
//! chunk order, so results do not depend on the number of threads.

use std::ops::ControlFlow;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::linalg::{Fused, Matrix, MulAdd, Unfused, has_avx2_fma};
use super::progress::{OnProgress, Progress};

/// Rows per parallel work item. Fixed so that reductions are the same on any thread count.
const CHUNK_ROWS: usize = 1024;

/// What went wrong in a k-means fit or prediction.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KMeansError {
    #[error("n_clusters is 0: ask for at least one cluster")]
    NoClusters,
    #[error("n_init is 0: run at least one initialisation")]
    NoInit,
    #[error("max_iter is 0: allow at least one Lloyd iteration")]
    NoIterations,
    #[error("tol is {0}: give a finite tolerance ≥ 0")]
    BadTol(f64),
    #[error("the data have no rows: give at least one sample")]
    NoSamples,
    #[error("the data have no columns: give at least one feature")]
    NoFeatures,
    #[error("{n_clusters} clusters asked for but only {n_samples} samples given: lower n_clusters")]
    TooFewSamples { n_clusters: usize, n_samples: usize },
    #[error("value at row {row}, column {col} is not finite (NaN or ±∞): clean or drop it")]
    NonFinite { row: usize, col: usize },
    #[error(
        "initial centres are {rows} × {cols} but {expected_rows} × {expected_cols} are needed (n_clusters × features)"
    )]
    InitShape {
        rows: usize,
        cols: usize,
        expected_rows: usize,
        expected_cols: usize,
    },
    #[error("initial centre {row}, column {col} is not finite")]
    InitNonFinite { row: usize, col: usize },
    #[error("data have {got} features but the model was fitted on {expected}")]
    DimensionMismatch { expected: usize, got: usize },
    #[error("k-means was cancelled")]
    Cancelled,
}

/// How the centres are initialised.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum KMeansInit {
    /// Greedy k-means++ from the seeded RNG (one seeding per `n_init` restart).
    PlusPlus,
    /// These centres (`n_clusters × features`); `n_init` is then ignored (one run).
    Centres(Matrix),
}

/// k-means parameters (builder). Defaults: 10 restarts, 300 iterations, `tol = 1e-4`, seed 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KMeans {
    pub n_clusters: usize,
    pub n_init: usize,
    pub max_iter: usize,
    pub tol: f64,
    pub seed: u64,
    pub init: KMeansInit,
}

/// A fitted k-means model: the centres and the fit's summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KMeansModel {
    /// `n_clusters × features`, one centre per row.
    pub centres: Matrix,
    /// Sum of squared distances of the training samples to their closest centre.
    pub inertia: f64,
    /// Lloyd iterations of the kept run.
    pub n_iter: usize,
    /// Whether the kept run stopped by the tolerance (or unchanged labels) before `max_iter`.
    pub converged: bool,
}

/// The result of [`KMeans::fit`]: the model and the label of each training sample.
#[derive(Debug, Clone, PartialEq)]
pub struct KMeansFit {
    pub model: KMeansModel,
    pub labels: Vec<usize>,
}

impl KMeans {
    pub fn new(n_clusters: usize) -> Self {
        Self {
            n_clusters,
            n_init: 10,
            max_iter: 300,
            tol: 1e-4,
            seed: 0,
            init: KMeansInit::PlusPlus,
        }
    }

    pub fn n_init(mut self, n_init: usize) -> Self {
        self.n_init = n_init;
        self
    }

    pub fn max_iter(mut self, max_iter: usize) -> Self {
        self.max_iter = max_iter;
        self
    }

    pub fn tol(mut self, tol: f64) -> Self {
        self.tol = tol;
        self
    }

    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    pub fn init(mut self, init: KMeansInit) -> Self {
        self.init = init;
        self
    }

    /// Checks the parameters and the data's shape (the data's finiteness is checked in the
    /// first pass of [`KMeans::fit`]).
    fn check(&self, x: &Matrix) -> Result<(), KMeansError> {
        if self.n_clusters == 0 {
            return Err(KMeansError::NoClusters);
        }
        if self.n_init == 0 {
            return Err(KMeansError::NoInit);
        }
        if self.max_iter == 0 {
            return Err(KMeansError::NoIterations);
        }
        if !self.tol.is_finite() || self.tol < 0.0 {
            return Err(KMeansError::BadTol(self.tol));
        }
        if x.rows() == 0 {
            return Err(KMeansError::NoSamples);
        }
        if x.cols() == 0 {
            return Err(KMeansError::NoFeatures);
        }
        if x.rows() < self.n_clusters {
            return Err(KMeansError::TooFewSamples {
                n_clusters: self.n_clusters,
                n_samples: x.rows(),
            });
        }
        Ok(())
    }

    /// Checks the initial centres (after [`KMeans::check`] and the data's finiteness, the
    /// order in which the errors are reported).
    fn check_init(&self, x: &Matrix) -> Result<(), KMeansError> {
        if let KMeansInit::Centres(c) = &self.init {
            if c.rows() != self.n_clusters || c.cols() != x.cols() {
                return Err(KMeansError::InitShape {
                    rows: c.rows(),
                    cols: c.cols(),
                    expected_rows: self.n_clusters,
                    expected_cols: x.cols(),
                });
            }
            if let Some((row, col)) = c.first_non_finite() {
                return Err(KMeansError::InitNonFinite { row, col });
            }
        }
        Ok(())
    }

    /// Fits without progress reports.
    pub fn fit_quiet(&self, x: &Matrix) -> Result<KMeansFit, KMeansError> {
        self.fit(x, &mut super::progress::no_progress)
    }

    /// Fits the centres. Reports each Lloyd iteration (`phase` "kmeans", `step` counted over
    /// all restarts, `total` = `n_init · max_iter` as an upper bound, `value` = the inertia
    /// with the centres the iteration started from). Cancelling returns
    /// [`KMeansError::Cancelled`]. The restart with the lowest inertia is kept.
    pub fn fit(&self, x: &Matrix, on_progress: OnProgress<'_>) -> Result<KMeansFit, KMeansError> {
        self.check(x)?;
        let (n, d, k) = (x.rows(), x.cols(), self.n_clusters);
        // Pass 1: column means and the finiteness check together.
        let (mean, finite) = column_means_checked(x);
        if !finite {
            let (row, col) = x
                .first_non_finite()
                .expect("a column sum or a value was not finite");
            return Err(KMeansError::NonFinite { row, col });
        }
        self.check_init(x)?;
        // Pass 2: centre the data on the column means (scikit-learn does the same, which keeps
        // the distances accurate when the data sit far from the origin), stored block-major
        // for the kernels, and the column variances Σ (x − x̄)² / n of the centred values.
        let (xc, sq) = Blocked::centred(x.as_slice(), d, &mean);
        // Absolute tolerance: tol · mean of the per-feature variances.
        let var_mean = sq.iter().map(|s| s / n as f64).sum::<f64>() / d as f64;
        let tol_abs = self.tol * var_mean;

        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let runs = match self.init {
            KMeansInit::Centres(_) => 1,
            KMeansInit::PlusPlus => self.n_init,
        };
        let total = Some(runs * self.max_iter);
        let mut step = 0usize;
        let mut best: Option<LloydRun> = None;
        for _ in 0..runs {
            let init = match &self.init {
                KMeansInit::Centres(c) => {
                    let mut c = c.as_slice().to_vec();
                    for row in c.chunks_exact_mut(d) {
                        for (v, m) in row.iter_mut().zip(&mean) {
                            *v -= m;
                        }
                    }
                    c
                }
                KMeansInit::PlusPlus => kmeans_plus_plus(&xc, k, &mut rng),
            };
            let mut report = |inertia: f64| {
                step += 1;
                on_progress(Progress {
                    phase: "kmeans",
                    step,
                    total,
                    value: Some(inertia),
                })
            };
            let run = lloyd(&xc, init, k, self.max_iter, tol_abs, &mut report)?;
            if best.as_ref().is_none_or(|b| run.inertia < b.inertia) {
                best = Some(run);
            }
        }
        let LloydRun {
            mut centres,
            labels,
            inertia,
            n_iter,
            converged,
        } = best.expect("at least one run, checked n_init >= 1");
        for row in centres.chunks_exact_mut(d) {
            for (v, m) in row.iter_mut().zip(&mean) {
                *v += m;
            }
        }
        debug_assert_eq!(labels.len(), n);
        Ok(KMeansFit {
            model: KMeansModel {
                centres: Matrix::new(k, d, centres).expect("k × d centres"),
                inertia,
                n_iter,
                converged,
            },
            labels,
        })
    }
}

impl KMeansModel {
    pub fn n_clusters(&self) -> usize {
        self.centres.rows()
    }

    pub fn n_features(&self) -> usize {
        self.centres.cols()
    }

    fn check_input(&self, x: &Matrix) -> Result<(), KMeansError> {
        if x.cols() != self.n_features() && x.rows() > 0 {
            return Err(KMeansError::DimensionMismatch {
                expected: self.n_features(),
                got: x.cols(),
            });
        }
        if let Some((row, col)) = x.first_non_finite() {
            return Err(KMeansError::NonFinite { row, col });
        }
        Ok(())
    }

    /// Index of the closest centre for each row (ties go to the lower index).
    pub fn predict(&self, x: &Matrix) -> Result<Vec<usize>, KMeansError> {
        Ok(self.predict_with_distances(x)?.0)
    }

    /// Closest centre and its squared distance for each row.
    pub fn predict_with_distances(
        &self,
        x: &Matrix,
    ) -> Result<(Vec<usize>, Vec<f64>), KMeansError> {
        self.check_input(x)?;
        let (d, k) = (self.n_features(), self.n_clusters());
        let cs = Centres::new(self.centres.as_slice(), k, d);
        let mut labels = vec![0usize; x.rows()];
        let mut dists = vec![0f64; x.rows()];
        x.as_slice()
            .par_chunks(CHUNK_ROWS * d)
            .zip(labels.par_chunks_mut(CHUNK_ROWS))
            .zip(dists.par_chunks_mut(CHUNK_ROWS))
            .for_each_init(Vec::new, |buf, ((xs, ls), ds)| {
                Blocked::fill(xs, d, buf);
                nearest_chunk(buf, d, &cs, ls, ds);
            });
        Ok((labels, dists))
    }

    /// Sum of squared distances of the rows to their closest centre.
    pub fn inertia_of(&self, x: &Matrix) -> Result<f64, KMeansError> {
        Ok(self.predict_with_distances(x)?.1.iter().sum())
    }
}

/// Column means, and whether every value is finite (one pass; the sums are in row order).
fn column_means_checked(x: &Matrix) -> (Vec<f64>, bool) {
    let d = x.cols();
    let mut m = vec![0.0; d];
    let mut finite = true;
    for row in x.iter_rows() {
        for (a, v) in m.iter_mut().zip(row) {
            *a += v;
            // `&` without short-circuit, so the loop stays branch-free.
            finite &= v.is_finite();
        }
    }
    let n = x.rows().max(1) as f64;
    m.iter_mut().for_each(|a| *a /= n);
    (m, finite)
}

/// Rows per block of the [`Blocked`] layout: one SIMD lane per row (one AVX-512 register,
/// two AVX2 registers of f64).
const LANES: usize = 8;

/// Rows in blocks of [`LANES`], feature-major inside a block:
/// `data[(r / LANES) · d · LANES + j · LANES + r % LANES] = x_rj`. The last block is padded
/// with zero rows, which are computed with and never read back. With one row per lane the
/// distance kernel, the argmin and the k-means++ minima all vectorise over rows for any
/// number of centres (the old row-major kernel put the centres in the lanes and left half of
/// them empty for k-means++'s 4 candidates, and its argmin was scalar).
struct Blocked {
    n: usize,
    d: usize,
    data: Vec<f64>,
}

impl Blocked {
    /// Block-major copy of the rows `xs` (row-major, `d` columns) minus `shift` (per column),
    /// and the column sums of the squared shifted values, summed in row order.
    fn centred(xs: &[f64], d: usize, shift: &[f64]) -> (Self, Vec<f64>) {
        let n = xs.len() / d;
        let mut data = vec![0.0; n.div_ceil(LANES) * d * LANES];
        let mut sq = vec![0.0; d];
        for (r, row) in xs.chunks_exact(d).enumerate() {
            let base = (r / LANES) * d * LANES + r % LANES;
            for (j, ((&v, &m), s)) in row.iter().zip(shift).zip(sq.iter_mut()).enumerate() {
                let c = v - m;
                data[base + j * LANES] = c;
                *s += c * c;
            }
        }
        (Self { n, d, data }, sq)
    }

    /// Block-major copy of the rows `xs` into `out` (resized), no shift.
    fn fill(xs: &[f64], d: usize, out: &mut Vec<f64>) {
        let n = xs.len() / d;
        out.clear();
        out.resize(n.div_ceil(LANES) * d * LANES, 0.0);
        for (r, row) in xs.chunks_exact(d).enumerate() {
            let base = (r / LANES) * d * LANES + r % LANES;
            for (j, &v) in row.iter().enumerate() {
                out[base + j * LANES] = v;
            }
        }
    }

    fn get(&self, r: usize, j: usize) -> f64 {
        self.data[(r / LANES) * self.d * LANES + j * LANES + r % LANES]
    }

    fn row(&self, r: usize) -> Vec<f64> {
        (0..self.d).map(|j| self.get(r, j)).collect()
    }

    /// Chunks of [`CHUNK_ROWS`] rows (a multiple of [`LANES`], so chunks hold whole blocks).
    fn par_chunks(&self) -> rayon::slice::Chunks<'_, f64> {
        self.data.par_chunks(CHUNK_ROWS * self.d)
    }
}

/// Centres in tiles of 1, 2, 4 or 8, each transposed (`tile[j · size + c]`) and padded with
/// zero centres to its size; the kernel keeps one accumulator register per centre of a tile.
struct Centres {
    tiles: Vec<Tile>,
    k: usize,
}

struct Tile {
    /// Index of the tile's first centre.
    c0: usize,
    /// Real centres in the tile (the rest is padding).
    real: usize,
    /// 1, 2, 4 or 8.
    size: usize,
    data: Vec<f64>,
}

impl Centres {
    /// From `k` row-major centres of `d` features.
    fn new(centres: &[f64], k: usize, d: usize) -> Self {
        let mut tiles = Vec::new();
        let mut c0 = 0;
        while c0 < k {
            let real = (k - c0).min(8);
            let size = real.next_power_of_two();
            let mut data = vec![0.0; d * size];
            for c in 0..real {
                for j in 0..d {
                    data[j * size + c] = centres[(c0 + c) * d + j];
                }
            }
            tiles.push(Tile {
                c0,
                real,
                size,
                data,
            });
            c0 += real;
        }
        Self { tiles, k }
    }
}

fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Squared distances of the [`LANES`] rows of one block `xb` (`d · LANES`, feature-major) to
/// the `CB` centres of a tile (`d · CB`, transposed): `out[c][l] = Σⱼ (x_lj − c_j)²`, features
/// summed in order with one multiply-add each (the same arithmetic per distance as the
/// row-major kernel this replaced, so labels and inertia are unchanged bit for bit).
#[inline(always)]
fn tile_dist<M: MulAdd, const CB: usize>(xb: &[f64], tile: &[f64]) -> [[f64; LANES]; CB] {
    let mut acc = [[0.0f64; LANES]; CB];
    for (xj, cj) in xb.chunks_exact(LANES).zip(tile.chunks_exact(CB)) {
        for (a, &c) in acc.iter_mut().zip(cj) {
            for (al, &xl) in a.iter_mut().zip(xj) {
                let t = xl - c;
                *al = M::madd(t, t, *al);
            }
        }
    }
    acc
}

/// Calls `f(global centre index, distances of the block's rows to it)` for every real centre,
/// in increasing centre order.
#[inline(always)]
fn for_each_centre<M: MulAdd>(xb: &[f64], cs: &Centres, mut f: impl FnMut(usize, &[f64; LANES])) {
    for t in &cs.tiles {
        macro_rules! run {
            ($cb:literal) => {{
                let acc = tile_dist::<M, $cb>(xb, &t.data);
                for (c, a) in acc.iter().enumerate().take(t.real) {
                    f(t.c0 + c, a);
                }
            }};
        }
        match t.size {
            8 => run!(8),
            4 => run!(4),
            2 => run!(2),
            _ => run!(1),
        }
    }
}

/// Closest centre (ties to the lower index) and its squared distance for each row of a block.
#[inline(always)]
fn block_argmin<M: MulAdd>(xb: &[f64], cs: &Centres) -> ([usize; LANES], [f64; LANES]) {
    let mut bi = [0usize; LANES];
    let mut bd = [f64::INFINITY; LANES];
    for_each_centre::<M>(xb, cs, |c, a| {
        if c == 0 {
            bd = *a;
            return;
        }
        // Selects instead of a branch: with well-mixed data the comparison is unpredictable.
        for ((b, i), &v) in bd.iter_mut().zip(bi.iter_mut()).zip(a) {
            let lt = v < *b;
            *b = if lt { v } else { *b };
            *i = if lt { c } else { *i };
        }
    });
    (bi, bd)
}

/// Per-chunk sufficient statistics of one Lloyd step.
struct ChunkStats {
    sums: Vec<f64>,
    counts: Vec<usize>,
    inertia: f64,
    changed: bool,
}

/// Assigns the rows of one chunk (`xs`: whole blocks, `labels.len()` real rows) to their
/// closest centres; with `update` also sums the rows of each cluster (in row order).
#[inline(always)]
fn assign_chunk_impl<M: MulAdd>(
    xs: &[f64],
    d: usize,
    cs: &Centres,
    labels: &mut [usize],
    update: bool,
) -> ChunkStats {
    let k = cs.k;
    let mut sums = if update { vec![0.0; k * d] } else { Vec::new() };
    let mut counts = vec![0usize; k];
    let mut inertia = 0.0;
    let mut changed = false;
    for (xb, ls) in xs.chunks_exact(d * LANES).zip(labels.chunks_mut(LANES)) {
        let (bi, bd) = block_argmin::<M>(xb, cs);
        for (l, lab) in ls.iter_mut().enumerate() {
            let best = bi[l];
            inertia += bd[l];
            if *lab != best {
                changed = true;
                *lab = best;
            }
            counts[best] += 1;
            if update {
                for (s, v) in sums[best * d..(best + 1) * d]
                    .iter_mut()
                    .zip(xb[l..].iter().step_by(LANES))
                {
                    *s += v;
                }
            }
        }
    }
    ChunkStats {
        sums,
        counts,
        inertia,
        changed,
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn assign_chunk_fma(
    xs: &[f64],
    d: usize,
    cs: &Centres,
    labels: &mut [usize],
    update: bool,
) -> ChunkStats {
    assign_chunk_impl::<Fused>(xs, d, cs, labels, update)
}

/// The same loops compiled for AVX-512F (one 8-lane register per centre of a tile); per
/// element the arithmetic is that of [`assign_chunk_fma`], so the results are identical.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn assign_chunk_avx512(
    xs: &[f64],
    d: usize,
    cs: &Centres,
    labels: &mut [usize],
    update: bool,
) -> ChunkStats {
    assign_chunk_impl::<Fused>(xs, d, cs, labels, update)
}

fn has_avx512f() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

fn assign_chunk(
    xs: &[f64],
    d: usize,
    cs: &Centres,
    labels: &mut [usize],
    update: bool,
) -> ChunkStats {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        if has_avx512f() {
            // SAFETY: the CPU has AVX-512F, AVX2 and FMA (checked here and just above).
            return unsafe { assign_chunk_avx512(xs, d, cs, labels, update) };
        }
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        return unsafe { assign_chunk_fma(xs, d, cs, labels, update) };
    }
    assign_chunk_impl::<Unfused>(xs, d, cs, labels, update)
}

/// Closest centre and its squared distance for the rows of one block-major chunk.
#[inline(always)]
fn nearest_chunk_impl<M: MulAdd>(
    xs: &[f64],
    d: usize,
    cs: &Centres,
    labels: &mut [usize],
    dists: &mut [f64],
) {
    for ((xb, ls), ds) in xs
        .chunks_exact(d * LANES)
        .zip(labels.chunks_mut(LANES))
        .zip(dists.chunks_mut(LANES))
    {
        let (bi, bd) = block_argmin::<M>(xb, cs);
        ls.copy_from_slice(&bi[..ls.len()]);
        ds.copy_from_slice(&bd[..ds.len()]);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn nearest_chunk_fma(xs: &[f64], d: usize, cs: &Centres, ls: &mut [usize], ds: &mut [f64]) {
    nearest_chunk_impl::<Fused>(xs, d, cs, ls, ds)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn nearest_chunk_avx512(xs: &[f64], d: usize, cs: &Centres, ls: &mut [usize], ds: &mut [f64]) {
    nearest_chunk_impl::<Fused>(xs, d, cs, ls, ds)
}

fn nearest_chunk(xs: &[f64], d: usize, cs: &Centres, ls: &mut [usize], ds: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        if has_avx512f() {
            // SAFETY: the CPU has AVX-512F, AVX2 and FMA (checked here and just above).
            return unsafe { nearest_chunk_avx512(xs, d, cs, ls, ds) };
        }
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        return unsafe { nearest_chunk_fma(xs, d, cs, ls, ds) };
    }
    nearest_chunk_impl::<Unfused>(xs, d, cs, ls, ds)
}

/// Assigns every row to its closest centre; returns summed statistics in chunk order.
fn assign_all(
    x: &Blocked,
    centres: &[f64],
    k: usize,
    labels: &mut [usize],
    update: bool,
) -> ChunkStats {
    let d = x.d;
    let cs = Centres::new(centres, k, d);
    let parts: Vec<ChunkStats> = x
        .par_chunks()
        .zip(labels.par_chunks_mut(CHUNK_ROWS))
        .map(|(xs, ls)| assign_chunk(xs, d, &cs, ls, update))
        .collect();
    let mut total = ChunkStats {
        sums: if update { vec![0.0; k * d] } else { Vec::new() },
        counts: vec![0; k],
        inertia: 0.0,
        changed: false,
    };
    for p in parts {
        for (a, b) in total.sums.iter_mut().zip(&p.sums) {
            *a += b;
        }
        for (a, b) in total.counts.iter_mut().zip(&p.counts) {
            *a += b;
        }
        total.inertia += p.inertia;
        total.changed |= p.changed;
    }
    total
}

/// The outcome of one Lloyd run.
struct LloydRun {
    centres: Vec<f64>,
    labels: Vec<usize>,
    inertia: f64,
    n_iter: usize,
    converged: bool,
}

/// One Lloyd run from `centres` (on centred data).
fn lloyd(
    x: &Blocked,
    mut centres: Vec<f64>,
    k: usize,
    max_iter: usize,
    tol_abs: f64,
    report: &mut dyn FnMut(f64) -> ControlFlow<()>,
) -> Result<LloydRun, KMeansError> {
    let (n, d) = (x.n, x.d);
    // usize::MAX marks "no label yet", so the first iteration always counts as changed.
    let mut labels = vec![usize::MAX; n];
    let mut converged = false;
    let mut iters = 0;
    for it in 0..max_iter {
        iters = it + 1;
        let mut stats = assign_all(x, &centres, k, &mut labels, true);
        if report(stats.inertia).is_break() {
            return Err(KMeansError::Cancelled);
        }
        relocate_empty_clusters(x, &centres, &labels, &mut stats);
        let mut shift = 0.0;
        for c in 0..k {
            // After relocation every count is ≥ 1 (n ≥ k was checked).
            let cnt = stats.counts[c].max(1) as f64;
            for j in 0..d {
                let new = stats.sums[c * d + j] / cnt;
                let old = centres[c * d + j];
                shift += (new - old) * (new - old);
                centres[c * d + j] = new;
            }
        }
        if it > 0 && !stats.changed {
            converged = true;
            break;
        }
        if shift <= tol_abs {
            converged = true;
            break;
        }
    }
    // The labels were computed from the centres before the last update: recompute them (on
    // strict convergence this changes nothing: the partition, hence the centres, was stable).
    let inertia = assign_all(x, &centres, k, &mut labels, false).inertia;
    Ok(LloydRun {
        centres,
        labels,
        inertia,
        n_iter: iters,
        converged,
    })
}

/// scikit-learn's `_relocate_empty_clusters_dense`: each empty cluster takes one of the points
/// farthest from their assigned (old) centre, in decreasing distance order; the point's
/// coordinates move from its old cluster's sum to the empty cluster's.
fn relocate_empty_clusters(x: &Blocked, old: &[f64], labels: &[usize], stats: &mut ChunkStats) {
    let d = x.d;
    let empty: Vec<usize> = (0..stats.counts.len())
        .filter(|&c| stats.counts[c] == 0)
        .collect();
    if empty.is_empty() {
        return;
    }
    let mut far: Vec<(f64, usize)> = labels
        .iter()
        .enumerate()
        .map(|(i, &l)| (sq_dist(&x.row(i), &old[l * d..(l + 1) * d]), i))
        .collect();
    // Largest distance first; ties by lower index, so the choice is deterministic.
    let m = empty.len();
    far.select_nth_unstable_by(m - 1, |a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    far.truncate(m);
    far.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    for (&c, &(_, i)) in empty.iter().zip(&far) {
        let row = x.row(i);
        let oldc = labels[i];
        for (j, &v) in row.iter().enumerate() {
            stats.sums[oldc * d + j] -= v;
            stats.sums[c * d + j] = v;
        }
        stats.counts[oldc] -= 1;
        stats.counts[c] = 1;
    }
}

/// One pass of k-means++ over a chunk: with `prev` (a one-centre tile, the centre chosen last)
/// first lowers `closest` to the distance to it; then, for each centre of `cands`, adds
/// `min(D(x, candidate)², closest)` over the chunk's rows in row order into `pots`.
#[inline(always)]
fn plus_plus_chunk_impl<M: MulAdd>(
    xs: &[f64],
    d: usize,
    prev: Option<&Centres>,
    cands: &Centres,
    closest: &mut [f64],
    pots: &mut [f64],
) {
    for (xb, cl) in xs.chunks_exact(d * LANES).zip(closest.chunks_mut(LANES)) {
        if let Some(p) = prev {
            for_each_centre::<M>(xb, p, |_, a| {
                for (c, &v) in cl.iter_mut().zip(a) {
                    *c = v.min(*c);
                }
            });
        }
        for_each_centre::<M>(xb, cands, |t, a| {
            for (&v, &old) in a.iter().zip(cl.iter()) {
                pots[t] += v.min(old);
            }
        });
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn plus_plus_chunk_fma(
    xs: &[f64],
    d: usize,
    prev: Option<&Centres>,
    cands: &Centres,
    closest: &mut [f64],
    pots: &mut [f64],
) {
    plus_plus_chunk_impl::<Fused>(xs, d, prev, cands, closest, pots)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
fn plus_plus_chunk_avx512(
    xs: &[f64],
    d: usize,
    prev: Option<&Centres>,
    cands: &Centres,
    closest: &mut [f64],
    pots: &mut [f64],
) {
    plus_plus_chunk_impl::<Fused>(xs, d, prev, cands, closest, pots)
}

fn plus_plus_chunk(
    xs: &[f64],
    d: usize,
    prev: Option<&Centres>,
    cands: &Centres,
    closest: &mut [f64],
    pots: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2_fma() {
        if has_avx512f() {
            // SAFETY: the CPU has AVX-512F, AVX2 and FMA (checked here and just above).
            return unsafe { plus_plus_chunk_avx512(xs, d, prev, cands, closest, pots) };
        }
        // SAFETY: the CPU has AVX2 and FMA (checked just above).
        return unsafe { plus_plus_chunk_fma(xs, d, prev, cands, closest, pots) };
    }
    plus_plus_chunk_impl::<Unfused>(xs, d, prev, cands, closest, pots)
}

/// Greedy k-means++ seeding (scikit-learn's `_kmeans_plusplus`): the first centre uniformly at
/// random; each next one the best of `2 + ⌊ln k⌋` candidates drawn with probability ∝ D(x)²,
/// "best" meaning the lowest resulting potential Σ min D².
///
/// Each round is one parallel pass over the data: it first lowers the closest distances D²
/// with the centre chosen in the previous round, then sums every candidate's potential per
/// chunk (chunks added in order, so the sums do not depend on the thread count).
fn kmeans_plus_plus(x: &Blocked, k: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let (n, d) = (x.n, x.d);
    let trials = 2 + (k as f64).ln().floor() as usize;
    let mut centres = Vec::with_capacity(k * d);
    let first = x.row(rng.gen_range(0..n));
    centres.extend_from_slice(&first);
    let cs = Centres::new(&first, 1, d);
    let none = Centres::new(&[], 0, d);
    let mut closest = vec![f64::INFINITY; n];
    // D² to the first centre: min(D², ∞) = D².
    x.par_chunks()
        .zip(closest.par_chunks_mut(CHUNK_ROWS))
        .for_each(|(xs, cl)| plus_plus_chunk(xs, d, Some(&cs), &none, cl, &mut []));
    let mut pot = chunked_sum(&closest);
    let mut cum = vec![0.0; n];
    let mut prev: Option<Centres> = None;
    for _ in 1..k {
        // Lower D² with the previous round's choice (bit for bit the minimum the candidate
        // pass computed for it), then the running sum for the draw.
        if let Some(p) = &prev {
            x.par_chunks()
                .zip(closest.par_chunks_mut(CHUNK_ROWS))
                .for_each(|(xs, cl)| plus_plus_chunk(xs, d, Some(p), &none, cl, &mut []));
        }
        let mut acc = 0.0;
        for (c, v) in cum.iter_mut().zip(&closest) {
            acc += v;
            *c = acc;
        }
        let candidates: Vec<usize> = (0..trials)
            .map(|_| {
                let r = rng.r#gen::<f64>() * pot;
                // First index with cum ≥ r (numpy.searchsorted, side="left"), clipped.
                cum.partition_point(|&c| c < r).min(n - 1)
            })
            .collect();
        let cand_rows: Vec<f64> = candidates.iter().flat_map(|&c| x.row(c)).collect();
        let cs = Centres::new(&cand_rows, trials, d);
        // Per chunk of rows the potential of each candidate, Σ min(D(x, cand)², D²), summed in
        // row order.
        let parts: Vec<Vec<f64>> = x
            .par_chunks()
            .zip(closest.par_chunks_mut(CHUNK_ROWS))
            .map(|(xs, cl)| {
                let mut acc = vec![0.0; trials];
                plus_plus_chunk(xs, d, None, &cs, cl, &mut acc);
                acc
            })
            .collect();
        let mut best = 0;
        let mut best_pot = f64::INFINITY;
        for t in 0..trials {
            let p: f64 = parts.iter().map(|c| c[t]).sum();
            if p < best_pot {
                best_pot = p;
                best = t;
            }
        }
        pot = best_pot;
        let chosen = x.row(candidates[best]);
        centres.extend_from_slice(&chosen);
        prev = Some(Centres::new(&chosen, 1, d));
    }
    centres
}

/// Σ v in chunks of [`CHUNK_ROWS`] added in order (the same value on any thread count).
fn chunked_sum(v: &[f64]) -> f64 {
    let parts: Vec<f64> = v
        .par_chunks(CHUNK_ROWS)
        .map(|c| c.iter().sum::<f64>())
        .collect();
    parts.iter().sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blobs() -> Matrix {
        let mut rows = Vec::new();
        for (cx, cy) in [(0.0, 0.0), (10.0, 0.0), (0.0, 10.0)] {
            for i in 0..20 {
                let a = i as f64 * 0.7;
                rows.push(vec![cx + a.sin(), cy + a.cos()]);
            }
        }
        Matrix::from_rows(&rows).unwrap()
    }

    #[test]
    fn finds_three_blobs() {
        let x = blobs();
        let fit = KMeans::new(3).seed(3).fit_quiet(&x).unwrap();
        assert!(fit.model.converged);
        // Each blob gets one label.
        for b in 0..3 {
            let l = fit.labels[b * 20];
            assert!(fit.labels[b * 20..(b + 1) * 20].iter().all(|&v| v == l));
        }
        let mut ls: Vec<usize> = (0..3).map(|b| fit.labels[b * 20]).collect();
        ls.sort();
        assert_eq!(ls, vec![0, 1, 2]);
        assert_eq!(fit.model.predict(&x).unwrap(), fit.labels);
        assert!((fit.model.inertia_of(&x).unwrap() - fit.model.inertia).abs() < 1e-9);
    }

    #[test]
    fn deterministic_for_a_seed() {
        let x = blobs();
        let a = KMeans::new(4).seed(7).fit_quiet(&x).unwrap();
        let b = KMeans::new(4).seed(7).fit_quiet(&x).unwrap();
        assert_eq!(a, b);
    }
}
