//! The motion planner the task scripts drive: it turns "reach there", "drive the needle along its arc",
//! "grasp", "release" into submovements and jaw changes, shaped by the surgeon's style.
//!
//! A styled reach (Meyer et al. 1988, stochastic optimised submovements; Flash & Henis 1991): one primary
//! minimum-jerk submovement whose endpoint misses the target by an error proportional to the distance, a
//! lateral detour that starts and ends at zero (path inefficiency), then overlapping corrective submovements
//! until the remaining error is within the tolerance the gesture needs. Experts mostly land within tolerance
//! with the primary; novices need one to three corrections, which lengthens and fragments the movement.

use super::camera::Props;
use super::motion::{Jaw, Sub, SubKind, ToolMotion, min_jerk};
use super::surgeon::Style;
use super::{normal, uniform};
use nalgebra::{Unit, UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Index of the right-hand tool (PSM1, driven by MTMR).
pub const RIGHT: usize = 0;
/// Index of the left-hand tool (PSM2, driven by MTML).
pub const LEFT: usize = 1;

/// Jaw angle when closed on the needle (rad): the needle's diameter keeps the jaw from closing.
pub const NEEDLE_WIDTH: f64 = 0.08;
/// Jaw angle when closed on the suture thread.
pub const SUTURE_WIDTH: f64 = 0.02;

/// One planned arm.
#[derive(Debug, Clone)]
pub struct ArmPlan {
    pub motion: ToolMotion,
    /// Where the planned motion ends (m), after every submovement scheduled so far.
    pub p: Vector3<f64>,
    /// Orientation at the end of the planned rotations.
    pub q: UnitQuaternion<f64>,
    /// Commanded jaw angle after the scheduled jaw changes.
    pub jaw: f64,
    /// When the last jaw change ends.
    pub jaw_free: f64,
    /// An open hold: (start, width).
    hold: Option<(f64, f64)>,
}

impl ArmPlan {
    pub fn new(p: Vector3<f64>, q: UnitQuaternion<f64>, jaw: f64) -> Self {
        let mut motion = ToolMotion::new(p, q);
        motion.jaw = Jaw {
            initial: jaw,
            changes: Vec::new(),
            holds: Vec::new(),
            stiffness: 1.5,
        };
        ArmPlan {
            motion,
            p,
            q,
            jaw,
            jaw_free: 0.0,
            hold: None,
        }
    }

    pub fn holding(&self) -> bool {
        self.hold.is_some()
    }
}

/// A label on the ground-truth track, in seconds from the start of the recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Label {
    pub start: f64,
    pub end: f64,
    pub label: String,
}

/// The planner: two arms, a time cursor, the labels so far.
pub struct Planner<'a> {
    pub rng: &'a mut ChaCha8Rng,
    pub style: &'a Style,
    /// This trial's overall tempo (multiplies every duration).
    pub tempo: f64,
    pub arms: [ArmPlan; 2],
    /// Start of the next gesture.
    pub t: f64,
    pub labels: Vec<Label>,
    /// After this many labels, leave an unlabelled pause (the annotator's gap) of this length.
    pub gap_after: Option<(usize, f64)>,
    /// Multiplier on the nominal durations of the current gesture (a task script sets it before a gesture;
    /// [`Planner::label`] resets it to 1): how long a gesture takes in one task relative to its primitive,
    /// calibrated on the real release (docs/simulator-calibration.md).
    pub pace: f64,
    /// What the simulated endoscope draws besides the tools (pad marks, where the needle lies), recorded by the
    /// task scripts. Recording draws no random numbers, so the motion is the same with or without it.
    pub props: Props,
}

impl<'a> Planner<'a> {
    pub fn new(rng: &'a mut ChaCha8Rng, style: &'a Style, arms: [ArmPlan; 2]) -> Self {
        let tempo = (style.variability * 0.8 * normal(rng)).exp();
        Planner {
            rng,
            style,
            tempo,
            arms,
            t: 0.0,
            labels: Vec::new(),
            gap_after: None,
            pace: 1.0,
            props: Props::default(),
        }
    }

    /// The needle is put down (or falls) at `at` on the pad: it lies there from the moment the last tool that
    /// held it let go (the start when none has held it yet) until a tool grasps it again.
    pub fn needle_down(&mut self, at: Vector3<f64>) {
        let since = self.last_let_go(NEEDLE_WIDTH);
        self.props.needle_rests.push((since, at));
    }

