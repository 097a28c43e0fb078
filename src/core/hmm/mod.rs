//! Hidden Markov models (paper 000 §III-D; Rabiner 1989, "A tutorial on hidden Markov models").
//!
//! - [`categorical`]: discrete emissions, Baum-Welch over many sequences with Rabiner's scaled
//!   forward-backward, forward scoring, Viterbi and posteriors. Used for skill classification
//!   (one HMM per skill level over sliding-window FFT symbols).
//! - [`LogHmm`]: a log-domain Markov chain over states whose per-frame emission
//!   log-likelihoods come from elsewhere (Gaussians, GMMs, ...): Viterbi and forward.
//! - [`gaussian`]: Gaussian / GMM emissions with supervised estimation from labelled
//!   sequences (a grammar HMM for automatic segmentation, METHODS.md).

pub mod categorical;
pub mod gaussian;

pub use categorical::{BaumWelch, BaumWelchFit, CategoricalHmm};
pub use gaussian::{
    Emission, EmissionFit, FullGaussian, LabelledHmm, LabelledHmmConfig, Segmentation,
    StateEmission,
};

/// Everything that can go wrong when building, fitting or applying an HMM.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HmmError {
    #[error("the model needs at least one state (got n_states = 0)")]
    NoStates,
    #[error("the model needs at least one symbol (got n_symbols = 0)")]
    NoSymbols,
    #[error("{what} has {got} values but {expected} were expected for this model's size")]
    Shape {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{what}: entry {index} is {value}, but probabilities must be finite and non-negative")]
    BadProbability {
        what: &'static str,
        index: usize,
        value: f64,
    },
    #[error("{what}: row {row} sums to {sum}, not 1 (normalise the row)")]
    NotNormalised {
        what: &'static str,
        row: usize,
        sum: f64,
    },
    #[error("path position {position}: state {state} is outside 0..{n_states}")]
    StateOutOfRange {
        position: usize,
        state: usize,
        n_states: usize,
    },
    #[error("no sequences were given: pass at least one non-empty sequence")]
    NoSequences,
    #[error("sequence {sequence} is empty: drop it or give it at least one observation")]
    EmptySequence { sequence: usize },
    #[error(
        "sequence {sequence}, position {position}: symbol {symbol} is outside the alphabet 0..{n_symbols}"
    )]
    SymbolOutOfRange {
        sequence: usize,
        position: usize,
        symbol: usize,
        n_symbols: usize,
    },
    #[error(
        "sequence {sequence} has probability 0 under the model (from position {position} on): \
         raise min_emission_prob or the pseudocounts so that no observation is impossible"
    )]
    ImpossibleSequence { sequence: usize, position: usize },
    #[error("invalid parameter {name} = {value}: {expected}")]
    InvalidParameter {
        name: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error(
        "sequence {sequence} has {frames} frames but {labels} labels: give one label per frame"
    )]
    LabelLength {
        sequence: usize,
        frames: usize,
        labels: usize,
    },
    #[error("sequence {sequence}, frame {frame}: label {label} is outside 0..{n_labels}")]
    LabelOutOfRange {
        sequence: usize,
        frame: usize,
        label: usize,
        n_labels: usize,
    },
    #[error("sequence {sequence} has {got} feature columns but the model has {expected}")]
    Dimension {
        sequence: usize,
        expected: usize,
        got: usize,
    },
    #[error(
        "sequence {sequence}, frame {frame}, feature {column} is not finite: \
         drop or interpolate missing samples before fitting"
    )]
    NonFiniteFeature {
        sequence: usize,
        frame: usize,
        column: usize,
    },
    #[error(
        "the covariance of label {label}, sub-state {substate} ({frames} frames) is not \
         positive definite: raise reg_covar or use fewer sub-states"
    )]
    SingularCovariance {
        label: usize,
        substate: usize,
        frames: usize,
    },
    #[error("label {label}, sub-state {substate}: fitting its GMM failed: {source}")]
    Mixture {
        label: usize,
        substate: usize,
        source: crate::core::gmm::GmmError,
    },
    #[error("cancelled by the progress callback after {completed} of the iterations")]
    Cancelled { completed: usize },
}

