//! Small dense linear-algebra helpers shared by k-means, the GMM and GMR.
//!
//! [`Matrix`] is a row-major, contiguous `f64` matrix: one sample per row, one feature per
//! column — the layout every fit in `core` takes. The Cholesky routines work on plain
//! row-major `d × d` slices so the hot loops can call them without allocating.

use serde::{Deserialize, Serialize};

/// A shape problem when building a [`Matrix`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ShapeError {
    #[error("matrix data has {len} values, which is not {rows} rows × {cols} columns")]
    Length {
        rows: usize,
        cols: usize,
        len: usize,
    },
    #[error("row {row} has {got} values but row 0 has {expected}: give every row the same length")]
    Ragged {
        row: usize,
        expected: usize,
        got: usize,
    },
}

/// Row-major `rows × cols` matrix of `f64` (one sample per row).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Matrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl Matrix {
    /// Wraps row-major `data` (length `rows * cols`).
    pub fn new(rows: usize, cols: usize, data: Vec<f64>) -> Result<Self, ShapeError> {
        if rows.checked_mul(cols) != Some(data.len()) {
            return Err(ShapeError::Length {
                rows,
                cols,
                len: data.len(),
            });
        }
        Ok(Self { rows, cols, data })
    }

    /// A `rows × cols` matrix of zeros.
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            data: vec![0.0; rows * cols],
        }
    }

    /// Builds a matrix from equally long rows. No rows gives a `0 × 0` matrix.
    pub fn from_rows<R: AsRef<[f64]>>(rows: &[R]) -> Result<Self, ShapeError> {
        let cols = rows.first().map_or(0, |r| r.as_ref().len());
        let mut data = Vec::with_capacity(rows.len() * cols);
        for (i, r) in rows.iter().enumerate() {
            let r = r.as_ref();
            if r.len() != cols {
                return Err(ShapeError::Ragged {
                    row: i,
                    expected: cols,
                    got: r.len(),
                });
            }
            data.extend_from_slice(r);
        }
        Ok(Self {
            rows: rows.len(),
            cols,
            data,
        })
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    /// True when the matrix has no values.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Row `i` as a slice. Panics when `i >= rows` (like slice indexing).
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }

    pub fn row_mut(&mut self, i: usize) -> &mut [f64] {
        &mut self.data[i * self.cols..(i + 1) * self.cols]
    }

    /// Element `(i, j)`.
    pub fn get(&self, i: usize, j: usize) -> f64 {
        self.data[i * self.cols + j]
    }

    pub fn set(&mut self, i: usize, j: usize, v: f64) {
        self.data[i * self.cols + j] = v;
    }

    /// The row-major values.
    pub fn as_slice(&self) -> &[f64] {
        &self.data
    }

    pub fn as_mut_slice(&mut self) -> &mut [f64] {
        &mut self.data
    }

    pub fn into_vec(self) -> Vec<f64> {
        self.data
    }

    /// A copy of rows `range` (`range` clamped to the matrix).
    pub fn row_range(&self, range: std::ops::Range<usize>) -> Matrix {
        let end = range.end.min(self.rows);
        let start = range.start.min(end);
        Matrix {
            rows: end - start,
            cols: self.cols,
            data: self.data[start * self.cols..end * self.cols].to_vec(),
        }
    }

    /// Iterator over the rows.
    pub fn iter_rows(&self) -> impl ExactSizeIterator<Item = &[f64]> + '_ {
        (0..self.rows).map(move |i| &self.data[i * self.cols..(i + 1) * self.cols])
    }

    /// Position `(row, col)` of the first value that is NaN or infinite.
    pub fn first_non_finite(&self) -> Option<(usize, usize)> {
        let cols = self.cols.max(1);
        self.data
            .iter()
            .position(|v| !v.is_finite())
            .map(|p| (p / cols, p % cols))
    }
}

