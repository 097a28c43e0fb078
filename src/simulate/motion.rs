//! Continuous-time motion of one tool: a superposition of minimum-jerk submovements, physiological tremor and
//! a gripper/jaw with object contact. Everything is evaluated analytically, so velocities are the exact
//! derivatives of the generated positions (orientation is integrated from the angular velocity).
//!
//! The submovement model follows Flash & Hogan (1985) for the minimum-jerk profile and Flash & Henis (1991) /
//! Meyer et al. (1988) for the superposition of overlapping corrective submovements: a reach is one primary
//! submovement plus, for less skilled operators, corrections that start before the primary has ended.

use nalgebra::{Unit, UnitQuaternion, Vector3};
use std::f64::consts::TAU;

/// Minimum-jerk profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ and its derivative ds/dτ, clamped outside [0, 1].
pub fn min_jerk(tau: f64) -> (f64, f64) {
    if tau <= 0.0 {
        (0.0, 0.0)
    } else if tau >= 1.0 {
        (1.0, 0.0)
    } else {
        let t2 = tau * tau;
        let t3 = t2 * tau;
        let s = t3 * (10.0 - 15.0 * tau + 6.0 * t2);
        let ds = 30.0 * t2 * (1.0 - tau) * (1.0 - tau);
        (s, ds)
    }
}

/// What a submovement does.
#[derive(Debug, Clone, PartialEq)]
pub enum SubKind {
    /// Translation by `delta` (m) and rotation by the world-frame rotation vector `rot` (rad), both with the
    /// same minimum-jerk profile.
    Linear {
        delta: Vector3<f64>,
        rot: Vector3<f64>,
    },
    /// Rigid rotation of the tool about the fixed world axis `axis` through a centre `c` by `angle`
    /// (e.g. driving a curved needle about its own centre). `r0` is the tool tip relative to `c` when the
    /// arc starts; the tip moves by `(R(axis, angle·s) − I)·r0`.
    Arc {
        r0: Vector3<f64>,
        axis: Unit<Vector3<f64>>,
        angle: f64,
    },
}

/// One submovement on `[t0, t0 + dur]` (seconds).
#[derive(Debug, Clone, PartialEq)]
pub struct Sub {
    pub t0: f64,
    pub dur: f64,
    pub kind: SubKind,
}

impl Sub {
    pub fn end(&self) -> f64 {
        self.t0 + self.dur
    }

    /// Normalised time and the minimum-jerk profile at `t`.
    fn profile(&self, t: f64) -> (f64, f64) {
        let (s, ds) = min_jerk((t - self.t0) / self.dur);
        (s, ds / self.dur)
    }

    /// Position offset this submovement contributes at `t`, its velocity and its angular velocity.
    fn eval(&self, t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let (s, sd) = self.profile(t);
        match &self.kind {
            SubKind::Linear { delta, rot } => (delta * s, delta * sd, rot * sd),
            SubKind::Arc { r0, axis, angle } => {
                let r = UnitQuaternion::from_axis_angle(axis, angle * s) * r0;
                let w = axis.into_inner() * (angle * sd);
                (r - r0, w.cross(&r), w)
            }
        }
    }

    /// The offset after the submovement has ended.
    pub fn final_offset(&self) -> Vector3<f64> {
        match &self.kind {
            SubKind::Linear { delta, .. } => *delta,
            SubKind::Arc { r0, axis, angle } => {
                UnitQuaternion::from_axis_angle(axis, *angle) * r0 - r0
            }
        }
    }

    /// The rotation after the submovement has ended.
    pub fn final_rotation(&self) -> UnitQuaternion<f64> {
        match &self.kind {
            SubKind::Linear { rot, .. } => UnitQuaternion::from_scaled_axis(*rot),
            SubKind::Arc { axis, angle, .. } => UnitQuaternion::from_axis_angle(axis, *angle),
        }
    }
}

/// Physiological tremor: a few sinusoids in the 8–12 Hz band per axis with a slow amplitude envelope.
/// x(t) = Σ a_i (1 + m sin(2π f_e t + ψ)) sin(2π f_i t + φ_i) · u_i, differentiated analytically.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Tremor {
    /// (amplitude vector in m, frequency in Hz, phase in rad)
    pub components: Vec<(Vector3<f64>, f64, f64)>,
    pub envelope_hz: f64,
    pub envelope_depth: f64,
    pub envelope_phase: f64,
}

impl Tremor {
    pub fn eval(&self, t: f64) -> (Vector3<f64>, Vector3<f64>) {
        let we = TAU * self.envelope_hz;
        let env = 1.0 + self.envelope_depth * (we * t + self.envelope_phase).sin();
        let denv = self.envelope_depth * we * (we * t + self.envelope_phase).cos();
        let mut p = Vector3::zeros();
        let mut v = Vector3::zeros();
        for (a, f, ph) in &self.components {
            let w = TAU * f;
            let sn = (w * t + ph).sin();
            let cs = (w * t + ph).cos();
            p += a * (env * sn);
            v += a * (denv * sn + env * w * cs);
        }
        (p, v)
    }

