//! Channels derived from others when a recording lacks them: linear velocity from positions.
//!
//! The models' segmentation features need each PSM's linear velocity (METHODS.md: position, linear velocity and
//! jaw of both arms). For a recording with poses (`measured_cp`) but no `measured_cv`, the feature extraction
//! ([`crate::pipeline::features::extract`]) takes the velocity from [`derived_linear_velocity`] and names its
//! columns `<pose topic>/derived twist.linear.{x,y,z}`; the recording itself is loaded as it is.
//! [`derive_missing_velocities`] adds such streams to a session (topic `<pose topic's folder>/derived/measured_cv`,
//! schema [`DERIVED_SCHEMA`]) for tools that want them as channels.
//!
//! The velocity is a central difference over a window of ±k samples, `v_i = (p_{i+k} − p_{i−k}) / (t_{i+k} −
//! t_{i−k})`, one-sided (`i` and `i ± k` clipped to the stream) at the ends. That is the mean of the 2k one-step
//! differences, a moving-average smoother of the finite difference; k is chosen so that the half window is about
//! [`HALF_WINDOW_S`] (k = 1 at 30 Hz, 2 at 100 Hz, 4 at 200 Hz): enough to damp the quantisation noise of
//! positions, short against the 0.5–2 s of a gesture. Times are the stream's own (irregular sampling is fine).

use super::{Arm, Group, Session, Stream, groups::find_groups};

/// Schema name of derived velocity streams.
pub const DERIVED_SCHEMA: &str = "surgemark/derived/LinearVelocityFromPosition";
/// The half window of the central difference, in seconds.
pub const HALF_WINDOW_S: f64 = 0.02;

/// The half window k (samples) for a stream with these times: `HALF_WINDOW_S` over the median period, at least 1.
pub fn half_window(ts: &[i64]) -> usize {
    if ts.len() < 3 {
        return 1;
    }
    let mut d: Vec<i64> = ts.windows(2).map(|w| w[1] - w[0]).collect();
    let mid = d.len() / 2;
    let median = *d.select_nth_unstable(mid).1;
    if median <= 0 {
        return 1;
    }
    ((HALF_WINDOW_S * 1e9 / median as f64).round() as usize).max(1)
}

/// d`x`/dt (units of `x` per second) by central differences over ±`k` samples (see the module docs). NaN where
/// the two ends are at the same time.
pub fn central_difference(ts: &[i64], x: &[f64], k: usize) -> Vec<f64> {
    let n = ts.len().min(x.len());
    let k = k.max(1);
    (0..n)
        .map(|i| {
            let a = i.saturating_sub(k);
            let b = (i + k).min(n.saturating_sub(1));
            let dt = (ts[b] - ts[a]) as f64 * 1e-9;
            if dt > 0.0 {
                (x[b] - x[a]) / dt
            } else {
                f64::NAN
            }
        })
        .collect()
}

/// A linear velocity derived from an arm's positions: on the clock of the position stream `stream`.
#[derive(Debug, Clone, PartialEq)]
pub struct DerivedVelocity {
    /// Index of the position stream in the session.
    pub stream: usize,
    /// The half window, samples.
    pub k: usize,
    /// vx, vy, vz (units of the positions per second).
    pub columns: [Vec<f64>; 3],
}

/// The linear velocity of `arm` derived from its position group, when the session has positions (three
/// channels of one stream with at least two messages) and no linear velocity of its own.
pub fn derived_linear_velocity(session: &Session, arm: Arm) -> Option<DerivedVelocity> {
    if session.group(arm, Group::LinearVelocity).is_some() {
        return None;
    }
    let pos = session.group(arm, Group::Position)?;
    if pos.channels.len() != 3
        || pos
            .channels
            .iter()
            .any(|c| c.stream != pos.channels[0].stream)
    {
        return None;
    }
    let si = pos.channels[0].stream;
    let src = &session.streams[si];
    if src.len() < 2 {
        return None;
    }
    let k = half_window(&src.timestamps);
    let col = |i: usize| {
        central_difference(
            &src.timestamps,
            &src.channels[pos.channels[i].channel].values,
            k,
        )
    };
    Some(DerivedVelocity {
        stream: si,
        k,
        columns: [col(0), col(1), col(2)],
    })
}