/// In-place Cholesky factorisation `A = L Lᵀ` of a symmetric positive-definite row-major
/// `d × d` matrix; the lower triangle of `a` is overwritten by `L` and the strict upper
/// triangle is zeroed. Returns the index of the first non-positive pivot on failure.
pub fn cholesky_in_place(a: &mut [f64], d: usize) -> Result<(), usize> {
    debug_assert_eq!(a.len(), d * d);
    for j in 0..d {
        let mut s = a[j * d + j];
        for k in 0..j {
            s -= a[j * d + k] * a[j * d + k];
        }
        if s.is_nan() || s <= 0.0 || s.is_infinite() {
            return Err(j);
        }
        let ljj = s.sqrt();
        a[j * d + j] = ljj;
        for i in j + 1..d {
            let mut s = a[i * d + j];
            for k in 0..j {
                s -= a[i * d + k] * a[j * d + k];
            }
            a[i * d + j] = s / ljj;
        }
        for i in 0..j {
            a[i * d + j] = 0.0;
        }
    }
    Ok(())
}

/// Inverse of a lower-triangular row-major `d × d` matrix `l` (also lower triangular).
/// The caller guarantees a non-zero diagonal (a Cholesky factor).
pub fn lower_triangular_inverse(l: &[f64], d: usize) -> Vec<f64> {
    let mut inv = vec![0.0; d * d];
    // Column j of L⁻¹ solves L x = e_j by forward substitution.
    for j in 0..d {
        inv[j * d + j] = 1.0 / l[j * d + j];
        for i in j + 1..d {
            let mut s = 0.0;
            for k in j..i {
                s -= l[i * d + k] * inv[k * d + j];
            }
            inv[i * d + j] = s / l[i * d + i];
        }
    }
    inv
}

/// Solves `L x = b` in place for lower-triangular row-major `l`.
pub fn forward_substitute(l: &[f64], d: usize, b: &mut [f64]) {
    for i in 0..d {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * d + k] * b[k];
        }
        b[i] = s / l[i * d + i];
    }
}

/// Solves `Lᵀ x = b` in place for lower-triangular row-major `l`.
pub fn backward_substitute_transposed(l: &[f64], d: usize, b: &mut [f64]) {
    for i in (0..d).rev() {
        let mut s = b[i];
        for k in i + 1..d {
            s -= l[k * d + i] * b[k];
        }
        b[i] = s / l[i * d + i];
    }
}

/// Natural logarithm of `Σ exp(v)`, stable for any finite input; `-∞` for an empty slice or
/// when every value is `-∞`.
/// Scores of a linear model, `coef · x + intercept` per row of `coef` (one row a class), as
/// scikit-learn's linear `decision_function`. `x.len()` must equal `coef.cols()`.
pub fn linear_scores(coef: &Matrix, intercept: &[f64], x: &[f64]) -> Vec<f64> {
    (0..coef.rows())
        .map(|k| coef.row(k).iter().zip(x).map(|(w, v)| w * v).sum::<f64>() + intercept[k])
        .collect()
}

pub fn log_sum_exp(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return f64::NEG_INFINITY;
    }
    if m == f64::INFINITY {
        return f64::INFINITY;
    }
    let s: f64 = v.iter().map(|x| (x - m).exp()).sum();
    m + s.ln()
}

/// ln 2 split for Cody–Waite reduction (fdlibm's ln2_hi, ln2_lo): n · LN2_HI is exact for |n| < 2¹¹.
const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);

/// Multiply-add `a · b + c`, either fused (one rounding; only used inside functions compiled
/// with the `fma` target feature, where it is one instruction) or plain. The numeric kernels
/// are generic over it so that one source serves both the FMA build and the portable one.
pub(crate) trait MulAdd: Copy {
    fn madd(a: f64, b: f64, c: f64) -> f64;
    /// Σ aᵢ bᵢ over the common length, in a fixed summation order.
    fn dot(a: &[f64], b: &[f64]) -> f64;
}

/// Fused multiply-add (`f64::mul_add`); its `dot` uses AVX2 + FMA when the CPU has them.
#[derive(Clone, Copy)]
pub(crate) struct Fused;

/// Separate multiply and add.
#[derive(Clone, Copy)]
pub(crate) struct Unfused;

impl MulAdd for Fused {
    #[inline(always)]
    fn madd(a: f64, b: f64, c: f64) -> f64 {
        a.mul_add(b, c)
    }