    /// The suture's long strand is dropped at `at` on the pad (knot tying), from when the last tool holding
    /// suture let go.
    pub fn strand_down(&mut self, at: Vector3<f64>) {
        let since = self.last_let_go(SUTURE_WIDTH);
        self.props.strand_rests.push((since, at));
    }

    /// When a tool last let go of an object of `width` (0 when none has).
    fn last_let_go(&self, width: f64) -> f64 {
        self.arms
            .iter()
            .flat_map(|a| a.motion.jaw.holds.iter())
            .filter(|h| h.2 == width)
            .map(|h| h.1)
            .fold(0.0, f64::max)
    }

    pub fn uniform(&mut self, a: f64, b: f64) -> f64 {
        uniform(self.rng, a, b)
    }

    pub fn chance(&mut self, p: f64) -> bool {
        self.rng.gen_bool(p.clamp(0.0, 1.0))
    }

    pub fn gauss(&mut self) -> f64 {
        normal(self.rng)
    }

    pub fn gauss_vec(&mut self, sigma: f64) -> Vector3<f64> {
        Vector3::new(self.gauss(), self.gauss(), self.gauss()) * sigma
    }

    /// A movement's duration: nominal × the surgeon's speed × this trial's tempo × gesture-level variation.
    pub fn dur(&mut self, nominal: f64) -> f64 {
        let v = (self.style.variability * self.gauss())
            .exp()
            .clamp(0.6, 1.7);
        (nominal * self.pace * self.style.speed * self.tempo * v).max(0.12)
    }

    /// A hesitation pause (or none) starting at `t`; returns when the motion resumes.
    pub fn hesitate(&mut self, t: f64) -> f64 {
        if self.chance(self.style.hesitation) {
            let (a, b) = self.style.pause_s;
            t + self.uniform(a, b)
        } else {
            t
        }
    }

    /// The same, scaled for hesitations within a gesture (shorter, rarer).
    pub fn hesitate_short(&mut self, t: f64) -> f64 {
        if self.chance(self.style.hesitation * 0.5) {
            let (a, b) = self.style.pause_s;
            t + 0.5 * self.uniform(a, b)
        } else {
            t
        }
    }

    /// Close the current gesture: label `[start, end)` and move the cursor to its end (plus the annotator's
    /// unlabelled gap when one is due here).
    pub fn label(&mut self, start: f64, end: f64, label: &str) {
        let end = end.max(start + 0.1);
        self.labels.push(Label {
            start,
            end,
            label: label.to_string(),
        });
        self.t = end;
        self.pace = 1.0;
        if let Some((n, gap)) = self.gap_after
            && n == self.labels.len()
        {
            self.t += gap;
        }
    }

    /// Styled reach of `arm` to `target`, starting at `t0`. `rot_to` aligns the orientation; otherwise the
    /// wrist makes a small natural rotation. `tol` is the accuracy the gesture needs (m). Returns the end.
    pub fn reach(
        &mut self,
        arm: usize,
        t0: f64,
        nominal: f64,
        target: Vector3<f64>,
        rot_to: Option<UnitQuaternion<f64>>,
        tol: f64,
    ) -> f64 {
        let dur = self.dur(nominal);
        let delta = target - self.arms[arm].p;
        let dist = delta.norm();
        let style = self.style;
        // Primary submovement endpoint error ∝ distance (speed–accuracy trade-off), with a floor.
        let sigma = style.endpoint_error * dist + style.min_error;
        let err = self.gauss_vec(sigma / 3f64.sqrt());
        let rot = match rot_to {
            Some(q) => (q * self.arms[arm].q.inverse()).scaled_axis(),
            None => self.gauss_vec(0.03 * (1.0 + 5.0 * style.detour)),
        };
        let mut end = t0 + dur;
        self.push(
            arm,
            Sub {
                t0,
                dur,
                kind: SubKind::Linear {
                    delta: delta + err,
                    rot,
                },
            },
        );
        // Lateral detour: out and back, so it changes the path but not the endpoint.
        if dist > 2e-3 {
            let side = self.gauss_vec(1.0);
            let dir = delta / dist;
            let lateral = side - dir * side.dot(&dir);
            if lateral.norm() > 1e-9 {
                let size = style.detour * dist * self.uniform(0.5, 1.5);
                let l = lateral.normalize() * size;
                let (a, b) = (t0 + 0.05 * dur, t0 + 0.45 * dur);
                self.push(arm, linear(a, 0.5 * dur, l));
                self.push(arm, linear(b, 0.5 * dur, -l));
            }
        }
        // Corrections until within tolerance; the last one lands exactly (within the floor).
        let mut resid = -err;
        let mut tc = t0 + dur * self.uniform(0.72, 0.92);
        let mut n = 0;
        while resid.norm() > tol && n < 4 {
            let cd = (0.25 + 2.0 * resid.norm().sqrt()).min(0.7)
                * style.speed
                * self.tempo
                * self.uniform(0.8, 1.2);
            let next_err = if n == 3 {
                Vector3::zeros()
            } else {
                self.gauss_vec(resid.norm() * style.correction_error / 3f64.sqrt())
            };
            self.push(arm, linear(tc, cd, resid + next_err));
            end = end.max(tc + cd);
            tc += cd * self.uniform(0.65, 0.95);
            resid = -next_err;
            n += 1;
        }
        // Where the tool really ends: target plus what was left uncorrected.
        self.arms[arm].p = target - resid;
        self.arms[arm].q = UnitQuaternion::from_scaled_axis(rot) * self.arms[arm].q;
        end
    }