/// Add a derived linear-velocity stream for every arm that has a position group but no linear velocity, and
/// refresh the session's groups. Returns one warning per derived stream.
pub fn derive_missing_velocities(session: &mut Session) -> Vec<String> {
    let mut warnings = Vec::new();
    let mut added = Vec::new();
    for arm in Arm::ALL {
        let Some(d) = derived_linear_velocity(session, arm) else {
            continue;
        };
        let src = &session.streams[d.stream];
        let folder = src.topic.rsplit_once('/').map_or("", |(f, _)| f);
        let mut s = Stream::new(format!("{folder}/derived/measured_cv"), DERIVED_SCHEMA);
        s.timestamps = src.timestamps.clone();
        for (axis, values) in ["x", "y", "z"].iter().zip(d.columns) {
            s.channels.push(super::Channel {
                name: format!("twist.linear.{axis}"),
                values,
            });
        }
        warnings.push(format!(
            "{arm}: no linear velocity in the recording; it was derived from {} positions (central differences \
             over ±{} samples, {:.0} ms) as {}",
            src.topic,
            d.k,
            d.k as f64 * src.rate_hz().recip() * 1e3,
            s.topic
        ));
        added.push(s);
    }
    if !added.is_empty() {
        session.streams.extend(added);
        session.groups = find_groups(&session.streams);
    }
    warnings
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn central_differences_are_exact_for_linear_and_quadratic_motion() {
        // 100 Hz, x = 2 t + 1: velocity 2 everywhere, ends included.
        let ts: Vec<i64> = (0..50).map(|i| i * 10_000_000).collect();
        let x: Vec<f64> = ts.iter().map(|&t| 2.0 * t as f64 * 1e-9 + 1.0).collect();
        assert_eq!(half_window(&ts), 2);
        for v in central_difference(&ts, &x, 2) {
            assert!((v - 2.0).abs() < 1e-9, "{v}");
        }
        // x = t²: a central difference is exact inside (v = 2 t), one-sided at the ends.
        let q: Vec<f64> = ts.iter().map(|&t| (t as f64 * 1e-9).powi(2)).collect();
        let v = central_difference(&ts, &q, 2);
        for i in 2..48 {
            assert!((v[i] - 2.0 * ts[i] as f64 * 1e-9).abs() < 1e-9);
        }
        // Repeated times give NaN, not infinity.
        assert!(central_difference(&[5, 5], &[0.0, 1.0], 1)[0].is_nan());
        assert_eq!(half_window(&[0, 33_333_333, 66_666_667, 100_000_000]), 1);
        assert_eq!(
            half_window(&(0..9).map(|i| i * 5_000_000).collect::<Vec<_>>()),
            4
        );
    }

    #[test]
    fn a_session_with_poses_but_no_twist_gets_a_derived_velocity_group() {
        let mut cp = Stream::new("/PSM1/measured_cp", "geometry_msgs/msg/PoseStamped");
        cp.timestamps = (0..10).map(|i| i * 10_000_000).collect();
        for (a, slope) in [("x", 1.0), ("y", -2.0), ("z", 0.0)] {
            cp.channels.push(super::super::Channel {
                name: format!("pose.position.{a}"),
                values: cp
                    .timestamps
                    .iter()
                    .map(|&t| slope * t as f64 * 1e-9)
                    .collect(),
            });
        }
        let mut s = Session {
            streams: vec![cp],
            ..Session::default()
        };
        s.groups = find_groups(&s.streams);
        let w = derive_missing_velocities(&mut s);
        assert_eq!(w.len(), 1);
        assert!(w[0].starts_with("PSM1: no linear velocity"), "{}", w[0]);
        let g = s
            .group(Arm::PSM1, Group::LinearVelocity)
            .expect("derived group");
        let (stream, ch) = s.channel(g.channels[1]);
        assert_eq!(stream.topic, "/PSM1/derived/measured_cv");
        assert_eq!(stream.schema, DERIVED_SCHEMA);
        assert!(ch.values.iter().all(|v| (v + 2.0).abs() < 1e-9));
        // Once there is a velocity, nothing more is derived.
        assert!(derive_missing_velocities(&mut s).is_empty());
    }
}