    /// The same tremor scaled by `k` (e.g. master → slave through the motion scale).
    pub fn scaled(&self, k: f64) -> Tremor {
        Tremor {
            components: self
                .components
                .iter()
                .map(|(a, f, p)| (a * k, *f, *p))
                .collect(),
            ..self.clone()
        }
    }
}

/// Gripper / jaw: the commanded angle is a sum of minimum-jerk changes; while the jaw holds an object the
/// measured angle cannot close below the object's width, and the squeeze shows as effort.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Jaw {
    pub initial: f64,
    /// (t0, dur, change in rad)
    pub changes: Vec<(f64, f64, f64)>,
    /// (t0, t1, width in rad): intervals during which an object (needle, suture) is in the jaw.
    pub holds: Vec<(f64, f64, f64)>,
    /// Effort per rad of squeeze (N·m / rad).
    pub stiffness: f64,
}

/// One sampled jaw: measured angle, its velocity, effort; and the commanded angle (what the master shows).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JawSample {
    pub angle: f64,
    pub velocity: f64,
    pub effort: f64,
    pub command: f64,
    pub command_velocity: f64,
}

impl Jaw {
    pub fn command(&self, t: f64) -> (f64, f64) {
        let mut a = self.initial;
        let mut v = 0.0;
        for &(t0, dur, d) in &self.changes {
            let (s, ds) = min_jerk((t - t0) / dur);
            a += d * s;
            v += d * ds / dur;
        }
        (a, v)
    }

    pub fn eval(&self, t: f64) -> JawSample {
        let (cmd, vcmd) = self.command(t);
        let width = self
            .holds
            .iter()
            .find(|&&(t0, t1, _)| t0 <= t && t < t1)
            .map(|h| h.2);
        let (angle, velocity, effort) = match width {
            Some(w) if cmd < w => (w, 0.0, self.stiffness * (w - cmd)),
            _ => (cmd, vcmd, 0.0),
        };
        JawSample {
            angle,
            velocity,
            effort,
            command: cmd,
            command_velocity: vcmd,
        }
    }
}

/// The motion of one tool tip.
#[derive(Debug, Clone, PartialEq)]
pub struct ToolMotion {
    pub p0: Vector3<f64>,
    pub q0: UnitQuaternion<f64>,
    pub subs: Vec<Sub>,
    pub jaw: Jaw,
}

/// A tool sampled at given times.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ToolSamples {
    pub position: Vec<Vector3<f64>>,
    pub velocity: Vec<Vector3<f64>>,
    pub orientation: Vec<UnitQuaternion<f64>>,
    pub angular_velocity: Vec<Vector3<f64>>,
    pub jaw: Vec<JawSample>,
}

/// Sub-steps per sample interval when integrating the orientation from the angular velocity.
const ORIENTATION_SUBSTEPS: usize = 8;

impl ToolMotion {
    pub fn new(p0: Vector3<f64>, q0: UnitQuaternion<f64>) -> Self {
        ToolMotion {
            p0,
            q0,
            subs: Vec::new(),
            jaw: Jaw::default(),
        }
    }

