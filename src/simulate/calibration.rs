//! The statistics the simulator is calibrated against, computed from simulated trials with the definitions of
//! `scripts/calibrate/calibrate_sim.py`, which computes them from the real JIGSAWS release (Gao et al., "JHU-ISI
//! Gesture and Skill Assessment Working Set", M2CAI 2014). Both write the same JSON shape ([`TaskStats`]), so
//! the committed real numbers (`tests/fixtures/calibration/jigsaws_stats.json`) and the simulator's can be
//! compared field by field (docs/simulator-calibration.md).
//!
//! Definitions (kept in step with the Python program):
//! - frames are the 30 Hz samples; a gesture of the ground truth lasts (end − start) / 30 s with an exclusive
//!   end (JIGSAWS: (end − start + 1) / 30 with inclusive frames); the first labelled frame is 1-based, the
//!   unlabelled tail is rows − (last labelled frame), an internal gap is the number of unlabelled frames
//!   between two consecutive segments;
//! - tool-tip speed |p_k − p_{k−1}| · 30 over the labelled frames (mm/s), "still" the fraction of those
//!   steps slower than 5 mm/s; jaw angle mean, 5th and 95th percentile over the labelled frames;
//! - per level the median and quartiles (linear interpolation, numpy's default) of the per-trial values;
//! - variance components of a per-trial value (levels > surgeons > trials, unweighted; see [`components`]).

use super::protocol;
use super::{Simulated, Task, TrialSpec, simulate_kinematics};
use crate::annotate::SURGEME_TRACK;
use crate::session::{Session, Skill};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

const RATE: f64 = 30.0;
/// Below this tool-tip speed a step counts as still (m/s).
const STILL_M_S: f64 = 0.005;
const TOOLS: [(&str, &str, &str); 2] = [
    ("PSM1", "/PSM1/measured_cp", "/PSM1/jaw/measured_js"),
    ("PSM2", "/PSM2/measured_cp", "/PSM2/jaw/measured_js"),
];

/// Median and quartiles of a sample (`None` in the JSON when the sample is empty).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quartiles {
    pub n: usize,
    pub median: f64,
    pub q25: f64,
    pub q75: f64,
}

/// Smallest, median and largest value of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    pub n: usize,
    pub min: f64,
    pub median: f64,
    pub max: f64,
}

/// Variance components of a per-trial value: how much the levels differ against how much surgeons of one
/// level differ and how much one surgeon's trials differ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Components {
    pub level_means: BTreeMap<String, f64>,
    pub surgeons: usize,
    pub between_level: f64,
    pub between_surgeon_within_level: f64,
    pub within_surgeon: f64,
    pub ratio: Option<f64>,
}

/// Where the labelling starts and ends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Labelling {
    pub first_labelled_frame: Spread,
    pub tail_frames: Spread,
    pub max_gap_frames: Spread,
    pub trials_with_gap_over_30_frames: usize,
}

/// Facts about the gesture sequences.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sequence {
    pub segments_per_trial: Spread,
    /// `ends_G6_G11`, `ends_G11`, `starts_G1`, and per task the gesture counts (`G8_per_trial`, …).
    #[serde(flatten)]
    pub facts: BTreeMap<String, f64>,
}

/// The statistics of one task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskStats {
    pub trials: usize,
    #[serde(default)]
    pub skipped: Vec<String>,
    pub trials_per_level: BTreeMap<String, usize>,
    pub surgeons_per_level: BTreeMap<String, usize>,
    /// Gesture → level (`E`, `I`, `N`) → durations in seconds.
    pub gesture_duration_s: BTreeMap<String, BTreeMap<String, Option<Quartiles>>>,
    /// Per-trial value (`recording_s`, `labelled_s`, `segments`, `speed_PSM1`, `still_PSM1`,
    /// `jaw_mean_PSM1`, `jaw_p05_PSM1`, `jaw_p95_PSM1`, the same for PSM2) → level → its distribution.
    pub per_level: BTreeMap<String, BTreeMap<String, Option<Quartiles>>>,
    /// `log_labelled_s`, `speed_PSM1`, `speed_PSM2` → variance components.
    pub variance: BTreeMap<String, Components>,
    pub labelling: Labelling,
    pub sequence: Sequence,
}

