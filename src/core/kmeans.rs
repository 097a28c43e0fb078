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

use super::linalg::{Matrix, MulAdd, Unfused, has_avx2_fma};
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
        for (blk, rows) in data.chunks_exact_mut(d * LANES).zip(xs.chunks(d * LANES)) {
            for (j, (out, (&m, s))) in blk
                .chunks_exact_mut(LANES)
                .zip(shift.iter().zip(sq.iter_mut()))
                .enumerate()
            {
                // Rows in order, so each column's Σ (x − x̄)² is added in row order.
                for (o, &v) in out.iter_mut().zip(rows[j..].iter().step_by(d)) {
                    let c = v - m;
                    *o = c;
                    *s += c * c;
                }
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

/// A distance kernel for one block and one tile (see [`tile_dist`]).
trait TileKernel {
    fn tile<const CB: usize>(xb: &[f64], tile: &[f64]) -> [[f64; LANES]; CB];
}

/// [`tile_dist`] as written (autovectorised or scalar).
struct Portable<M>(std::marker::PhantomData<M>);

impl<M: MulAdd> TileKernel for Portable<M> {
    #[inline(always)]
    fn tile<const CB: usize>(xb: &[f64], tile: &[f64]) -> [[f64; LANES]; CB] {
        tile_dist::<M, CB>(xb, tile)
    }
}

/// AVX-512F: one register of 8 rows per centre of the tile. Only instantiated inside
/// functions compiled with `avx512f` that are called after checking the CPU has it.
#[cfg(target_arch = "x86_64")]
struct Avx512;

#[cfg(target_arch = "x86_64")]
impl TileKernel for Avx512 {
    #[inline(always)]
    fn tile<const CB: usize>(xb: &[f64], tile: &[f64]) -> [[f64; LANES]; CB] {
        // SAFETY: only used from `*_avx512` functions, which run after `has_avx512f()`.
        unsafe { tile_dist_avx512::<CB>(xb, tile) }
    }
}

/// AVX2 + FMA: two registers of 4 rows per centre, centres in groups of at most 4 so the
/// 8 accumulators and the block's row values fit in the 16 registers.
#[cfg(target_arch = "x86_64")]
struct Avx2;

#[cfg(target_arch = "x86_64")]
impl TileKernel for Avx2 {
    #[inline(always)]
    fn tile<const CB: usize>(xb: &[f64], tile: &[f64]) -> [[f64; LANES]; CB] {
        let mut out = [[0.0; LANES]; CB];
        let mut c0 = 0;
        while c0 < CB {
            // SAFETY: only used from `*_fma` functions, which run after `has_avx2_fma()`.
            if CB - c0 >= 4 {
                unsafe { tile_dist_avx2::<4>(xb, tile, CB, c0, &mut out[c0..c0 + 4]) };
                c0 += 4;
            } else if CB - c0 >= 2 {
                unsafe { tile_dist_avx2::<2>(xb, tile, CB, c0, &mut out[c0..c0 + 2]) };
                c0 += 2;
            } else {
                unsafe { tile_dist_avx2::<1>(xb, tile, CB, c0, &mut out[c0..c0 + 1]) };
                c0 += 1;
            }
        }
        out
    }
}

/// [`tile_dist`] with AVX-512F intrinsics: the same subtraction and fused multiply-add per
/// feature, in the same order, so the same values as the FMA build.
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx2,fma")]
fn tile_dist_avx512<const CB: usize>(xb: &[f64], tile: &[f64]) -> [[f64; LANES]; CB] {
    use std::arch::x86_64::*;
    let d = xb.len() / LANES;
    let mut acc = [_mm512_setzero_pd(); CB];
    for (j, cj) in tile.chunks_exact(CB).take(d).enumerate() {
        // SAFETY: j < d, so j · LANES + LANES ≤ xb.len().
        let xv = unsafe { _mm512_loadu_pd(xb.as_ptr().add(j * LANES)) };
        for (a, &c) in acc.iter_mut().zip(cj) {
            let t = _mm512_sub_pd(xv, _mm512_set1_pd(c));
            *a = _mm512_fmadd_pd(t, t, *a);
        }
    }
    let mut out = [[0.0; LANES]; CB];
    for (o, a) in out.iter_mut().zip(&acc) {
        // SAFETY: `o` holds LANES = 8 f64.
        unsafe { _mm512_storeu_pd(o.as_mut_ptr(), *a) };
    }
    out
}

/// Centres `c0 .. c0 + G` of a tile of `cb` with AVX2 + FMA into `out` (G rows of LANES).
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx2,fma")]
fn tile_dist_avx2<const G: usize>(
    xb: &[f64],
    tile: &[f64],
    cb: usize,
    c0: usize,
    out: &mut [[f64; LANES]],
) {
    use std::arch::x86_64::*;
    let d = xb.len() / LANES;
    let mut lo = [_mm256_setzero_pd(); G];
    let mut hi = [_mm256_setzero_pd(); G];
    for (j, cj) in tile.chunks_exact(cb).take(d).enumerate() {
        // SAFETY: j < d, so j · LANES + LANES ≤ xb.len().
        let (xl, xh) = unsafe {
            let p = xb.as_ptr().add(j * LANES);
            (_mm256_loadu_pd(p), _mm256_loadu_pd(p.add(4)))
        };
        for ((l, h), &c) in lo.iter_mut().zip(hi.iter_mut()).zip(&cj[c0..c0 + G]) {
            let cv = _mm256_set1_pd(c);
            let tl = _mm256_sub_pd(xl, cv);
            let th = _mm256_sub_pd(xh, cv);
            *l = _mm256_fmadd_pd(tl, tl, *l);
            *h = _mm256_fmadd_pd(th, th, *h);
        }
    }
    for ((o, l), h) in out.iter_mut().zip(&lo).zip(&hi) {
        // SAFETY: `o` holds LANES = 8 f64.
        unsafe {
            _mm256_storeu_pd(o.as_mut_ptr(), *l);
            _mm256_storeu_pd(o.as_mut_ptr().add(4), *h);
        }
    }
}

/// Calls `f(global centre index, distances of the block's rows to it)` for every real centre,
/// in increasing centre order.
#[inline(always)]
fn for_each_centre<K: TileKernel>(
    xb: &[f64],
    cs: &Centres,
    mut f: impl FnMut(usize, &[f64; LANES]),
) {
    for t in &cs.tiles {
        macro_rules! run {
            ($cb:literal) => {{
                let acc = K::tile::<$cb>(xb, &t.data);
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
fn block_argmin<K: TileKernel>(xb: &[f64], cs: &Centres) -> ([usize; LANES], [f64; LANES]) {
    let mut bi = [0usize; LANES];
    let mut bd = [f64::INFINITY; LANES];
    for_each_centre::<K>(xb, cs, |c, a| {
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
fn assign_chunk_impl<K: TileKernel>(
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
        let (bi, bd) = block_argmin::<K>(xb, cs);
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

/// The run-time dispatch of a tile kernel: `$fma` and `$avx512` are `$imp` compiled with AVX2 + FMA
/// and with AVX-512F (one 8-lane register per centre of a tile; per element the arithmetic is that of
/// the AVX2 one, so the results are identical), and `$name` calls the best the CPU has, else the
/// portable unfused loops.
macro_rules! tile_kernel {
    (
        $(#[$meta:meta])*
        fn $name:ident / $fma:ident / $avx512:ident = $imp:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)?
    ) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn $fma($($arg: $ty),*) $(-> $ret)? {
            $imp::<Avx2>($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f,avx2,fma")]
        fn $avx512($($arg: $ty),*) $(-> $ret)? {
            $imp::<Avx512>($($arg),*)
        }

        $(#[$meta])*
        fn $name($($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            if has_avx2_fma() {
                if has_avx512f() {
                    // SAFETY: the CPU has AVX-512F, AVX2 and FMA (checked here and just above).
                    return unsafe { $avx512($($arg),*) };
                }
                // SAFETY: the CPU has AVX2 and FMA (checked just above).
                return unsafe { $fma($($arg),*) };
            }
            $imp::<Portable<Unfused>>($($arg),*)
        }
    };
}

tile_kernel! {
    fn assign_chunk / assign_chunk_fma / assign_chunk_avx512 = assign_chunk_impl(
        xs: &[f64],
        d: usize,
        cs: &Centres,
        labels: &mut [usize],
        update: bool,
    ) -> ChunkStats
}

/// Closest centre and its squared distance for the rows of one block-major chunk.
#[inline(always)]
fn nearest_chunk_impl<K: TileKernel>(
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
        let (bi, bd) = block_argmin::<K>(xb, cs);
        ls.copy_from_slice(&bi[..ls.len()]);
        ds.copy_from_slice(&bd[..ds.len()]);
    }
}

tile_kernel! {
    fn nearest_chunk / nearest_chunk_fma / nearest_chunk_avx512 = nearest_chunk_impl(
        xs: &[f64],
        d: usize,
        cs: &Centres,
        ls: &mut [usize],
        ds: &mut [f64],
    )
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
    // The inertia of the last assignment, when the update after it left every centre
    // exactly as it was.
    let mut unchanged_inertia = None;
    for it in 0..max_iter {
        iters = it + 1;
        let mut stats = assign_all(x, &centres, k, &mut labels, true);
        if report(stats.inertia).is_break() {
            return Err(KMeansError::Cancelled);
        }
        relocate_empty_clusters(x, &centres, &labels, &mut stats);
        let mut shift = 0.0;
        let mut same = true;
        for c in 0..k {
            // After relocation every count is ≥ 1 (n ≥ k was checked).
            let cnt = stats.counts[c].max(1) as f64;
            for j in 0..d {
                let new = stats.sums[c * d + j] / cnt;
                let old = centres[c * d + j];
                shift += (new - old) * (new - old);
                same &= new == old;
                centres[c * d + j] = new;
            }
        }
        unchanged_inertia = same.then_some(stats.inertia);
        if it > 0 && !stats.changed {
            converged = true;
            break;
        }
        if shift <= tol_abs {
            converged = true;
            break;
        }
    }
    // The labels were computed from the centres before the last update: recompute them,
    // unless that update left every centre bit for bit as it was (the usual end of a strict
    // convergence), when the recomputation would repeat the last assignment exactly.
    let inertia = match unchanged_inertia {
        Some(inertia) => inertia,
        None => assign_all(x, &centres, k, &mut labels, false).inertia,
    };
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

/// One pass of k-means++ over a chunk: for each centre `t` of `cands`,
/// `mins[t · rows + r] = min(D(x_r, candidate t)², closest[r])` (candidate-major inside the
/// chunk) and `pots[t] += mins[t · rows + r]` over the chunk's rows in row order.
#[inline(always)]
fn plus_plus_chunk_impl<K: TileKernel>(
    xs: &[f64],
    d: usize,
    cands: &Centres,
    closest: &[f64],
    mins: &mut [f64],
    pots: &mut [f64],
) {
    let rows = closest.len();
    for (b, (xb, cl)) in xs
        .chunks_exact(d * LANES)
        .zip(closest.chunks(LANES))
        .enumerate()
    {
        for_each_centre::<K>(xb, cands, |t, a| {
            let out = &mut mins[t * rows + b * LANES..t * rows + b * LANES + cl.len()];
            for ((m, &v), &old) in out.iter_mut().zip(a).zip(cl) {
                *m = v.min(old);
                pots[t] += *m;
            }
        });
    }
}

tile_kernel! {
    fn plus_plus_chunk / plus_plus_chunk_fma / plus_plus_chunk_avx512 = plus_plus_chunk_impl(
        xs: &[f64],
        d: usize,
        cands: &Centres,
        closest: &[f64],
        mins: &mut [f64],
        pots: &mut [f64],
    )
}

/// One parallel pass: `mins` and the potentials of the candidates `cs` (see
/// [`plus_plus_chunk`]), per chunk, in chunk order.
fn plus_plus_pass(x: &Blocked, cs: &Centres, closest: &[f64], mins: &mut [f64]) -> Vec<Vec<f64>> {
    let (d, t) = (x.d, cs.k);
    x.par_chunks()
        .zip(closest.par_chunks(CHUNK_ROWS))
        .zip(mins.par_chunks_mut(CHUNK_ROWS * t))
        .map(|((xs, cl), ms)| {
            let mut pots = vec![0.0; t];
            plus_plus_chunk(xs, d, cs, cl, ms, &mut pots);
            pots
        })
        .collect()
}

/// Greedy k-means++ seeding (scikit-learn's `_kmeans_plusplus`): the first centre uniformly at
/// random; each next one the best of `2 + ⌊ln k⌋` candidates drawn with probability ∝ D(x)²,
/// "best" meaning the lowest resulting potential Σ min D².
///
/// Each round is one parallel pass over the data computing, for every candidate, the new
/// D² = min(D(x, candidate)², D²) of each row (kept per chunk, candidate-major, so the chosen
/// candidate's values are copied into D² without another pass over the data) and its potential
/// per chunk (chunks added in order, so the sums do not depend on the thread count).
fn kmeans_plus_plus(x: &Blocked, k: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let n = x.n;
    let d = x.d;
    let trials = 2 + (k as f64).ln().floor() as usize;
    let mut centres = Vec::with_capacity(k * d);
    let first = x.row(rng.gen_range(0..n));
    centres.extend_from_slice(&first);
    // D² to the first centre: min(D², ∞) = D² (one candidate: `mins` is in row order).
    let mut closest = vec![0.0; n];
    plus_plus_pass(
        x,
        &Centres::new(&first, 1, d),
        &vec![f64::INFINITY; n],
        &mut closest,
    );
    let mut pot = chunked_sum(&closest);
    let mut cum = vec![0.0; n];
    let mut mins = vec![0.0; n * trials];
    for _ in 1..k {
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
        let parts = plus_plus_pass(x, &cs, &closest, &mut mins);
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
        closest
            .par_chunks_mut(CHUNK_ROWS)
            .zip(mins.par_chunks(CHUNK_ROWS * trials))
            .for_each(|(cl, ms)| {
                let rows = cl.len();
                cl.copy_from_slice(&ms[best * rows..(best + 1) * rows]);
            });
        centres.extend_from_slice(&x.row(candidates[best]));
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
    use crate::core::linalg::Fused;

    /// The portable, AVX2 and AVX-512 kernels (those the CPU has) against a scalar reference
    /// (subtract, then fused multiply-add per feature in order), bit for bit: a partial block
    /// (37 rows) and 11 centres (a tile of 8 and one of 4 with a padding centre).
    #[test]
    fn simd_kernels_agree_bit_for_bit() {
        let (n, d, k) = (37, 5, 11);
        let xs: Vec<f64> = (0..n * d)
            .map(|i| ((i * 7919 % 1000) as f64 / 100.0).sin() * 3.0)
            .collect();
        let cen: Vec<f64> = (0..k * d)
            .map(|i| ((i * 104_729 % 997) as f64 / 50.0).cos())
            .collect();
        let reference = |r: usize, c: usize| {
            (0..d).fold(0.0f64, |acc, j| {
                let t = xs[r * d + j] - cen[c * d + j];
                t.mul_add(t, acc)
            })
        };
        let cs = Centres::new(&cen, k, d);
        let mut blk = Vec::new();
        Blocked::fill(&xs, d, &mut blk);
        let check = |name: &str, labels: &[usize], dists: &[f64]| {
            for r in 0..n {
                let mut best = 0;
                for c in 1..k {
                    if reference(r, c) < reference(r, best) {
                        best = c;
                    }
                }
                assert_eq!(labels[r], best, "{name}: row {r}");
                assert_eq!(
                    dists[r].to_bits(),
                    reference(r, best).to_bits(),
                    "{name}: row {r}"
                );
            }
        };
        let (mut l, mut ds) = (vec![0; n], vec![0.0; n]);
        nearest_chunk_impl::<Portable<Fused>>(&blk, d, &cs, &mut l, &mut ds);
        check("portable", &l, &ds);
        // k-means++ pass: mins and potentials of 11 candidates against D² = row index.
        let closest: Vec<f64> = (0..n).map(|r| r as f64 * 0.5).collect();
        let mut mins = vec![0.0; n * k];
        let mut pots = vec![0.0; k];
        plus_plus_chunk_impl::<Portable<Fused>>(&blk, d, &cs, &closest, &mut mins, &mut pots);
        for c in 0..k {
            let mut p = 0.0;
            for r in 0..n {
                let m = reference(r, c).min(closest[r]);
                assert_eq!(mins[c * n + r].to_bits(), m.to_bits(), "mins {c} {r}");
                p += m;
            }
            assert_eq!(pots[c].to_bits(), p.to_bits(), "potential {c}");
        }
        #[cfg(target_arch = "x86_64")]
        {
            type Kernel<'k> = &'k dyn Fn(&mut [usize], &mut [f64], &mut [f64], &mut [f64]);
            let run = |name: &str, f: Kernel<'_>| {
                let (mut l2, mut d2) = (vec![0; n], vec![0.0; n]);
                let (mut m2, mut p2) = (vec![0.0; n * k], vec![0.0; k]);
                f(&mut l2, &mut d2, &mut m2, &mut p2);
                check(name, &l2, &d2);
                assert_eq!(m2, mins, "{name}: mins");
                assert_eq!(p2, pots, "{name}: potentials");
            };
            if has_avx2_fma() {
                run("avx2", &|l2, d2, m2, p2| {
                    // SAFETY: the CPU has AVX2 and FMA (checked just above).
                    unsafe {
                        nearest_chunk_fma(&blk, d, &cs, l2, d2);
                        plus_plus_chunk_fma(&blk, d, &cs, &closest, m2, p2);
                    }
                });
            }
            if has_avx2_fma() && has_avx512f() {
                run("avx512", &|l2, d2, m2, p2| {
                    // SAFETY: the CPU has AVX-512F, AVX2 and FMA (checked just above).
                    unsafe {
                        nearest_chunk_avx512(&blk, d, &cs, l2, d2);
                        plus_plus_chunk_avx512(&blk, d, &cs, &closest, m2, p2);
                    }
                });
            }
        }
    }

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