    #[inline(always)]
    fn dot(a: &[f64], b: &[f64]) -> f64 {
        #[cfg(target_arch = "x86_64")]
        if has_avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA (checked just above).
            return unsafe { dot_avx2_fma(a, b) };
        }
        dot8::<Unfused>(a, b)
    }
}

impl MulAdd for Unfused {
    #[inline(always)]
    fn madd(a: f64, b: f64, c: f64) -> f64 {
        a * b + c
    }

    #[inline(always)]
    fn dot(a: &[f64], b: &[f64]) -> f64 {
        dot8::<Unfused>(a, b)
    }
}

/// Σ aᵢ bᵢ with four 4-lane FMA accumulators (16 products per step), then a fixed-order
/// horizontal sum and a scalar tail.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
fn dot_avx2_fma(a: &[f64], b: &[f64]) -> f64 {
    use std::arch::x86_64::*;
    let n = a.len().min(b.len());
    let (pa, pb) = (a.as_ptr(), b.as_ptr());
    let mut acc = [_mm256_setzero_pd(); 4];
    let mut i = 0;
    // SAFETY: every load reads 4 values at offsets i..i + 4 ≤ n within both slices.
    unsafe {
        while i + 16 <= n {
            for (l, a4) in acc.iter_mut().enumerate() {
                let x = _mm256_loadu_pd(pa.add(i + 4 * l));
                let y = _mm256_loadu_pd(pb.add(i + 4 * l));
                *a4 = _mm256_fmadd_pd(x, y, *a4);
            }
            i += 16;
        }
        while i + 4 <= n {
            let x = _mm256_loadu_pd(pa.add(i));
            let y = _mm256_loadu_pd(pb.add(i));
            acc[0] = _mm256_fmadd_pd(x, y, acc[0]);
            i += 4;
        }
    }
    let s = _mm256_add_pd(_mm256_add_pd(acc[0], acc[1]), _mm256_add_pd(acc[2], acc[3]));
    let mut lanes = [0.0f64; 4];
    // SAFETY: `lanes` holds exactly 4 f64.
    unsafe { _mm256_storeu_pd(lanes.as_mut_ptr(), s) };
    let mut t = (lanes[0] + lanes[2]) + (lanes[1] + lanes[3]);
    while i < n {
        t = a[i].mul_add(b[i], t);
        i += 1;
    }
    t
}

/// `exp(x)` for `x ≤ 0` (any `x` below −708, including −∞ and NaN, gives 0), written with
/// arithmetic and bit operations only so that loops over it vectorise. Cody–Waite reduction
/// `x = n ln 2 + r`, |r| ≤ ln2/2, then the degree-12 Taylor polynomial of `exp(r)` (truncation
/// error < 2·10⁻¹⁶ relative) and a scaling by 2ⁿ through the exponent bits.
#[inline(always)]
pub(crate) fn exp_nonpositive<M: MulAdd>(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    // 1.5 · 2⁵²: adding it rounds to the nearest integer and leaves that integer in the low bits.
    const SHIFTER: f64 = 6_755_399_441_055_744.0;
    let ok = x >= -708.0;
    let xc = if ok { x } else { -708.0 };
    let t = M::madd(xc, LOG2E, SHIFTER);
    let n = t - SHIFTER;
    let r = M::madd(n, -LN2_HI, xc);
    let r = M::madd(n, -LN2_LO, r);
    let mut p = 1.0 / 479_001_600.0;
    p = M::madd(p, r, 1.0 / 39_916_800.0);
    p = M::madd(p, r, 1.0 / 3_628_800.0);
    p = M::madd(p, r, 1.0 / 362_880.0);
    p = M::madd(p, r, 1.0 / 40_320.0);
    p = M::madd(p, r, 1.0 / 5_040.0);
    p = M::madd(p, r, 1.0 / 720.0);
    p = M::madd(p, r, 1.0 / 120.0);
    p = M::madd(p, r, 1.0 / 24.0);
    p = M::madd(p, r, 1.0 / 6.0);
    p = M::madd(p, r, 0.5);
    p = M::madd(p, r, 1.0);
    p = M::madd(p, r, 1.0);
    let ni = (t.to_bits() as i64).wrapping_sub(SHIFTER.to_bits() as i64);
    let scale = f64::from_bits((ni.wrapping_add(1023) as u64) << 52);
    if ok { p * scale } else { 0.0 }
}