/// One trial reduced to what the statistics need.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialRecord {
    pub surgeon: String,
    pub level: Skill,
    pub rows: usize,
    /// Segments as (first frame, end frame exclusive, label), 0-based.
    pub segments: Vec<(usize, usize, String)>,
    /// Per tool (PSM1, PSM2): tip positions (m) and jaw angles (rad), one per frame.
    pub tools: [(Vec<Vector3<f64>>, Vec<f64>); 2],
}

/// Reduce a simulated kinematic trial; `None` for a session without the surgeme track, tool streams or
/// surgeon and skill (a force session).
pub fn trial_record(sim: &Simulated) -> Option<TrialRecord> {
    record_of(&sim.session, &sim.annotation)
}

fn record_of(session: &Session, annotation: &crate::annotate::Annotation) -> Option<TrialRecord> {
    let cp = session.stream(TOOLS[0].1)?;
    let ts = &cp.timestamps;
    let frame = |ns: i64| ts.partition_point(|&t| t < ns);
    let track = annotation.track(SURGEME_TRACK)?;
    let segments = track
        .segments
        .iter()
        .map(|s| (frame(s.start_ns), frame(s.end_ns), s.label.clone()))
        .collect::<Vec<_>>();
    let tool = |pose: &str, jaw: &str| -> Option<(Vec<Vector3<f64>>, Vec<f64>)> {
        let p = session.stream(pose)?;
        let c = |name: &str| p.channels.iter().find(|c| c.name == name);
        let (x, y, z) = (
            c("pose.position.x")?,
            c("pose.position.y")?,
            c("pose.position.z")?,
        );
        let pos = (0..p.timestamps.len())
            .map(|i| Vector3::new(x.values[i], y.values[i], z.values[i]))
            .collect();
        let j = session.stream(jaw)?;
        let a = j.channels.iter().find(|c| c.name == "position[0]")?;
        Some((pos, a.values.clone()))
    };
    Some(TrialRecord {
        surgeon: session.meta.surgeon.clone()?,
        level: session.meta.skill?,
        rows: ts.len(),
        segments,
        tools: [tool(TOOLS[0].1, TOOLS[0].2)?, tool(TOOLS[1].1, TOOLS[1].2)?],
    })
}

/// The surgeons of a JIGSAWS-like design: 2 experts, 2 intermediates and 4 novices (the real suturing and
/// knot-tying sets), each with `trials` trials.
pub const JIGSAWS_SURGEONS: [&str; 8] = ["E1", "E2", "I1", "I2", "N1", "N2", "N3", "N4"];

/// Simulate `task` for the JIGSAWS-like design of each seed in `seeds`. Surgeons are identified as
/// `<seed>/<id>`: each seed draws new people.
pub fn simulate_design(task: Task, seeds: &[u64], trials: u32) -> Vec<TrialRecord> {
    use rayon::prelude::*;
    let specs: Vec<TrialSpec> = seeds
        .iter()
        .flat_map(|&seed| {
            JIGSAWS_SURGEONS.iter().flat_map(move |id| {
                (1..=trials).map(move |n| TrialSpec {
                    id: format!("{}_{id}_{n:03}", task.name()),
                    task,
                    surgeon: protocol::surgeon(seed, id),
                    seed,
                    start_ns: 0,
                })
            })
        })
        .collect();
    specs
        .par_iter()
        .filter_map(|spec| {
            // The statistics are of motion and labels: the endoscope frames are not needed.
            let mut r = trial_record(&simulate_kinematics(spec))?;
            r.surgeon = format!("{}/{}", spec.seed, r.surgeon);
            Some(r)
        })
        .collect()
}

/// Linear-interpolation quantile (numpy's default, Hyndman & Fan type 7) of sorted values.
fn quantile_sorted(v: &[f64], q: f64) -> f64 {
    let h = (v.len() - 1) as f64 * q;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(v.len() - 1);
    v[lo] + (h - lo as f64) * (v[hi] - v[lo])
}

