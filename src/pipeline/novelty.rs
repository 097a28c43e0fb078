//! How far a recording is from the trials a model learned from: the model's own input features
//! summarised per trial (each column's mean and log standard deviation over the trial), and a
//! recording scored by how many between-trial standard deviations its summary lies from the
//! training trials' (a z-score per column and statistic; the largest one is reported).
//!
//! This is a per-trial check, not a per-frame likelihood: the training trials' frames were fitted
//! by the model, so their likelihood says little about a held-out trial, while the spread of trial
//! summaries across surgeons is what leave-one-user-out has to generalise across. On real JIGSAWS
//! a new surgeon of the same set-up gives a largest z of 2.6–2.8 (median over the held-out trials),
//! at most 5.1 (docs/results.md); [`FAR_Z`] is where `segment` and the review panel start to warn.

use crate::core::linalg::Matrix;
use serde::{Deserialize, Serialize};

/// A recording whose largest z is above this is reported as far from the training trials.
/// Chosen on the held-out trials of the real development tasks (JIGSAWS Suturing and Knot_Tying,
/// leave-one-user-out, docs/results.md): it leaves every held-out trial below it (largest 5.1 of
/// 74), with a margin for the maximum over the 34 statistics of a quick model's 17 features.
pub const FAR_Z: f64 = 6.0;

/// The floor of a between-trial standard deviation, as a fraction of the column's mean within-trial
/// standard deviation (level) or in log units (spread): a column the model makes constant across
/// trials (a centred position's mean is 0 in every trial) then scores 0, not 0 / 0.
const LEVEL_FLOOR: f64 = 0.05;
const SPREAD_FLOOR: f64 = 0.05;

/// What the training trials' summaries look like, per feature column.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialSpread {
    pub trials: usize,
    pub columns: Vec<ColumnSpread>,
}

/// Across the training trials: the mean and standard deviation of a column's per-trial mean
/// (`level`) and of its per-trial log standard deviation (`spread`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ColumnSpread {
    pub level_mean: f64,
    pub level_sd: f64,
    pub spread_mean: f64,
    pub spread_sd: f64,
}

/// Which per-trial statistic is off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Statistic {
    /// The column's mean over the trial (a workspace offset, a bias).
    Level,
    /// The column's standard deviation over the trial (its range, a unit or scale change, pace).
    Spread,
}

/// How far one recording is from the training trials: the largest z, where it is, and the
/// recording's and the training trials' values of that statistic.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Novelty {
    pub z: f64,
    pub column: usize,
    pub statistic: Statistic,
    /// The recording's value (mean, or standard deviation) of that column.
    pub value: f64,
    /// The training trials' mean of it (for spread: exp of the mean log standard deviation).
    pub typical: f64,
}

impl Novelty {
    pub fn is_far(&self) -> bool {
        self.z > FAR_Z
    }

    /// With the feature's name, for reports and the review panel.
    pub fn named(self, feature: String) -> NamedNovelty {
        NamedNovelty {
            far: self.is_far(),
            z: self.z,
            feature,
            statistic: self.statistic,
            value: self.value,
            typical: self.typical,
        }
    }
}

/// A [`Novelty`] with its feature's name (`segment --json`'s `novelty`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NamedNovelty {
    /// z above [`FAR_Z`].
    pub far: bool,
    pub z: f64,
    pub feature: String,
    pub statistic: Statistic,
    pub value: f64,
    pub typical: f64,
}

impl NamedNovelty {
    /// "far from its training trials: PSM1 speed spread 0.031 (typical 0.012), z 8.4" or "like its
    /// training trials (largest z 2.1, PSM2 jaw level)".
    pub fn describe(&self) -> String {
        let stat = match self.statistic {
            Statistic::Level => "level",
            Statistic::Spread => "spread",
        };
        if self.far {
            format!(
                "far from its training trials: {} {stat} {:.4} (typical {:.4}), z {:.1} > {FAR_Z}",
                self.feature, self.value, self.typical, self.z
            )
        } else {
            format!(
                "like its training trials (largest z {:.1}, {} {stat})",
                self.z, self.feature
            )
        }
    }
}

/// Per column of `x`: its mean and its log standard deviation over the rows (a column without
/// spread gets ln of the smallest positive f64 instead of −∞).
fn summary(x: &Matrix) -> Vec<(f64, f64)> {
    let (n, d) = (x.rows(), x.cols());
    (0..d)
        .map(|j| {
            let mean = (0..n).map(|t| x.get(t, j)).sum::<f64>() / n as f64;
            let var = (0..n).map(|t| (x.get(t, j) - mean).powi(2)).sum::<f64>() / n as f64;
            (mean, var.sqrt().max(f64::MIN_POSITIVE).ln())
        })
        .collect()
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (m, var.sqrt())
}