/// `ln Σ exp(xᵢ)` without overflow; `-∞` when every term is `-∞` (or the slice is empty).
pub fn log_sum_exp(xs: &[f64]) -> f64 {
    let m = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return m;
    }
    m + xs.iter().map(|&x| (x - m).exp()).sum::<f64>().ln()
}

/// Accumulates `Σ ln cₜ` for scaling factors `cₜ ∈ (0, 1]` without taking a logarithm per step:
/// the factors are multiplied and the product is flushed into the log when it gets small.
/// Forward scoring spends most of its time elsewhere only if it avoids one `ln` per step.
#[derive(Debug, Clone, Copy)]
pub(crate) struct LogProduct {
    log: f64,
    prod: f64,
}

impl LogProduct {
    const FLUSH_BELOW: f64 = 1e-200;

    pub(crate) fn new() -> Self {
        Self {
            log: 0.0,
            prod: 1.0,
        }
    }

    #[inline]
    pub(crate) fn push(&mut self, c: f64) {
        // c ≥ 1e-100 keeps prod ≥ 1e-300 (normal) before the next flush; c may exceed 1 for
        // density emissions, in which case the product simply grows until flushed.
        if !(1e-100..=1e100).contains(&c) {
            self.log += c.ln();
            return;
        }
        self.prod *= c;
        if !(Self::FLUSH_BELOW..=1e200).contains(&self.prod) {
            self.log += self.prod.ln();
            self.prod = 1.0;
        }
    }

    pub(crate) fn ln(&self) -> f64 {
        self.log + self.prod.ln()
    }
}

/// A Markov chain in the log domain whose emission log-likelihoods are supplied per frame:
/// `log_emission[t * n_states + j] = ln p(xₜ | state j)` (row-major `T × N`).
///
/// Use it for sticky smoothing of frame-wise GMM labels or any decoder over precomputed
/// scores. `ln 0 = -∞` entries (forbidden starts, transitions or ends) are allowed.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LogHmm {
    n_states: usize,
    #[serde(with = "log_probs")]
    log_start: Vec<f64>,
    /// Row-major `N × N`: `log_trans[i * N + j] = ln P(state j at t+1 | state i at t)`.
    #[serde(with = "log_probs")]
    log_trans: Vec<f64>,
    /// `ln P(sequence ends | last state)`, or `None` for no end model (every state may end).
    #[serde(with = "optional_log_probs")]
    log_end: Option<Vec<f64>>,
}

/// JSON has no −∞: log-probabilities are stored with `null` for `ln 0`.
mod log_probs {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(v: &[f64], s: S) -> Result<S::Ok, S::Error> {
        let o: Vec<Option<f64>> = v
            .iter()
            .map(|&x| (x != f64::NEG_INFINITY).then_some(x))
            .collect();
        o.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        let o: Vec<Option<f64>> = Vec::deserialize(d)?;
        Ok(o.into_iter()
            .map(|x| x.unwrap_or(f64::NEG_INFINITY))
            .collect())
    }
}