fn sorted(values: &[f64]) -> Vec<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v
}

pub fn quartiles(values: &[f64]) -> Option<Quartiles> {
    if values.is_empty() {
        return None;
    }
    let v = sorted(values);
    Some(Quartiles {
        n: v.len(),
        median: quantile_sorted(&v, 0.5),
        q25: quantile_sorted(&v, 0.25),
        q75: quantile_sorted(&v, 0.75),
    })
}

fn spread(values: &[f64]) -> Spread {
    let v = sorted(values);
    if v.is_empty() {
        return Spread {
            n: 0,
            min: f64::NAN,
            median: f64::NAN,
            max: f64::NAN,
        };
    }
    Spread {
        n: v.len(),
        min: v[0],
        median: quantile_sorted(&v, 0.5),
        max: v[v.len() - 1],
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Variance components of per-trial values `(level, surgeon, x)` (a nested, unweighted ANOVA): m_s the mean of
/// surgeon s's trials, M_L the mean of level L's surgeon means, G the mean of the M_L;
/// between_level = Σ_L (M_L − G)² / (n_levels − 1), between_surgeon_within_level = Σ_s (m_s − M_L(s))² /
/// (n_surgeons − n_levels), within_surgeon = Σ_t (x_t − m_s(t))² / (n_trials − n_surgeons).
pub fn components(trials: &[(String, String, f64)]) -> Components {
    let mut by_surgeon: BTreeMap<(&str, &str), Vec<f64>> = BTreeMap::new();
    for (level, surgeon, x) in trials {
        by_surgeon
            .entry((level.as_str(), surgeon.as_str()))
            .or_default()
            .push(*x);
    }
    let m_s: BTreeMap<(&str, &str), f64> = by_surgeon.iter().map(|(k, v)| (*k, mean(v))).collect();
    let mut per_level: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    for ((l, _), m) in &m_s {
        per_level.entry(l).or_default().push(*m);
    }
    let m_l: BTreeMap<&str, f64> = per_level.iter().map(|(l, v)| (*l, mean(v))).collect();
    let g = mean(&m_l.values().copied().collect::<Vec<_>>());
    let dof = |a: usize, b: usize| a.saturating_sub(b).max(1) as f64;
    let between_level = m_l.values().map(|m| (m - g).powi(2)).sum::<f64>() / dof(m_l.len(), 1);
    let between_surgeon = m_s
        .iter()
        .map(|((l, _), m)| (m - m_l[l]).powi(2))
        .sum::<f64>()
        / dof(m_s.len(), m_l.len());
    let within = by_surgeon
        .iter()
        .map(|(k, v)| v.iter().map(|x| (x - m_s[k]).powi(2)).sum::<f64>())
        .sum::<f64>()
        / dof(trials.len(), m_s.len());
    Components {
        level_means: m_l.iter().map(|(l, m)| (l.to_string(), *m)).collect(),
        surgeons: m_s.len(),
        between_level,
        between_surgeon_within_level: between_surgeon,
        within_surgeon: within,
        ratio: (between_level > 0.0).then(|| between_surgeon / between_level),
    }
}

fn level_code(s: Skill) -> &'static str {
    match s {
        Skill::Expert => "E",
        Skill::Intermediate => "I",
        Skill::Novice => "N",
    }
}

/// Per-trial values, keyed as in [`TaskStats::per_level`].
fn trial_values(t: &TrialRecord) -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    out.insert("recording_s".into(), t.rows as f64 / RATE);
    out.insert("segments".into(), t.segments.len() as f64);
    let (Some(first), Some(last)) = (
        t.segments.iter().map(|s| s.0).min(),
        t.segments.iter().map(|s| s.1).max(),
    ) else {
        return out;
    };
    let labelled = (last - first) as f64 / RATE;
    out.insert("labelled_s".into(), labelled);
    out.insert("log_labelled_s".into(), labelled.ln());
    let hi = last.min(t.rows);
    for ((name, _, _), (pos, jaw)) in TOOLS.iter().zip(&t.tools) {
        let speeds: Vec<f64> = (first + 1..hi)
            .map(|k| (pos[k] - pos[k - 1]).norm() * RATE)
            .collect();
        if speeds.is_empty() {
            continue;
        }
        out.insert(format!("speed_{name}"), mean(&speeds) * 1e3);
        let still = speeds.iter().filter(|&&s| s < STILL_M_S).count();
        out.insert(format!("still_{name}"), still as f64 / speeds.len() as f64);
        let j = sorted(&jaw[first..hi]);
        out.insert(format!("jaw_mean_{name}"), mean(&j));
        out.insert(format!("jaw_p05_{name}"), quantile_sorted(&j, 0.05));
        out.insert(format!("jaw_p95_{name}"), quantile_sorted(&j, 0.95));
    }
    out
}

