//! Turning sessions into frame matrices for the models: channel selection by semantic group,
//! standardisation fitted on a training fold, downsampling by block means.

use crate::core::linalg::Matrix;
use crate::session::{Arm, Group, Session};
use serde::{Deserialize, Serialize};

/// Problems turning a session into frames; each names the session and what is missing.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FeatureError {
    #[error(
        "session {session}: no {arm} {group} channels found (the features need them; choose other features, check the recording's topics, or name them in a channel map: docs/datasets.md)"
    )]
    MissingGroup {
        session: String,
        arm: Arm,
        group: &'static str,
    },
    #[error("session {session}: {arm} {group} has {got} channels, expected {expected}")]
    GroupWidth {
        session: String,
        arm: Arm,
        group: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("session {session}: stream {topic} has no samples")]
    Empty { session: String, topic: String },
    #[error(
        "session {session}: {channel} has no finite sample (every value NaN or infinite); leave the trial out or choose other features"
    )]
    NoFiniteSample { session: String, channel: String },
}

/// A feature set as (arm, group) pairs in column order.
pub type GroupList = Vec<(Arm, Group)>;

/// METHODS.md's best segmentation features: tool-tip position, linear velocity and gripper angle of
/// both patient-side arms (14 values).
pub fn segmentation_groups() -> GroupList {
    let mut g = Vec::new();
    for arm in [Arm::PSM1, Arm::PSM2] {
        g.push((arm, Group::Position));
        g.push((arm, Group::LinearVelocity));
        g.push((arm, Group::Jaw));
    }
    g
}

/// Parse a list of channel groups, `"PSM1 position, PSM2 position, PSM1 jaw, PSM2 jaw"`: comma-separated,
/// each an arm (`PSM1`…`PSM3`, `MTML`, `MTMR`, `ECM`) and a group name (`position`, `orientation`,
/// `linear velocity`, `angular velocity`, `jaw`, `force`, `torque`, `joint position`; `_` or `-` may
/// stand for the space), case-insensitive. The error names the item and what is wrong with it.
pub fn parse_groups(s: &str) -> Result<GroupList, String> {
    let mut out = Vec::new();
    for (k, item) in s.split(',').enumerate() {
        let item = item.trim();
        let Some((arm, group)) = item.split_once(char::is_whitespace) else {
            return Err(format!(
                "feature {} {item:?}: expected an arm and a group, e.g. \"PSM1 position\"",
                k + 1
            ));
        };
        let arm = Arm::parse(arm.trim()).ok_or_else(|| {
            format!(
                "feature {} {item:?}: unknown arm {arm:?} (PSM1, PSM2, PSM3, MTML, MTMR, ECM)",
                k + 1
            )
        })?;
        let norm = group.trim().to_ascii_lowercase().replace(['_', '-'], " ");
        let norm = norm.split_whitespace().collect::<Vec<_>>().join(" ");
        let group = Group::ALL
            .into_iter()
            .find(|g| g.name() == norm)
            .ok_or_else(|| {
                let names: Vec<&str> = Group::ALL.iter().map(|g| g.name()).collect();
                format!(
                    "feature {} {item:?}: unknown group {:?} ({})",
                    k + 1,
                    group.trim(),
                    names.join(", ")
                )
            })?;
        if out.contains(&(arm, group)) {
            return Err(format!("feature {} {item:?} is listed twice", k + 1));
        }
        out.push((arm, group));
    }
    Ok(out)
}

/// The default spatial features of the surgeme GMR: both PSM tool-tip positions and gripper angles.
pub fn gmr_groups() -> GroupList {
    vec![
        (Arm::PSM1, Group::Position),
        (Arm::PSM2, Group::Position),
        (Arm::PSM1, Group::Jaw),
        (Arm::PSM2, Group::Jaw),
    ]
}

/// Frames of a session: one time base and one row of features per sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Frames {
    pub times_ns: Vec<i64>,
    pub data: Matrix,
    /// Full channel names, one per column.
    pub names: Vec<String>,
    pub rate_hz: f64,
}

impl Frames {
    /// The frames with `start_ns <= t < end_ns` (a segment's frames, as `GenTrial` counts them);
    /// the rate is kept.
    pub fn between(&self, start_ns: i64, end_ns: i64) -> Frames {
        let a = self.times_ns.partition_point(|&t| t < start_ns);
        let b = self.times_ns.partition_point(|&t| t < end_ns).max(a);
        Frames {
            times_ns: self.times_ns[a..b].to_vec(),
            data: self.data.row_range(a..b),
            names: self.names.clone(),
            rate_hz: self.rate_hz,
        }
    }
}