mod optional_log_probs {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &Option<Vec<f64>>, s: S) -> Result<S::Ok, S::Error> {
        match v {
            Some(v) => {
                let o: Vec<Option<f64>> = v
                    .iter()
                    .map(|&x| (x != f64::NEG_INFINITY).then_some(x))
                    .collect();
                s.serialize_some(&o)
            }
            None => s.serialize_none(),
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Vec<f64>>, D::Error> {
        let o: Option<Vec<Option<f64>>> = Option::deserialize(d)?;
        Ok(o.map(|v| {
            v.into_iter()
                .map(|x| x.unwrap_or(f64::NEG_INFINITY))
                .collect()
        }))
    }
}

/// The most likely state path and its joint log-probability `ln P(x, path)`.
#[derive(Debug, Clone, PartialEq)]
pub struct ViterbiPath {
    pub log_prob: f64,
    pub states: Vec<usize>,
}

impl LogHmm {
    /// From log-probabilities (not checked for normalisation: a decoder may use weighted scores),
    /// only for shape and for NaN / +∞.
    pub fn new(
        log_start: Vec<f64>,
        log_trans: Vec<f64>,
        log_end: Option<Vec<f64>>,
    ) -> Result<Self, HmmError> {
        let n = log_start.len();
        if n == 0 {
            return Err(HmmError::NoStates);
        }
        check_len("log_trans", &log_trans, n * n)?;
        if let Some(end) = &log_end {
            check_len("log_end", end, n)?;
        }
        for (what, xs) in [("log_start", &log_start), ("log_trans", &log_trans)]
            .into_iter()
            .chain(log_end.as_ref().map(|e| ("log_end", e)))
        {
            if let Some((index, &value)) = xs
                .iter()
                .enumerate()
                .find(|(_, x)| x.is_nan() || **x == f64::INFINITY)
            {
                return Err(HmmError::BadProbability { what, index, value });
            }
        }
        Ok(Self {
            n_states: n,
            log_start,
            log_trans,
            log_end,
        })
    }

    /// From probabilities: `start` (N), row-major `trans` (N × N) and optional `end` (N), where
    /// each row of `trans` together with the matching `end` entry sums to 1.
    pub fn from_probabilities(
        start: &[f64],
        trans: &[f64],
        end: Option<&[f64]>,
    ) -> Result<Self, HmmError> {
        let n = start.len();
        if n == 0 {
            return Err(HmmError::NoStates);
        }
        check_len("trans", trans, n * n)?;
        check_probabilities("start", start)?;
        check_probabilities("trans", trans)?;
        check_rows("start", start, 1, None)?;
        if let Some(end) = end {
            check_len("end", end, n)?;
            check_probabilities("end", end)?;
        }
        check_rows("trans", trans, n, end)?;
        Ok(Self {
            n_states: n,
            log_start: start.iter().map(|p| p.ln()).collect(),
            log_trans: trans.iter().map(|p| p.ln()).collect(),
            log_end: end.map(|e| e.iter().map(|p| p.ln()).collect()),
        })
    }

    /// A "sticky" chain: uniform start, stay with probability `stay`, otherwise move to one of
    /// the other states uniformly. Smooths frame-wise labels when decoded by Viterbi.
    pub fn sticky(n_states: usize, stay: f64) -> Result<Self, HmmError> {
        if n_states == 0 {
            return Err(HmmError::NoStates);
        }
        if !(stay > 0.0 && stay <= 1.0) {
            return Err(HmmError::InvalidParameter {
                name: "stay",
                value: stay,
                expected: "a probability in (0, 1]",
            });
        }
        let n = n_states;
        let off = if n > 1 {
            (1.0 - stay) / (n - 1) as f64
        } else {
            0.0
        };
        let mut trans = vec![off; n * n];
        for i in 0..n {
            trans[i * n + i] = if n > 1 { stay } else { 1.0 };
        }
        Self::from_probabilities(&vec![1.0 / n as f64; n], &trans, None)
    }

    pub fn n_states(&self) -> usize {
        self.n_states
    }
    pub fn log_start(&self) -> &[f64] {
        &self.log_start
    }
    /// Row-major `N × N`.
    pub fn log_trans(&self) -> &[f64] {
        &self.log_trans
    }
    pub fn log_end(&self) -> Option<&[f64]> {
        self.log_end.as_deref()
    }