const PER_LEVEL_KEYS: [&str; 13] = [
    "recording_s",
    "labelled_s",
    "segments",
    "speed_PSM1",
    "still_PSM1",
    "jaw_mean_PSM1",
    "jaw_p05_PSM1",
    "jaw_p95_PSM1",
    "speed_PSM2",
    "still_PSM2",
    "jaw_mean_PSM2",
    "jaw_p05_PSM2",
    "jaw_p95_PSM2",
];

/// The statistics of `trials` of `task` (the same as `calibrate_sim.py` prints for the real release).
pub fn task_stats(task: Task, trials: &[TrialRecord]) -> TaskStats {
    let levels = ["E", "I", "N"];
    let values: Vec<BTreeMap<String, f64>> = trials.iter().map(trial_values).collect();
    let level_of = |t: &TrialRecord| level_code(t.level);
    let mut trials_per_level = BTreeMap::new();
    let mut surgeons_per_level = BTreeMap::new();
    for l in levels {
        let of: Vec<&TrialRecord> = trials.iter().filter(|t| level_of(t) == l).collect();
        trials_per_level.insert(l.to_string(), of.len());
        let mut who: Vec<&str> = of.iter().map(|t| t.surgeon.as_str()).collect();
        who.sort_unstable();
        who.dedup();
        surgeons_per_level.insert(l.to_string(), who.len());
    }
    let mut gesture_duration_s: BTreeMap<String, BTreeMap<String, Option<Quartiles>>> =
        BTreeMap::new();
    let mut durations: BTreeMap<(&str, &str), Vec<f64>> = BTreeMap::new();
    for t in trials {
        for (a, b, g) in &t.segments {
            durations
                .entry((g.as_str(), level_of(t)))
                .or_default()
                .push((b - a) as f64 / RATE);
        }
    }
    for (g, _) in durations.keys() {
        let per: BTreeMap<String, Option<Quartiles>> = levels
            .iter()
            .map(|l| {
                (
                    l.to_string(),
                    durations.get(&(*g, *l)).and_then(|v| quartiles(v)),
                )
            })
            .collect();
        gesture_duration_s.insert(g.to_string(), per);
    }
    let per_level = PER_LEVEL_KEYS
        .iter()
        .map(|key| {
            let per = levels
                .iter()
                .map(|l| {
                    let v: Vec<f64> = trials
                        .iter()
                        .zip(&values)
                        .filter(|(t, _)| level_of(t) == *l)
                        .filter_map(|(_, v)| v.get(*key).copied())
                        .collect();
                    (l.to_string(), quartiles(&v))
                })
                .collect();
            (key.to_string(), per)
        })
        .collect();
    let variance = ["log_labelled_s", "speed_PSM1", "speed_PSM2"]
        .iter()
        .map(|key| {
            let rows: Vec<(String, String, f64)> = trials
                .iter()
                .zip(&values)
                .filter_map(|(t, v)| {
                    Some((level_of(t).to_string(), t.surgeon.clone(), *v.get(*key)?))
                })
                .collect();
            (key.to_string(), components(&rows))
        })
        .collect();
    let first: Vec<f64> = trials
        .iter()
        .filter_map(|t| t.segments.iter().map(|s| s.0 + 1).min())
        .map(|f| f as f64)
        .collect();
    let tail: Vec<f64> = trials
        .iter()
        .filter_map(|t| {
            let last = t.segments.iter().map(|s| s.1).max()?;
            Some(t.rows as f64 - last as f64)
        })
        .collect();
    let gaps: Vec<f64> = trials.iter().map(|t| max_gap(t) as f64).collect();
    let labelling = Labelling {
        first_labelled_frame: spread(&first),
        tail_frames: spread(&tail),
        max_gap_frames: spread(&gaps),
        trials_with_gap_over_30_frames: gaps.iter().filter(|&&g| g > 30.0).count(),
    };
    TaskStats {
        trials: trials.len(),
        skipped: Vec::new(),
        trials_per_level,
        surgeons_per_level,
        gesture_duration_s,
        per_level,
        variance,
        labelling,
        sequence: sequence(task, trials),
    }
}