/// Expected channel count of a group, when it has a fixed one.
fn group_width(group: Group) -> Option<usize> {
    match group {
        Group::Position | Group::LinearVelocity | Group::AngularVelocity => Some(3),
        Group::Force | Group::Torque => Some(3),
        Group::Jaw => Some(1),
        Group::Orientation | Group::JointPosition => None,
    }
}

/// The first feature column of `(arm, group)` in the frames [`extract`] makes of `groups`, when
/// every group before it has a fixed width; `None` when it is not in `groups`.
pub fn group_column(groups: &[(Arm, Group)], arm: Arm, group: Group) -> Option<usize> {
    let mut col = 0;
    for &(a, g) in groups {
        if (a, g) == (arm, group) {
            return Some(col);
        }
        col += group_width(g)?;
    }
    None
}

/// The feature columns of `groups` on the clock of the first group's stream.
pub fn extract(session: &Session, groups: &[(Arm, Group)]) -> Result<Frames, FeatureError> {
    let sid = || session.meta.id.clone();
    // Columns as (stream index, channel index, full name).
    let mut refs: Vec<(usize, usize, String)> = Vec::new();
    // Columns computed here rather than read (a linear velocity derived from positions), by column index.
    let mut derived: Vec<Option<Vec<f64>>> = Vec::new();
    for &(arm, group) in groups {
        if group == Group::LinearVelocity
            && session.group(arm, group).is_none()
            && let Some(d) = crate::session::derive::derived_linear_velocity(session, arm)
        {
            // A recording with poses but no `measured_cv`: central differences of the positions, named as
            // derived (`session::derive`).
            let stream = &session.streams[d.stream];
            for (axis, values) in ["x", "y", "z"].into_iter().zip(d.columns) {
                refs.push((
                    d.stream,
                    usize::MAX,
                    format!("{}/derived twist.linear.{axis}", stream.topic),
                ));
                derived.resize(refs.len() - 1, None);
                derived.push(Some(values));
            }
            continue;
        }
        let g = session
            .group(arm, group)
            .ok_or_else(|| FeatureError::MissingGroup {
                session: sid(),
                arm,
                group: group.name(),
            })?;
        if let Some(w) = group_width(group)
            && g.channels.len() != w
        {
            return Err(FeatureError::GroupWidth {
                session: sid(),
                arm,
                group: group.name(),
                expected: w,
                got: g.channels.len(),
            });
        }
        for &r in &g.channels {
            let (stream, ch) = session.channel(r);
            if stream.is_empty() {
                return Err(FeatureError::Empty {
                    session: sid(),
                    topic: stream.topic.clone(),
                });
            }
            refs.push((r.stream, r.channel, stream.full_name(ch)));
        }
    }
    let Some(&(ref_stream, _, _)) = refs.first() else {
        return Ok(Frames {
            times_ns: Vec::new(),
            data: Matrix::zeros(0, 0),
            names: Vec::new(),
            rate_hz: 0.0,
        });
    };
    // The time base is the first stream's clock; channels of streams on another clock (separate
    // dVRK topics) are linearly interpolated onto it (`session::resample::interpolate`). Frames
    // before every stream has started or after one has ended are cut.
    let ts_all = &session.streams[ref_stream].timestamps;
    let mut lo = ts_all[0];
    let mut hi = ts_all[ts_all.len() - 1];
    for (si, _, _) in &refs {
        let t = &session.streams[*si].timestamps;
        lo = lo.max(t[0]);
        hi = hi.min(t[t.len() - 1]);
    }
    let a = ts_all.partition_point(|&t| t < lo);
    let b = ts_all.partition_point(|&t| t <= hi);
    let ts: &[i64] = &ts_all[a..b.max(a)];
    let n = ts.len();
    let d = refs.len();
    let mut data = vec![0.0; n * d];
    for (j, (si, ci, name)) in refs.iter().enumerate() {
        let stream = &session.streams[*si];
        let values: &[f64] = match derived.get(j) {
            Some(Some(v)) => v,
            _ => &stream.channels[*ci].values,
        };
        let column: std::borrow::Cow<'_, [f64]> =
            if *si == ref_stream || stream.timestamps.as_slice() == ts_all.as_slice() {
                std::borrow::Cow::Borrowed(&values[a..b.max(a)])
            } else {
                std::borrow::Cow::Owned(crate::session::resample::interpolate(
                    &stream.timestamps,
                    values,
                    ts,
                    None,
                ))
            };
        // A documented fallback for real recordings (a dropped message, a field a message lacked,
        // a glitch written as NaN or ±∞): non-finite samples are filled linearly between the
        // column's nearest finite samples and held at the ends, as the segmenters do
        // (`segmentation::finite_features`); `session::dataset::load_dataset` counts them in a note. A
        // column with no finite sample at all is an error naming the session and channel.
        let column = fill_non_finite(&column).ok_or_else(|| FeatureError::NoFiniteSample {
            session: sid(),
            channel: name.clone(),
        })?;
        for (i, &v) in column.iter().enumerate() {
            data[i * d + j] = v;
        }
    }
    let cols: Vec<String> = refs.into_iter().map(|(_, _, n)| n).collect();
    let rate_hz = if n > 1 && ts[n - 1] > ts[0] {
        (n - 1) as f64 / ((ts[n - 1] - ts[0]) as f64 * 1e-9)
    } else {
        0.0
    };
    Ok(Frames {
        times_ns: ts.to_vec(),
        data: Matrix::new(n, d, data).expect("n × d values"),
        names: cols,
        rate_hz,
    })
}