    fn check_emission(&self, log_emission: &[f64]) -> Result<usize, HmmError> {
        let n = self.n_states;
        if log_emission.is_empty() {
            return Err(HmmError::EmptySequence { sequence: 0 });
        }
        if !log_emission.len().is_multiple_of(n) {
            return Err(HmmError::Shape {
                what: "log_emission (T × n_states)",
                expected: (log_emission.len() / n + 1) * n,
                got: log_emission.len(),
            });
        }
        if let Some((index, &value)) = log_emission
            .iter()
            .enumerate()
            .find(|(_, x)| x.is_nan() || **x == f64::INFINITY)
        {
            return Err(HmmError::BadProbability {
                what: "log_emission",
                index,
                value,
            });
        }
        Ok(log_emission.len() / n)
    }

    /// Viterbi decoding in the log domain (Rabiner eq. 105a–105b):
    /// `δₜ(j) = maxᵢ [δₜ₋₁(i) + ln aᵢⱼ] + ln bⱼ(xₜ)`, ties going to the lowest state index.
    /// With an end model the last step adds `ln P(end | j)`.
    /// If every path is impossible the result has `log_prob = -∞` (and some path).
    pub fn viterbi(&self, log_emission: &[f64]) -> Result<ViterbiPath, HmmError> {
        let t_len = self.check_emission(log_emission)?;
        Ok(viterbi_core(
            self.n_states,
            &self.log_start,
            &self.log_trans,
            self.log_end.as_deref(),
            t_len,
            |t| &log_emission[t * self.n_states..(t + 1) * self.n_states],
            1.0,
        ))
    }

    /// Forward log-likelihood `ln Σ_paths P(x, path)` in the log domain (log-sum-exp per step).
    pub fn forward(&self, log_emission: &[f64]) -> Result<f64, HmmError> {
        let t_len = self.check_emission(log_emission)?;
        Ok(forward_log_core(
            self.n_states,
            &self.log_start,
            &self.log_trans,
            self.log_end.as_deref(),
            t_len,
            |t| &log_emission[t * self.n_states..(t + 1) * self.n_states],
            1.0,
        ))
    }
}

/// Shared Viterbi: `emission(t)` gives the N emission log-likelihoods of frame t, each
/// multiplied by `weight` (the "acoustic scale").
pub fn viterbi_core<'e>(
    n: usize,
    log_start: &[f64],
    log_trans: &[f64],
    log_end: Option<&[f64]>,
    t_len: usize,
    emission: impl Fn(usize) -> &'e [f64],
    weight: f64,
) -> ViterbiPath {
    debug_assert!(t_len > 0);
    // The possible predecessors i of each state j (ln a_ij > −∞), in increasing i, with ln a_ij:
    // the max over predecessors skips the impossible moves. A labelled HMM's chain of sub-states
    // is mostly impossible moves (a sub-state is entered from its own label's earlier sub-states or
    // by an exit from another label into sub-state 0), so this is several times fewer terms than
    // the dense N × N; the argmax is the same, ties included (the first i of the largest value).
    let mut pred_start = Vec::with_capacity(n + 1);
    let mut pred_i: Vec<u32> = Vec::new();
    let mut pred_a: Vec<f64> = Vec::new();
    pred_start.push(0);
    for j in 0..n {
        for i in 0..n {
            let a = log_trans[i * n + j];
            if a > f64::NEG_INFINITY {
                pred_i.push(i as u32);
                pred_a.push(a);
            }
        }
        pred_start.push(pred_i.len());
    }
    let mut back = vec![0u32; t_len * n];
    let mut delta: Vec<f64> = (0..n)
        .map(|j| log_start[j] + weighted(emission(0)[j], weight))
        .collect();
    let mut next = vec![0.0; n];
    for t in 1..t_len {
        let e = emission(t);
        let bp = &mut back[t * n..(t + 1) * n];
        for j in 0..n {
            let (lo, hi) = (pred_start[j], pred_start[j + 1]);
            let mut best = f64::NEG_INFINITY;
            let mut arg = 0usize;
            for (&i, &a) in pred_i[lo..hi].iter().zip(&pred_a[lo..hi]) {
                let v = delta[i as usize] + a;
                if v > best {
                    best = v;
                    arg = i as usize;
                }
            }
            next[j] = best + weighted(e[j], weight);
            bp[j] = arg as u32;
        }
        std::mem::swap(&mut delta, &mut next);
    }
    if let Some(end) = log_end {
        for j in 0..n {
            delta[j] += end[j];
        }
    }
    let mut best = f64::NEG_INFINITY;
    let mut last = 0usize;
    for (j, &d) in delta.iter().enumerate() {
        if d > best {
            best = d;
            last = j;
        }
    }
    let mut states = vec![0usize; t_len];
    states[t_len - 1] = last;
    for t in (1..t_len).rev() {
        last = back[t * n + last] as usize;
        states[t - 1] = last;
    }
    ViterbiPath {
        log_prob: best,
        states,
    }
}