impl TrialSpread {
    /// The summaries of `trials` (each frames × d, the same d); `None` with fewer than three
    /// non-empty trials (no spread to compare against) or differing widths.
    pub fn fit<'a>(trials: impl IntoIterator<Item = &'a Matrix>) -> Option<TrialSpread> {
        let sums: Vec<Vec<(f64, f64)>> = trials
            .into_iter()
            .filter(|x| x.rows() > 1)
            .map(summary)
            .collect();
        let d = sums.first()?.len();
        if sums.len() < 3 || sums.iter().any(|s| s.len() != d) {
            return None;
        }
        let columns = (0..d)
            .map(|j| {
                let levels: Vec<f64> = sums.iter().map(|s| s[j].0).collect();
                let spreads: Vec<f64> = sums.iter().map(|s| s[j].1).collect();
                let (level_mean, level_sd) = mean_sd(&levels);
                let (spread_mean, spread_sd) = mean_sd(&spreads);
                ColumnSpread {
                    level_mean,
                    level_sd,
                    spread_mean,
                    spread_sd,
                }
            })
            .collect();
        Some(TrialSpread {
            trials: sums.len(),
            columns,
        })
    }

    /// How far `x` (frames × the same d) is from the training trials: per column
    /// z_level = |μ − mean(μ)| / max(sd(μ), 0.05 · exp(mean(ln σ))) and
    /// z_spread = |ln σ − mean(ln σ)| / max(sd(ln σ), 0.05), the largest of all. `None` for a
    /// recording of fewer than two frames or another width.
    pub fn novelty(&self, x: &Matrix) -> Option<Novelty> {
        if x.rows() < 2 || x.cols() != self.columns.len() {
            return None;
        }
        let mut best: Option<Novelty> = None;
        for (j, ((mu, ls), c)) in summary(x).into_iter().zip(&self.columns).enumerate() {
            let level_scale = c.level_sd.max(LEVEL_FLOOR * c.spread_mean.exp());
            let cand = [
                (
                    (mu - c.level_mean).abs() / level_scale,
                    Statistic::Level,
                    mu,
                    c.level_mean,
                ),
                (
                    (ls - c.spread_mean).abs() / c.spread_sd.max(SPREAD_FLOOR),
                    Statistic::Spread,
                    ls.exp(),
                    c.spread_mean.exp(),
                ),
            ];
            for (z, statistic, value, typical) in cand {
                if z.is_finite() && best.is_none_or(|b| z > b.z) {
                    best = Some(Novelty {
                        z,
                        column: j,
                        statistic,
                        value,
                        typical,
                    });
                }
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn trial(rng: &mut rand_chacha::ChaCha8Rng, offset: f64, scale: f64) -> Matrix {
        let n = 200;
        let mut data = Vec::with_capacity(n * 2);
        for _ in 0..n {
            data.push(offset + scale * rng.gen_range(-1.0..1.0));
            data.push(rng.gen_range(-1.0..1.0));
        }
        Matrix::new(n, 2, data).unwrap()
    }

    #[test]
    fn a_trial_like_the_training_ones_is_near_and_an_offset_or_rescaled_one_is_far() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        // Training trials whose column 0 sits at offsets spread with sd ≈ 0.3.
        let train: Vec<Matrix> = (0..12)
            .map(|k| trial(&mut rng, 0.3 * ((k % 5) as f64 - 2.0) / 1.4, 1.0))
            .collect();
        let s = TrialSpread::fit(&train).unwrap();
        assert_eq!(s.trials, 12);
        let near = s.novelty(&trial(&mut rng, 0.1, 1.0)).unwrap();
        assert!(near.z < 3.0 && !near.is_far(), "{near:?}");
        let shifted = s.novelty(&trial(&mut rng, 5.0, 1.0)).unwrap();
        assert!(shifted.is_far(), "{shifted:?}");
        assert_eq!((shifted.column, shifted.statistic), (0, Statistic::Level));
        assert!((shifted.value - 5.0).abs() < 0.2, "{shifted:?}");
        // Ten times the range (another unit): the spread of column 0 is off.
        let scaled = s.novelty(&trial(&mut rng, 0.0, 10.0)).unwrap();
        assert!(scaled.is_far(), "{scaled:?}");
        assert_eq!(scaled.statistic, Statistic::Spread);
        assert_eq!(scaled.column, 0);
    }

    #[test]
    fn a_column_constant_across_trials_scores_zero_not_nan_and_widths_must_match() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        // Centred columns: every trial's mean is exactly 0.
        let centre = |x: Matrix| {
            let n = x.rows();
            let m: Vec<f64> = (0..x.cols())
                .map(|j| (0..n).map(|t| x.get(t, j)).sum::<f64>() / n as f64)
                .collect();
            let data = (0..n)
                .flat_map(|t| (0..x.cols()).map(move |j| (t, j)))
                .map(|(t, j)| x.get(t, j) - m[j])
                .collect();
            Matrix::new(n, x.cols(), data).unwrap()
        };
        let train: Vec<Matrix> = (0..5).map(|_| centre(trial(&mut rng, 0.0, 1.0))).collect();
        let s = TrialSpread::fit(&train).unwrap();
        let v = s.novelty(&centre(trial(&mut rng, 3.0, 1.0))).unwrap();
        assert!(v.z.is_finite() && v.z < 3.0, "{v:?}");
        assert!(s.novelty(&Matrix::zeros(10, 3)).is_none());
        assert!(TrialSpread::fit(&train[..2]).is_none());
    }
}