/// `values` with every non-finite sample replaced by linear interpolation between its nearest finite
/// neighbours (the first / last finite value before the first / after the last one); borrowed when
/// every sample is finite, `None` when none is (an empty column is returned as it is).
pub fn fill_non_finite(values: &[f64]) -> Option<std::borrow::Cow<'_, [f64]>> {
    use std::borrow::Cow;
    if values.iter().all(|v| v.is_finite()) {
        return Some(Cow::Borrowed(values));
    }
    let finite: Vec<usize> = (0..values.len())
        .filter(|&i| values[i].is_finite())
        .collect();
    let (&first, &last) = (finite.first()?, finite.last()?);
    let mut out = values.to_vec();
    for v in &mut out[..first] {
        *v = values[first];
    }
    for v in &mut out[last + 1..] {
        *v = values[last];
    }
    for w in finite.windows(2) {
        let (a, b) = (w[0], w[1]);
        let (va, vb) = (values[a], values[b]);
        for (i, v) in out.iter_mut().enumerate().take(b).skip(a + 1) {
            *v = va + (vb - va) * (i - a) as f64 / (b - a) as f64;
        }
    }
    Some(Cow::Owned(out))
}

/// Per-column z-scoring `(x − mean) / std`, fitted on training data only and applied to any data
/// (METHODS.md: "standardised on the training fold"). A constant column gets std 1, so it maps
/// to 0 instead of NaN.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Standardiser {
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

impl Standardiser {
    /// Fit on the rows of several matrices (all with the same number of columns).
    pub fn fit<'a>(parts: impl IntoIterator<Item = &'a Matrix>) -> Standardiser {
        let mut n = 0usize;
        let mut sum: Vec<f64> = Vec::new();
        let mut sq: Vec<f64> = Vec::new();
        let parts: Vec<&Matrix> = parts.into_iter().collect();
        // Two passes (mean, then centred squares) for accuracy on positions with large offsets.
        for m in &parts {
            if sum.is_empty() {
                sum = vec![0.0; m.cols()];
                sq = vec![0.0; m.cols()];
            }
            for r in m.iter_rows() {
                for (s, v) in sum.iter_mut().zip(r) {
                    *s += v;
                }
                n += 1;
            }
        }
        let mean: Vec<f64> = sum.iter().map(|s| s / n.max(1) as f64).collect();
        for m in &parts {
            for r in m.iter_rows() {
                for ((q, v), mu) in sq.iter_mut().zip(r).zip(&mean) {
                    *q += (v - mu) * (v - mu);
                }
            }
        }
        let std = sq
            .iter()
            .map(|q| {
                let s = (q / n.max(1) as f64).sqrt();
                if s.is_finite() && s > 1e-12 { s } else { 1.0 }
            })
            .collect();
        Standardiser { mean, std }
    }

    pub fn dims(&self) -> usize {
        self.mean.len()
    }

    pub fn transform_row(&self, row: &mut [f64]) {
        for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
            *v = (*v - m) / s;
        }
    }

    pub fn transform(&self, x: &Matrix) -> Matrix {
        let mut out = x.clone();
        for i in 0..out.rows() {
            self.transform_row(out.row_mut(i));
        }
        out
    }

    /// Undo the scaling of one row.
    pub fn inverse_row(&self, row: &mut [f64]) {
        for ((v, m), s) in row.iter_mut().zip(&self.mean).zip(&self.std) {
            *v = *v * s + m;
        }
    }
}