/// `ln(s)` for finite `s ≥ f64::MIN_POSITIVE` (positive normal numbers), vectorisable: split
/// `s = m · 2ᵉ` with `m ∈ [√½, √2)`, then `ln m = 2 atanh(f)`, `f = (m − 1)/(m + 1)`, summed
/// to f²¹ (|f| ≤ 0.172, truncation < 10⁻¹⁸).
#[inline(always)]
pub(crate) fn ln_positive<M: MulAdd>(s: f64) -> f64 {
    const TWO52: f64 = 4_503_599_627_370_496.0;
    let bits = s.to_bits();
    // Biased exponent as f64 without an int→float conversion: 2⁵² + e − 2⁵².
    let eb = f64::from_bits(0x4330_0000_0000_0000 | (bits >> 52)) - TWO52;
    let m = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    let big = m > std::f64::consts::SQRT_2;
    let m = if big { m * 0.5 } else { m };
    let e = eb - 1023.0 + if big { 1.0 } else { 0.0 };
    let f = (m - 1.0) / (m + 1.0);
    let f2 = f * f;
    let mut p = 1.0 / 21.0;
    p = M::madd(p, f2, 1.0 / 19.0);
    p = M::madd(p, f2, 1.0 / 17.0);
    p = M::madd(p, f2, 1.0 / 15.0);
    p = M::madd(p, f2, 1.0 / 13.0);
    p = M::madd(p, f2, 1.0 / 11.0);
    p = M::madd(p, f2, 1.0 / 9.0);
    p = M::madd(p, f2, 1.0 / 7.0);
    p = M::madd(p, f2, 1.0 / 5.0);
    p = M::madd(p, f2, 1.0 / 3.0);
    // 2 f (1 + f² p) = 2f + 2f·f²p
    let ln_m = M::madd(2.0 * f * f2, p, 2.0 * f);
    M::madd(e, LN2_HI, M::madd(e, LN2_LO, ln_m))
}