/// `weight · e`, keeping `-∞` for impossible emissions even when the weight is 0.
#[inline]
pub fn weighted(e: f64, weight: f64) -> f64 {
    if e == f64::NEG_INFINITY {
        e
    } else {
        e * weight
    }
}

/// Shared log-domain forward pass (Rabiner eq. 19–21 with sums as log-sum-exp).
pub(crate) fn forward_log_core<'e>(
    n: usize,
    log_start: &[f64],
    log_trans: &[f64],
    log_end: Option<&[f64]>,
    t_len: usize,
    emission: impl Fn(usize) -> &'e [f64],
    weight: f64,
) -> f64 {
    let mut log_trans_t = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            log_trans_t[j * n + i] = log_trans[i * n + j];
        }
    }
    let mut alpha: Vec<f64> = (0..n)
        .map(|j| log_start[j] + weighted(emission(0)[j], weight))
        .collect();
    let mut next = vec![0.0; n];
    let mut terms = vec![0.0; n];
    for t in 1..t_len {
        let e = emission(t);
        for j in 0..n {
            let col = &log_trans_t[j * n..(j + 1) * n];
            for i in 0..n {
                terms[i] = alpha[i] + col[i];
            }
            next[j] = log_sum_exp(&terms) + weighted(e[j], weight);
        }
        std::mem::swap(&mut alpha, &mut next);
    }
    if let Some(end) = log_end {
        for j in 0..n {
            alpha[j] += end[j];
        }
    }
    log_sum_exp(&alpha)
}

pub(crate) fn check_len(what: &'static str, xs: &[f64], expected: usize) -> Result<(), HmmError> {
    if xs.len() != expected {
        return Err(HmmError::Shape {
            what,
            expected,
            got: xs.len(),
        });
    }
    Ok(())
}

pub(crate) fn check_probabilities(what: &'static str, xs: &[f64]) -> Result<(), HmmError> {
    match xs
        .iter()
        .enumerate()
        .find(|(_, p)| !(p.is_finite() && **p >= 0.0))
    {
        Some((index, &value)) => Err(HmmError::BadProbability { what, index, value }),
        None => Ok(()),
    }
}

/// Rows of `xs` (each of length `xs.len() / rows`, plus `extra[row]` if given) must sum to 1.
pub(crate) fn check_rows(
    what: &'static str,
    xs: &[f64],
    rows: usize,
    extra: Option<&[f64]>,
) -> Result<(), HmmError> {
    let cols = xs.len() / rows.max(1);
    for r in 0..rows {
        let sum: f64 =
            xs[r * cols..(r + 1) * cols].iter().sum::<f64>() + extra.map_or(0.0, |e| e[r]);
        if (sum - 1.0).abs() > 1e-6 {
            return Err(HmmError::NotNormalised { what, row: r, sum });
        }
    }
    Ok(())
}