/// Block means of `factor` consecutive rows (the last block may be shorter). Downsampling a 30 Hz
/// trial to 10 Hz (factor 3) averages out sensor noise instead of aliasing it.
pub fn downsample_rows(x: &Matrix, factor: usize) -> Matrix {
    let factor = factor.max(1);
    if factor == 1 {
        return x.clone();
    }
    let n = x.rows().div_ceil(factor);
    let d = x.cols();
    let mut out = Matrix::zeros(n, d);
    for b in 0..n {
        let lo = b * factor;
        let hi = (lo + factor).min(x.rows());
        let row = out.row_mut(b);
        for i in lo..hi {
            for (o, v) in row.iter_mut().zip(x.row(i)) {
                *o += v;
            }
        }
        let w = (hi - lo) as f64;
        row.iter_mut().for_each(|o| *o /= w);
    }
    out
}

/// Labels of the downsampled frames: the most frequent label of each block (ties to the block's
/// middle frame); a block is unlabelled only if all its frames are.
pub fn downsample_labels(labels: &[Option<usize>], factor: usize) -> Vec<Option<usize>> {
    let factor = factor.max(1);
    labels
        .chunks(factor)
        .map(|block| {
            let mid = block[block.len() / 2];
            let mut best = mid;
            let mut best_count = 0;
            for cand in block.iter().flatten() {
                let c = block.iter().filter(|l| **l == Some(*cand)).count();
                if c > best_count || (c == best_count && Some(*cand) == mid) {
                    best = Some(*cand);
                    best_count = c;
                }
            }
            best
        })
        .collect()
}

/// Repeat each downsampled label `factor` times, cut to `n` frames.
pub fn upsample_labels<L: Copy>(labels: &[L], factor: usize, n: usize) -> Vec<L> {
    let factor = factor.max(1);
    let mut out: Vec<L> = labels
        .iter()
        .flat_map(|l| std::iter::repeat_n(*l, factor))
        .take(n)
        .collect();
    if let Some(&last) = labels.last() {
        out.resize(n, last);
    }
    out
}

#[cfg(test)]
mod tests {
    #[test]
    fn poses_without_twists_give_derived_velocity_columns() {
        use crate::session::{Channel, Stream, groups::find_groups};
        // PSM1 at 100 Hz moving 0.5 m/s along x and -0.25 m/s along z, and a jaw; no measured_cv.
        let ts: Vec<i64> = (0..40).map(|i| i * 10_000_000).collect();
        let mut cp = Stream::new("/PSM1/measured_cp", "geometry_msgs/PoseStamped");
        cp.timestamps = ts.clone();
        for (a, v) in [("x", 0.5), ("y", 0.0), ("z", -0.25)] {
            cp.channels.push(Channel {
                name: format!("pose.position.{a}"),
                values: ts.iter().map(|&t| v * t as f64 * 1e-9).collect(),
            });
        }
        let mut jaw = Stream::new("/PSM1/jaw/measured_js", "sensor_msgs/JointState");
        jaw.timestamps = ts.clone();
        jaw.channels.push(Channel {
            name: "position jaw".into(),
            values: vec![0.3; 40],
        });
        let mut s = Session {
            streams: vec![cp, jaw],
            ..Session::default()
        };
        s.groups = find_groups(&s.streams);
        let groups = [
            (Arm::PSM1, Group::Position),
            (Arm::PSM1, Group::LinearVelocity),
            (Arm::PSM1, Group::Jaw),
        ];
        let f = super::extract(&s, &groups).expect("derived velocity");
        assert_eq!(f.names[3], "/PSM1/measured_cp/derived twist.linear.x");
        assert_eq!(f.names[6], "/PSM1/jaw/measured_js/position jaw");
        for i in 0..40 {
            assert!((f.data.get(i, 3) - 0.5).abs() < 1e-9);
            assert!(f.data.get(i, 4).abs() < 1e-12);
            assert!((f.data.get(i, 5) + 0.25).abs() < 1e-9);
        }
        // No positions either: the missing group is still an error naming it.
        let e = super::extract(&s, &[(Arm::PSM2, Group::LinearVelocity)]).unwrap_err();
        assert!(
            e.to_string().contains("no PSM2 linear velocity channels"),
            "{e}"
        );
    }