    /// Position, velocity and angular velocity at one instant (without the integrated orientation).
    /// Tremor is not part of the planned motion; it is added where the master and slave are sampled.
    pub fn eval(&self, t: f64) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let mut p = self.p0;
        let mut v = Vector3::zeros();
        let mut w = Vector3::zeros();
        for s in &self.subs {
            if t >= s.end() {
                p += s.final_offset();
            } else if t > s.t0 {
                let (dp, dv, dw) = s.eval(t);
                p += dp;
                v += dv;
                w += dw;
            }
        }
        (p, v, w)
    }

    /// Sample at the sorted times `ts` (seconds, relative to the motion's own origin; `ts[0] ≥ 0`).
    /// Positions and velocities are analytic; the orientation is q(t) = ∫ ω: exact where one rotation is
    /// active at a time, midpoint-integrated with sub-steps where rotations overlap.
    pub fn sample(&self, ts: &[f64]) -> ToolSamples {
        let n = ts.len();
        let mut out = ToolSamples {
            position: Vec::with_capacity(n),
            velocity: Vec::with_capacity(n),
            orientation: Vec::with_capacity(n),
            angular_velocity: Vec::with_capacity(n),
            jaw: Vec::with_capacity(n),
        };
        // Submovements sorted by start; `active` holds those started and not yet finished.
        let mut subs: Vec<&Sub> = self.subs.iter().collect();
        subs.sort_by(|a, b| a.t0.total_cmp(&b.t0));
        let mut next = 0;
        let mut active: Vec<&Sub> = Vec::new();
        let mut done_offset = Vector3::zeros();
        let mut q = self.q0;
        let mut t_prev = 0.0_f64;
        for &t in ts {
            while next < subs.len() && subs[next].t0 < t {
                active.push(subs[next]);
                next += 1;
            }
            // Orientation: integrate ω from t_prev to t (every submovement active in between is in `active`).
            if t > t_prev && !active.is_empty() {
                let h = (t - t_prev) / ORIENTATION_SUBSTEPS as f64;
                for k in 0..ORIENTATION_SUBSTEPS {
                    let tm = t_prev + (k as f64 + 0.5) * h;
                    let mut w = Vector3::zeros();
                    for s in &active {
                        if s.t0 < tm && tm < s.end() {
                            w += s.eval(tm).2;
                        }
                    }
                    if w.norm_squared() > 0.0 {
                        q = UnitQuaternion::from_scaled_axis(w * h) * q;
                    }
                }
                q.renormalize();
            }
            t_prev = t;
            let mut p = self.p0;
            let mut v = Vector3::zeros();
            let mut w = Vector3::zeros();
            active.retain(|s| {
                if t >= s.end() {
                    done_offset += s.final_offset();
                    false
                } else {
                    true
                }
            });
            for s in &active {
                let (dp, dv, dw) = s.eval(t);
                p += dp;
                v += dv;
                w += dw;
            }
            p += done_offset;
            out.position.push(p);
            out.velocity.push(v);
            out.orientation.push(q);
            out.angular_velocity.push(w);
            out.jaw.push(self.jaw.eval(t));
        }
        out
    }

    /// Latest end time of any submovement or jaw change.
    pub fn end_time(&self) -> f64 {
        let m = self.subs.iter().map(|s| s.end()).fold(0.0, f64::max);
        self.jaw.changes.iter().map(|c| c.0 + c.1).fold(m, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_jerk_endpoints_and_symmetry() {
        assert_eq!(min_jerk(0.0), (0.0, 0.0));
        assert_eq!(min_jerk(1.0), (1.0, 0.0));
        let (s, ds) = min_jerk(0.5);
        assert!((s - 0.5).abs() < 1e-15);
        assert!((ds - 1.875).abs() < 1e-12);
    }

    #[test]
    fn velocity_is_derivative_of_position() {
        let mut m = ToolMotion::new(Vector3::new(0.01, 0.0, 0.02), UnitQuaternion::identity());
        m.subs.push(Sub {
            t0: 0.2,
            dur: 1.0,
            kind: SubKind::Linear {
                delta: Vector3::new(0.03, -0.01, 0.0),
                rot: Vector3::new(0.0, 0.0, 0.5),
            },
        });
        m.subs.push(Sub {
            t0: 0.9,
            dur: 1.2,
            kind: SubKind::Arc {
                r0: Vector3::new(0.01, 0.0, 0.0),
                axis: Vector3::y_axis(),
                angle: 1.5,
            },
        });
        let h = 1e-6;
        for k in 0..200 {
            let t = k as f64 * 0.011;
            let (p1, _, _) = m.eval(t - h);
            let (p2, _, _) = m.eval(t + h);
            let (_, v, _) = m.eval(t);
            let fd = (p2 - p1) / (2.0 * h);
            assert!((fd - v).norm() < 1e-6, "t={t} fd={fd:?} v={v:?}");
        }
        // Sampled equals pointwise.
        let ts: Vec<f64> = (0..100).map(|k| k as f64 / 30.0).collect();
        let s = m.sample(&ts);
        for (i, &t) in ts.iter().enumerate() {
            let (p, v, w) = m.eval(t);
            assert!((s.position[i] - p).norm() < 1e-15);
            assert!((s.velocity[i] - v).norm() < 1e-15);
            assert!((s.angular_velocity[i] - w).norm() < 1e-15);
        }
        // The orientation after all rotations equals the composition (here the two overlap, so allow the
        // integration error).
        let q_end = s.orientation[ts.len() - 1];
        let expect = m.subs[1].final_rotation() * m.subs[0].final_rotation();
        assert!(
            q_end.angle_to(&expect) < 0.05,
            "{}",
            q_end.angle_to(&expect)
        );
    }

    #[test]
    fn tremor_velocity_is_derivative() {
        let tr = Tremor {
            components: vec![
                (Vector3::new(1e-4, 0.0, 5e-5), 9.5, 0.3),
                (Vector3::new(0.0, 4e-5, 0.0), 11.0, 1.0),
            ],
            envelope_hz: 0.3,
            envelope_depth: 0.5,
            envelope_phase: 0.2,
        };
        let h = 1e-7;
        for k in 0..100 {
            let t = k as f64 * 0.0137;
            let fd = (tr.eval(t + h).0 - tr.eval(t - h).0) / (2.0 * h);
            assert!((fd - tr.eval(t).1).norm() < 1e-7);
        }
    }

    #[test]
    fn jaw_stops_at_object_and_squeezes() {
        let jaw = Jaw {
            initial: 0.8,
            changes: vec![(1.0, 0.5, -0.8)],
            holds: vec![(1.2, 5.0, 0.1)],
            stiffness: 2.0,
        };
        let s = jaw.eval(3.0);
        assert!((s.angle - 0.1).abs() < 1e-12);
        assert!((s.command - 0.0).abs() < 1e-12);
        assert!((s.effort - 0.2).abs() < 1e-12);
        assert_eq!(jaw.eval(0.5).effort, 0.0);
    }
}