fn max_gap(t: &TrialRecord) -> usize {
    let mut s: Vec<&(usize, usize, String)> = t.segments.iter().collect();
    s.sort_by_key(|x| x.0);
    s.windows(2)
        .map(|w| w[1].0.saturating_sub(w[0].1))
        .max()
        .unwrap_or(0)
}

fn sequence(task: Task, trials: &[TrialRecord]) -> Sequence {
    let labels: Vec<Vec<&str>> = trials
        .iter()
        .map(|t| t.segments.iter().map(|s| s.2.as_str()).collect())
        .collect();
    let n = labels.len().max(1) as f64;
    let frac = |f: &dyn Fn(&[&str]) -> bool| labels.iter().filter(|l| f(l)).count() as f64 / n;
    let per = |g: &str| {
        labels
            .iter()
            .map(|l| l.iter().filter(|x| **x == g).count())
            .sum::<usize>() as f64
            / n
    };
    let mut facts = BTreeMap::new();
    facts.insert(
        "ends_G6_G11".into(),
        frac(&|l| l.len() >= 2 && l[l.len() - 2..] == ["G6", "G11"]),
    );
    facts.insert("ends_G11".into(), frac(&|l| l.last() == Some(&"G11")));
    facts.insert("starts_G1".into(), frac(&|l| l.first() == Some(&"G1")));
    if task == Task::KnotTying {
        facts.insert("G13_per_trial".into(), per("G13"));
        facts.insert("G15_per_trial".into(), per("G15"));
    } else {
        facts.insert("trials_with_G9".into(), frac(&|l| l.contains(&"G9")));
        facts.insert("G8_per_trial".into(), per("G8"));
        facts.insert("G4_per_trial".into(), per("G4"));
    }
    let counts: Vec<f64> = labels.iter().map(|l| l.len() as f64).collect();
    Sequence {
        segments_per_trial: spread(&counts),
        facts,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_as_numpy_does() {
        // numpy.quantile([1, 2, 3, 4], [0.25, 0.5, 0.75]) = [1.75, 2.5, 3.25].
        let q = quartiles(&[4.0, 1.0, 3.0, 2.0]).expect("non-empty");
        assert_eq!((q.q25, q.median, q.q75), (1.75, 2.5, 3.25));
        assert!(quartiles(&[]).is_none());
    }

    #[test]
    fn components_of_a_known_design() {
        // Two levels, two surgeons each, two trials each.
        let rows: Vec<(String, String, f64)> = [
            ("E", "a", 1.0),
            ("E", "a", 3.0),
            ("E", "b", 5.0),
            ("E", "b", 7.0),
            ("N", "c", 11.0),
            ("N", "c", 13.0),
            ("N", "d", 15.0),
            ("N", "d", 17.0),
        ]
        .iter()
        .map(|(l, s, x)| (l.to_string(), s.to_string(), *x))
        .collect();
        let c = components(&rows);
        // m_s = 2, 6, 12, 16; M_E = 4, M_N = 14, G = 9.
        assert_eq!(c.between_level, 50.0); // (25 + 25) / 1
        assert_eq!(c.between_surgeon_within_level, 8.0); // (4 + 4 + 4 + 4) / 2
        assert_eq!(c.within_surgeon, 2.0); // 8 · 1 / 4
        assert_eq!(c.ratio, Some(8.0 / 50.0));
        assert_eq!(c.surgeons, 4);
    }
}