/// Σ aᵢ bᵢ with eight independent partial sums (so the loop vectorises without reordering
/// floating-point additions at run time: the order is fixed by the code).
#[inline(always)]
pub(crate) fn dot8<M: MulAdd>(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] = M::madd(x[l], y[l], acc[l]);
        }
    }
    let mut tail = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        tail = M::madd(*x, *y, tail);
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Σ aᵢ with eight independent partial sums.
#[inline(always)]
pub(crate) fn sum8(a: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let c = a.chunks_exact(8);
    let r = c.remainder();
    for x in c {
        for l in 0..8 {
            acc[l] += x[l];
        }
    }
    let tail: f64 = r.iter().sum();
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Whether the running CPU has AVX2 and FMA (checked once by the standard library's cache).
#[inline]
pub(crate) fn has_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matrix_shape_errors() {
        assert!(matches!(
            Matrix::new(2, 3, vec![0.0; 5]),
            Err(ShapeError::Length { .. })
        ));
        assert!(matches!(
            Matrix::from_rows(&[vec![1.0, 2.0], vec![3.0]]),
            Err(ShapeError::Ragged { row: 1, .. })
        ));
        let m = Matrix::from_rows(&[[1.0, 2.0], [3.0, 4.0]]).unwrap();
        assert_eq!(m.row(1), &[3.0, 4.0]);
        assert_eq!(m.iter_rows().count(), 2);
        let z = Matrix::zeros(3, 0);
        assert_eq!(z.iter_rows().count(), 3);
    }

    #[test]
    fn row_range_copies_the_rows_and_clamps_the_range() {
        let m = Matrix::from_rows(&[[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]).unwrap();
        let r = m.row_range(1..3);
        assert_eq!((r.rows(), r.cols()), (2, 2));
        assert_eq!(r.as_slice(), &[3.0, 4.0, 5.0, 6.0]);
        assert_eq!(m.row_range(2..9).as_slice(), &[5.0, 6.0]);
        assert_eq!(m.row_range(5..9).rows(), 0);
        assert_eq!(m.row_range(0..0).cols(), 2);
    }

    #[test]
    fn cholesky_and_inverse() {
        let mut a = vec![4.0, 2.0, 0.6, 2.0, 5.0, 1.0, 0.6, 1.0, 3.0];
        let orig = a.clone();
        cholesky_in_place(&mut a, 3).unwrap();
        // L Lᵀ = A
        for i in 0..3 {
            for j in 0..3 {
                let s: f64 = (0..3).map(|k| a[i * 3 + k] * a[j * 3 + k]).sum();
                assert!((s - orig[i * 3 + j]).abs() < 1e-12);
            }
        }
        let inv = lower_triangular_inverse(&a, 3);
        for i in 0..3 {
            for j in 0..3 {
                let s: f64 = (0..3).map(|k| inv[i * 3 + k] * a[k * 3 + j]).sum();
                assert!((s - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
        let mut b = vec![1.0, 2.0, 3.0];
        forward_substitute(&a, 3, &mut b);
        backward_substitute_transposed(&a, 3, &mut b);
        // b = A⁻¹ [1,2,3]
        for i in 0..3 {
            let s: f64 = (0..3).map(|k| orig[i * 3 + k] * b[k]).sum();
            assert!((s - (i + 1) as f64).abs() < 1e-12);
        }
        let mut bad = vec![1.0, 2.0, 2.0, 1.0];
        assert_eq!(cholesky_in_place(&mut bad, 2), Err(1));
    }

    #[test]
    fn log_sum_exp_is_stable() {
        assert!((log_sum_exp(&[1000.0, 1000.0]) - (1000.0 + 2f64.ln())).abs() < 1e-12);
        assert!((log_sum_exp(&[-1000.0, -1000.0]) - (-1000.0 + 2f64.ln())).abs() < 1e-12);
        assert_eq!(log_sum_exp(&[]), f64::NEG_INFINITY);
        assert_eq!(
            log_sum_exp(&[f64::NEG_INFINITY, f64::NEG_INFINITY]),
            f64::NEG_INFINITY
        );
    }

    #[test]
    fn fast_exp_and_ln_match_std() {
        let mut worst_e: f64 = 0.0;
        let mut worst_l: f64 = 0.0;
        for i in 0..20000 {
            let x = -(i as f64) * 0.0354321;
            let e = exp_nonpositive::<Unfused>(x);
            let f = exp_nonpositive::<Fused>(x);
            let r = x.exp();
            if r > 1e-300 {
                worst_e = worst_e.max(((e - r) / r).abs()).max(((f - r) / r).abs());
            }
            let s = 1.0 + i as f64 * 0.37;
            let l = ln_positive::<Unfused>(s);
            worst_l = worst_l.max((l - s.ln()).abs() / s.ln().abs().max(1e-300));
            let s2 = 1e-300 * (1.0 + i as f64);
            worst_l = worst_l.max((ln_positive::<Fused>(s2) - s2.ln()).abs() / s2.ln().abs());
        }
        assert!(worst_e < 1e-15, "exp rel err {worst_e}");
        assert!(worst_l < 1e-15, "ln rel err {worst_l}");
        assert_eq!(exp_nonpositive::<Unfused>(0.0), 1.0);
        assert_eq!(exp_nonpositive::<Unfused>(f64::NEG_INFINITY), 0.0);
        assert_eq!(exp_nonpositive::<Unfused>(-800.0), 0.0);
        assert_eq!(ln_positive::<Unfused>(1.0), 0.0);
        assert!((ln_positive::<Unfused>(2.0) - std::f64::consts::LN_2).abs() < 1e-16);
    }

    #[test]
    fn dot_and_sum_lanes() {
        let a: Vec<f64> = (0..37).map(|i| i as f64).collect();
        let b: Vec<f64> = (0..37).map(|i| 1.0 + i as f64 * 0.5).collect();
        let r: f64 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert!((dot8::<Unfused>(&a, &b) - r).abs() < 1e-9);
        assert!((sum8(&a) - 666.0).abs() < 1e-12);
    }
}