    /// Reach relative to where the arm is.
    pub fn reach_by(
        &mut self,
        arm: usize,
        t0: f64,
        nominal: f64,
        delta: Vector3<f64>,
        tol: f64,
    ) -> f64 {
        let target = self.arms[arm].p + delta;
        self.reach(arm, t0, nominal, target, None, tol)
    }

    /// Rotate the tool rigidly about the world axis `axis` through `center` by `angle` (a curved needle
    /// driven about its own centre). Less skilled surgeons drive it in `stages` stop-and-go pushes.
    #[allow(clippy::too_many_arguments)] // which arm, when, how long, about what, how far, in how many pushes
    pub fn arc(
        &mut self,
        arm: usize,
        t0: f64,
        nominal: f64,
        center: Vector3<f64>,
        axis: Unit<Vector3<f64>>,
        angle: f64,
        stages: usize,
    ) -> f64 {
        let total = self.dur(nominal);
        let stages = stages.max(1);
        // Random split of the angle into stages.
        let mut w: Vec<f64> = (0..stages).map(|_| self.uniform(0.6, 1.4)).collect();
        let sum: f64 = w.iter().sum();
        w.iter_mut().for_each(|x| *x /= sum);
        let mut t = t0;
        for (i, f) in w.iter().enumerate() {
            let r0 = self.arms[arm].p - center;
            let sub = Sub {
                t0: t,
                dur: total * f * 1.1,
                kind: SubKind::Arc {
                    r0,
                    axis,
                    angle: angle * f,
                },
            };
            self.arms[arm].p += sub.final_offset();
            self.arms[arm].q = sub.final_rotation() * self.arms[arm].q;
            t = sub.end();
            self.arms[arm].motion.subs.push(sub);
            if i + 1 < stages {
                t += self.uniform(0.15, 0.6) * self.style.speed;
            }
        }
        t
    }

    /// Change the commanded jaw angle to `angle`, starting at `t0` or when the previous change ends.
    pub fn set_jaw(&mut self, arm: usize, t0: f64, nominal: f64, angle: f64) -> f64 {
        let t0 = t0.max(self.arms[arm].jaw_free);
        let dur = self.dur(nominal).min(1.2);
        let a = &mut self.arms[arm];
        a.motion.jaw.changes.push((t0, dur, angle - a.jaw));
        a.jaw = angle;
        a.jaw_free = t0 + dur;
        t0 + dur
    }

    /// Close the jaw on an object of `width`: the hold begins when the commanded angle reaches the width.
    pub fn grasp(&mut self, arm: usize, t0: f64, width: f64) -> f64 {
        let from = self.arms[arm].jaw.max(width + 0.2);
        if self.arms[arm].jaw < from {
            self.set_jaw(arm, t0, 0.15, from);
        }
        let squeeze = width - self.uniform(0.1, 0.25);
        let start = t0.max(self.arms[arm].jaw_free);
        let end = self.set_jaw(arm, start, 0.35, squeeze);
        let frac = crossing(from, squeeze, width);
        let hold_start = start + frac * (end - start);
        self.close_hold(arm, hold_start);
        self.arms[arm].hold = Some((hold_start, width));
        end
    }

    /// Close the jaw on nothing (a missed grasp).
    pub fn close_empty(&mut self, arm: usize, t0: f64) -> f64 {
        self.set_jaw(arm, t0, 0.3, -0.05)
    }