    #[test]
    fn feature_lists_parse_and_errors_name_the_item() {
        assert_eq!(
            parse_groups("PSM1 position,PSM2 position,PSM1 jaw,PSM2 jaw").expect("default"),
            gmr_groups()
        );
        assert_eq!(
            parse_groups(" psm2  Linear_Velocity , MTML angular-velocity").expect("parses"),
            vec![
                (Arm::PSM2, Group::LinearVelocity),
                (Arm::MTML, Group::AngularVelocity)
            ]
        );
        let e = parse_groups("PSM1 position, PSM9 position").expect_err("bad arm");
        assert!(
            e.starts_with("feature 2 \"PSM9 position\": unknown arm \"PSM9\""),
            "{e}"
        );
        let e = parse_groups("PSM1 elbow").expect_err("bad group");
        assert!(
            e.contains("unknown group \"elbow\" (position, orientation"),
            "{e}"
        );
        let e = parse_groups("PSM1 jaw,position").expect_err("no arm");
        assert!(
            e.starts_with("feature 2 \"position\": expected an arm and a group"),
            "{e}"
        );
        let e = parse_groups("PSM1 jaw, psm1 JAW").expect_err("twice");
        assert!(e.contains("listed twice"), "{e}");
    }

    use super::*;

    fn m(rows: &[&[f64]]) -> Matrix {
        Matrix::from_rows(rows).expect("rows")
    }

    #[test]
    fn frames_between_keeps_the_frames_of_a_half_open_time_range() {
        let f = Frames {
            times_ns: vec![0, 10, 20, 30, 40],
            data: m(&[&[0.0], &[1.0], &[2.0], &[3.0], &[4.0]]),
            names: vec!["x".into()],
            rate_hz: 100.0,
        };
        let g = f.between(10, 40);
        assert_eq!(g.times_ns, vec![10, 20, 30]);
        assert_eq!(g.data.as_slice(), &[1.0, 2.0, 3.0]);
        assert_eq!((g.names.clone(), g.rate_hz), (f.names.clone(), 100.0));
        assert_eq!(f.between(11, 30).times_ns, vec![20]);
        assert_eq!(f.between(41, 90).data.rows(), 0);
        assert_eq!(f.between(30, 10).times_ns, Vec::<i64>::new());
    }

    #[test]
    fn standardiser_zero_mean_unit_std_and_constant_column() {
        let a = m(&[&[1.0, 5.0], &[3.0, 5.0]]);
        let b = m(&[&[5.0, 5.0]]);
        let s = Standardiser::fit([&a, &b]);
        assert!((s.mean[0] - 3.0).abs() < 1e-12);
        assert!((s.std[0] - (8.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(s.std[1], 1.0);
        let t = s.transform(&a);
        assert!((t.get(0, 0) + 3.0f64.sqrt() / 2.0f64.sqrt()).abs() < 1e-12);
        assert_eq!(t.get(0, 1), 0.0);
        let mut r = t.row(1).to_vec();
        s.inverse_row(&mut r);
        assert!((r[0] - 3.0).abs() < 1e-12 && (r[1] - 5.0).abs() < 1e-12);
    }

    #[test]
    fn downsampling_means_and_majority_labels() {
        let x = m(&[&[0.0], &[3.0], &[6.0], &[9.0], &[1.0]]);
        let d = downsample_rows(&x, 3);
        assert_eq!(d.rows(), 2);
        assert_eq!(d.get(0, 0), 3.0);
        assert_eq!(d.get(1, 0), 5.0);
        let l = [Some(1), Some(2), Some(2), None, None, Some(0), None];
        assert_eq!(downsample_labels(&l, 3), [Some(2), Some(0), None]);
        assert_eq!(upsample_labels(&[1, 2], 3, 7), [1, 1, 1, 2, 2, 2, 2]);
        assert_eq!(upsample_labels(&[1, 2], 3, 4), [1, 1, 1, 2]);
    }
}