    /// Open the jaw to `open`; the hold ends when the commanded angle passes the object's width again.
    pub fn release(&mut self, arm: usize, t0: f64, open: f64) -> f64 {
        let start = t0.max(self.arms[arm].jaw_free);
        let from = self.arms[arm].jaw;
        let end = self.set_jaw(arm, start, 0.3, open);
        if let Some((_, width)) = self.arms[arm].hold {
            let frac = if open > width && from < width {
                crossing(from, open, width)
            } else {
                0.0
            };
            self.close_hold(arm, start + frac * (end - start));
        }
        end
    }

    fn close_hold(&mut self, arm: usize, t: f64) {
        if let Some((t0, w)) = self.arms[arm].hold.take()
            && t > t0
        {
            self.arms[arm].motion.jaw.holds.push((t0, t, w));
        }
    }

    /// End every open hold (at the end of the recording).
    pub fn finish(&mut self, t_end: f64) {
        for arm in 0..2 {
            self.close_hold(arm, t_end + 1.0);
        }
    }

    /// Small fidgets of an otherwise idle tool between `t0` and `t1` (a resting hand is never perfectly
    /// still: people adjust their grip and posture).
    pub fn fidget(&mut self, arm: usize, t0: f64, t1: f64) {
        self.fidget_within(arm, t0, t1, f64::INFINITY);
    }

    /// Fidgets scheduled between `t0` and `t1`, of which only those that end by `keep` move the tool (the
    /// others are drawn and dropped, so the random stream does not depend on `keep`).
    pub fn fidget_within(&mut self, arm: usize, t0: f64, t1: f64, keep: f64) {
        let mut t = t0 + self.uniform(0.3, 2.0);
        while t + 0.6 < t1 {
            let d = self.gauss_vec(1.2e-3);
            let dur = self.uniform(0.4, 0.9) * self.style.speed;
            if t + dur <= keep {
                self.push(arm, linear(t, dur, d));
                self.arms[arm].p += d;
            }
            t += dur + self.uniform(0.8, 3.0);
        }
    }

    fn push(&mut self, arm: usize, sub: Sub) {
        self.arms[arm].motion.subs.push(sub);
    }

    /// Latest time any arm is still moving.
    pub fn motion_end(&self) -> f64 {
        self.arms
            .iter()
            .map(|a| a.motion.end_time())
            .fold(self.t, f64::max)
    }
}

fn linear(t0: f64, dur: f64, delta: Vector3<f64>) -> Sub {
    Sub {
        t0,
        dur,
        kind: SubKind::Linear {
            delta,
            rot: Vector3::zeros(),
        },
    }
}

/// Fraction of a minimum-jerk change from `a` to `b` at which the value crosses `x` (bisection).
fn crossing(a: f64, b: f64, x: f64) -> f64 {
    if (b - a).abs() < 1e-12 {
        return 0.0;
    }
    let target = ((x - a) / (b - a)).clamp(0.0, 1.0);
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..50 {
        let mid = 0.5 * (lo + hi);
        if min_jerk(mid).0 < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::Skill;
    use crate::simulate::{rng_for, surgeon::Surgeon};

    #[test]
    fn reach_ends_within_tolerance_of_target() {
        for skill in Skill::ALL {
            let mut rng = rng_for(7, "test");
            let s = Surgeon::draw(&mut rng, "X", skill);
            let arms = [
                ArmPlan::new(Vector3::zeros(), UnitQuaternion::identity(), 0.5),
                ArmPlan::new(Vector3::zeros(), UnitQuaternion::identity(), 0.5),
            ];
            let mut p = Planner::new(&mut rng, &s.style, arms);
            let target = Vector3::new(0.03, 0.01, -0.01);
            let end = p.reach(RIGHT, 0.0, 1.0, target, None, 0.5e-3);
            let planned = p.arms[RIGHT].p;
            assert!(
                (planned - target).norm() <= 0.5e-3 + 1e-12,
                "{skill}: {}",
                (planned - target).norm()
            );
            let (pos, vel, _) = p.arms[RIGHT].motion.eval(end + 0.01);
            assert!((pos - planned).norm() < 1e-12);
            assert!(vel.norm() < 1e-12);
        }
    }

    #[test]
    fn crossing_is_inverse_of_profile() {
        let f = crossing(1.0, 0.0, 0.25);
        assert!((min_jerk(f).0 - 0.75).abs() < 1e-9);
    }
}
