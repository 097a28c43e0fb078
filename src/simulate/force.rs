//! dVRK reconstructive-suturing sessions on a sponge phantom (paper 001): PSM1 and PSM2 tool-tip position,
//! velocity and force at 200 Hz, with the force-state ground truth (idle, interaction, free motion, thread
//! traction) following from the physics of each moment:
//!
//! - tissue contact: a Hunt–Crossley spring-damper, F_n = δ (k + λ δ̇) for penetration δ > 0 below the sponge
//!   surface (z = 0), with Coulomb friction against the tangential velocity;
//! - a needle in tissue: Coulomb + viscous resistance against the tool's velocity while the needle is being
//!   driven or drawn out;
//! - the suture: a small drag while slack thread slides through the tissue; once taut, tension
//!   T = k_t (d − L) + c_t ḋ along the thread towards its anchor (d = distance from the anchor, L = free length).
//!
//! The sensor (paper 001 §II) measures with 0.01 N resolution in [−10, 10] N; it adds a small zero offset and
//! noise. States: thread traction where the tension is ≥ 5 N (the paper: "||f|| ≥ 5 N when the thread traction
//! is executed"), interaction where the tool or the needle it holds is in the tissue (≤ 1 N: the operator
//! regulates contact to "very low intensity"), idle where the tool is not moving, free motion otherwise.

use super::plan::{ArmPlan, LEFT, NEEDLE_WIDTH, Planner, RIGHT, SUTURE_WIDTH};
use super::surgeon::Surgeon;
use super::{normal_truncated, rng_for, uniform};
use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

/// Force-state labels (vocabulary `force_states`).
pub const IDLE: &str = "idle";
pub const INTERACTION: &str = "interaction";
pub const FREE_MOTION: &str = "free_motion";
pub const THREAD_TRACTION: &str = "thread_traction";

/// Sensor resolution (N) and range (±N), paper 001.
pub const FORCE_RESOLUTION: f64 = 0.01;
pub const FORCE_RANGE: f64 = 10.0;
/// Tension at which the ground truth calls it thread traction. Slightly above 5 N so that the measured force
/// (with offset, noise and quantisation, all bounded) is still ≥ 5 N.
pub const TRACTION_THRESHOLD: f64 = 5.1;
/// Highest contact force the simulated operator allows (interaction stays ≤ 1 N after offset and noise).
pub const CONTACT_CAP: f64 = 0.8;

/// A load on a tool besides surface contact.
#[derive(Debug, Clone, PartialEq)]
pub enum Load {
    /// The needle held by the tool is in tissue on [t0, t1]: resistance f_c + b |v| against the velocity.
    Needle {
        t0: f64,
        t1: f64,
        coulomb: f64,
        viscous: f64,
    },
    /// The tool holds the suture on [t0, t1]; anchored at `anchor`, free length `length`, stiffness `k`.
    Thread {
        t0: f64,
        t1: f64,
        anchor: Vector3<f64>,
        length: f64,
        k: f64,
        drag: f64,
    },
}

/// One planned force session before sampling.
pub struct ForcePlan {
    pub arms: [ArmPlan; 2],
    /// What the camera draws besides the tools: the wound, where the needle lies.
    pub props: super::camera::Props,
    pub loads: [Vec<Load>; 2],
    pub end: f64,
}

/// Per-sample physics of one tool.
#[derive(Debug, Clone, Default)]
pub struct ForceTrace {
    /// Force from contact and needle (the part the operator regulates).
    pub contact: Vec<Vector3<f64>>,
    /// Force from the suture.
    pub thread: Vec<Vector3<f64>>,
    /// Thread tension (N), 0 when slack.
    pub tension: Vec<f64>,
    /// In contact with tissue (tool tip below the surface, or holding a needle that is in tissue).
    pub in_contact: Vec<bool>,
}

/// Plan a reconstructive suturing session of `stitches` stitches for `surgeon`.
pub fn plan_session(rng: &mut ChaCha8Rng, surgeon: &Surgeon) -> ForcePlan {
    let style = surgeon.style.clone();
    let off = style.workspace_offset;
    let rest = [
        Vector3::new(0.03, -0.02, 0.035) + off,
        Vector3::new(-0.03, -0.02, 0.035) + off,
    ];
    let q = [
        UnitQuaternion::from_euler_angles(0.25, -0.45, 0.1),
        UnitQuaternion::from_euler_angles(0.25, 0.45, -0.1),
    ];
    let arms = [
        ArmPlan::new(rest[0], q[0], 0.3),
        ArmPlan::new(rest[1], q[1], 0.3),
    ];
    let stitches = match rng.gen_range(0..10) {
        0..=2 => 1,
        3..=7 => 2,
        _ => 3,
    };
    let mut sub_rng = rng_for(rng.r#gen(), "force-plan");
    let mut p = Planner::new(&mut sub_rng, &style, arms);
    let mut loads: [Vec<Load>; 2] = [Vec::new(), Vec::new()];
    // Idle at the start: the operator settles at the console.
    p.t = p.uniform(2.0, 10.0);
    let r = p.uniform(0.012, 0.014);
    let y0 = p.uniform(-0.012, -0.006);
    let mut needle = Vector3::new(p.uniform(0.012, 0.025), y0 - p.uniform(0.0, 0.01), 0.0);
    // For the camera: the wound along y through x = 0 (the stitches' needle circles are centred within 2 mm
    // of it, 7–10 mm apart) and the needle (grasped about 2.35 rad back from its tip).
    p.props.needle = Some((r, 2.35));
    p.props.marks.push(super::camera::Mark::Incision {
        from: Vector3::new(0.0, y0 - 0.008, 0.0),
        to: Vector3::new(0.0, y0 + (stitches as f64 - 1.0) * 0.01 + 0.008, 0.0),
    });
    for k in 0..stitches {
        let y = y0 + k as f64 * p.uniform(0.007, 0.01);
        p.needle_down(needle);
        stitch(&mut p, &mut loads, r, y, needle, q);
        // The needle is put down beside the wound for the next stitch.
        needle = Vector3::new(
            p.uniform(0.01, 0.02),
            y0 + (k as f64 + 1.0) * 0.008 + p.uniform(-0.004, 0.004),
            0.0,
        );
        p.t += p.uniform(1.0, 4.0);
    }
    let end = p.motion_end() + p.uniform(2.0, 8.0);
    p.finish(end);
    ForcePlan {
        arms: p.arms,
        props: p.props,
        loads,
        end,
    }
}

/// One stitch: PSM1 takes the needle from the sponge, drives it through the wound, PSM2 draws it out, the
/// thread is scrolled hand over hand, and a final pull tightens it (thread traction).
fn stitch(
    p: &mut Planner,
    loads: &mut [Vec<Load>; 2],
    r: f64,
    y: f64,
    needle: Vector3<f64>,
    q: [UnitQuaternion<f64>; 2],
) {
    let t = p.hesitate(p.t);
    // Free motion: PSM1 reaches above the needle; sometimes a slow final alignment (looks idle, is not).
    let mut t = p.reach(
        RIGHT,
        t,
        1.8,
        needle + Vector3::new(0.002, -0.002, 0.008),
        Some(q[RIGHT]),
        2e-3,
    );
    p.set_jaw(RIGHT, t - 0.8, 0.5, 0.7);
    if p.chance(0.4) {
        t = slow_adjust(p, RIGHT, t);
    }
    // Interaction: grasping the needle presses the jaws into the sponge.
    let depth = p.uniform(0.0008, 0.0025);
    let t1 = p.reach(
        RIGHT,
        t,
        0.8,
        needle - Vector3::new(0.0, 0.0, depth),
        None,
        0.4e-3,
    );
    let dwell = p.uniform(0.1, 0.5);
    let t2 = p.grasp(RIGHT, t1 + dwell, NEEDLE_WIDTH);
    let dwell = p.uniform(0.0, 0.3);
    let t3 = p.reach_by(
        RIGHT,
        t2 + dwell,
        0.6,
        Vector3::new(0.0, 0.0, 0.01 + depth),
        2e-3,
    );
    // Free motion to the entry point: the needle's circle lies across the wound (x–z plane).
    let zc = r - p.uniform(0.003, 0.006);
    let entry = -(zc / r).asin();
    let exit = -PI - entry;
    let center = Vector3::new(p.uniform(-0.002, 0.002), y, zc);
    let at = |a: f64| center + Vector3::new(r * a.cos(), 0.0, r * a.sin());
    let back = p.uniform(2.2, 2.5);
    let pg = at(entry + back);
    let t4 = p.reach(
        RIGHT,
        t3,
        2.0,
        pg + Vector3::new(0.003, -0.002, 0.006),
        Some(q[RIGHT]),
        2e-3,
    );
    let t4 = if p.chance(0.5) {
        slow_adjust(p, RIGHT, t4)
    } else {
        t4
    };
    let t5 = p.reach(RIGHT, t4, 1.0, pg, None, 0.3e-3);
    // PSM2 waits, then comes closer while PSM1 drives the needle.
    p.reach(
        LEFT,
        t5 - 0.5,
        2.0,
        at(exit) + Vector3::new(-0.012, -0.002, 0.014),
        None,
        3e-3,
    );
    // Interaction: driving the needle through the phantom, slowly (4–10 s), possibly in stages.
    let angle = (entry - exit) + p.uniform(0.15, 0.3);
    let stages = if p.chance(0.3) { 2 } else { 1 };
    let drive = p.uniform(4.0, 9.0) / p.style.speed;
    let t6 = p.arc(RIGHT, t5, drive, center, Vector3::y_axis(), angle, stages);
    loads[RIGHT].push(Load::Needle {
        t0: t5,
        t1: t6,
        coulomb: p.uniform(0.15, 0.35),
        viscous: p.uniform(5.0, 15.0),
    });
    // PSM1 lets go and backs off, then stays idle while PSM2 regrasps (paper 001, Fig. 2).
    let wait = p.uniform(0.2, 0.6);
    let t7 = p.release(RIGHT, t6 + wait, 0.5);
    let t8 = p.reach_by(RIGHT, t7, 0.8, Vector3::new(0.006, -0.002, 0.01), 3e-3);
    // PSM2: free motion to the emerging tip, light contact while grasping it, then drawing the needle out
    // along its curve (interaction), then pulling the slack thread (free motion).
    let tip = at(entry - angle);
    let s0 = p.hesitate(t6);
    let s1 = p.reach(
        LEFT,
        s0,
        1.4,
        tip + Vector3::new(-0.001, 0.0, 0.004),
        None,
        1.5e-3,
    );
    p.set_jaw(LEFT, s1 - 0.6, 0.4, 0.7);
    let touch = p.uniform(0.0003, 0.0012);
    let s2 = p.reach(
        LEFT,
        s1,
        0.6,
        Vector3::new(tip.x - 0.001, tip.y, -touch),
        None,
        0.3e-3,
    );
    let wait = p.uniform(0.1, 0.3);
    let s3 = p.grasp(LEFT, s2 + wait, NEEDLE_WIDTH);
    let s4 = p.reach_by(LEFT, s3, 0.4, Vector3::new(0.0, 0.0, touch + 0.003), 1e-3);
    let out = p.uniform(1.2, 1.6);
    let draw = p.uniform(1.5, 3.0);
    let s5 = p.arc(LEFT, s4, draw, center, Vector3::y_axis(), out, 1);
    loads[LEFT].push(Load::Needle {
        t0: s4,
        t1: s5,
        coulomb: p.uniform(0.1, 0.25),
        viscous: p.uniform(4.0, 10.0),
    });
    let anchor = at(exit);
    let pull = Vector3::new(
        -p.uniform(0.03, 0.045),
        p.uniform(-0.01, 0.01),
        p.uniform(0.025, 0.04),
    );
    let s6 = p.reach_by(LEFT, s5, 1.5, pull, 5e-3);
    // Thread scrolling in alternation: whoever holds the thread pulls it, the other takes over.
    let mut holder = LEFT;
    let mut t = s6.max(t8);
    let mut hold_since = s5;
    let scrolls = p.rng.gen_range(1..=3);
    for _ in 0..scrolls {
        let other = 1 - holder;
        let grab = p.arms[holder].p
            + Vector3::new(if other == RIGHT { 0.006 } else { -0.006 }, 0.0, -0.004);
        let a = p.reach(other, t, 1.3, grab, None, 1e-3);
        p.set_jaw(other, a - 0.6, 0.4, 0.6);
        let b = p.grasp(other, a, SUTURE_WIDTH);
        let c = p.release(holder, b, 0.6);
        loads[holder].push(thread_slack(p, hold_since, c, anchor));
        let away = if other == RIGHT { 1.0 } else { -1.0 };
        let scroll = Vector3::new(
            away * p.uniform(0.015, 0.03),
            p.uniform(-0.008, 0.008),
            p.uniform(0.01, 0.02),
        );
        let d = p.reach_by(other, c, 1.3, scroll, 5e-3);
        let e = p.reach(
            holder,
            c,
            1.2,
            anchor + Vector3::new(-away * 0.012, -0.004, 0.015),
            None,
            4e-3,
        );
        hold_since = b;
        holder = other;
        t = d.max(e);
    }
    // Thread traction: the holder pulls the thread taut (5.8–9 N), holds, and relaxes.
    let t = p.hesitate_short(t);
    let dir = (p.arms[holder].p - anchor).normalize();
    let length = (p.arms[holder].p - anchor).norm() + p.uniform(0.002, 0.006);
    let k = p.uniform(900.0, 1600.0);
    let peak = p.uniform(5.8, 9.0);
    let stretch = (length - (p.arms[holder].p - anchor).norm()) + peak / k;
    let a = p.reach_by(holder, t, 0.9, dir * stretch, 0.2e-3);
    let a = a + p.uniform(0.3, 1.5);
    let relax = p.uniform(0.003, 0.006);
    let b = p.reach_by(holder, a, 0.6, -dir * (relax + peak / k), 2e-3);
    let wait = p.uniform(0.1, 0.4);
    let c = p.release(holder, b + wait, 0.5);
    let slack = thread_slack(p, hold_since, t, anchor);
    loads[holder].push(slack);
    loads[holder].push(Load::Thread {
        t0: t,
        t1: c,
        anchor,
        length,
        k,
        drag: p.uniform(0.02, 0.06),
    });
    let d0 = p.reach(
        holder,
        c,
        1.5,
        p.arms[holder].p + Vector3::new(0.0, 0.0, 0.01),
        None,
        5e-3,
    );
    p.t = d0.max(p.motion_end());
}

/// The slack thread held by a tool: no tension, a small drag while it slides through the tissue.
fn thread_slack(p: &mut Planner, t0: f64, t1: f64, anchor: Vector3<f64>) -> Load {
    Load::Thread {
        t0,
        t1,
        anchor,
        length: 1.0,
        k: 0.0,
        drag: p.uniform(0.02, 0.06),
    }
}

/// A slow final alignment: 1–3 mm over 1–2 s (≈ 1–3 mm/s), which a speed threshold would call idle.
fn slow_adjust(p: &mut Planner, arm: usize, t: f64) -> f64 {
    let d = p.gauss_vec(0.0015);
    let dur = p.uniform(1.0, 2.0);
    p.reach_by(arm, t, dur / p.style.speed, d, 5e-3)
}

/// Smooth 0 → 1 → 0 window over [t0, t1] with 50 ms ramps (loads do not switch on instantaneously).
fn window(t: f64, t0: f64, t1: f64) -> f64 {
    const RAMP: f64 = 0.05;
    if t <= t0 || t >= t1 {
        return 0.0;
    }
    let a = ((t - t0) / RAMP).min(1.0);
    let b = ((t1 - t) / RAMP).min(1.0);
    let s = |x: f64| x * x * (3.0 - 2.0 * x);
    s(a) * s(b)
}

/// Compute the forces on one tool from its sampled motion.
pub fn trace(
    positions: &[Vector3<f64>],
    velocities: &[Vector3<f64>],
    ts: &[f64],
    loads: &[Load],
    tissue: &Tissue,
) -> ForceTrace {
    let n = ts.len();
    let mut out = ForceTrace {
        contact: vec![Vector3::zeros(); n],
        thread: vec![Vector3::zeros(); n],
        tension: vec![0.0; n],
        in_contact: vec![false; n],
    };
    for i in 0..n {
        let (p, v, t) = (positions[i], velocities[i], ts[i]);
        let mut f = Vector3::zeros();
        // Surface contact (Hunt–Crossley with friction).
        let depth = -p.z;
        if depth > 0.0 {
            let fn_ = (depth * (tissue.k + tissue.lambda * (-v.z))).max(0.0);
            let vt = Vector3::new(v.x, v.y, 0.0);
            let friction = -vt * (tissue.mu * fn_ / (vt.norm() + 2e-3));
            f += Vector3::new(0.0, 0.0, fn_) + friction;
            out.in_contact[i] = true;
        }
        for load in loads {
            match *load {
                Load::Needle {
                    t0,
                    t1,
                    coulomb,
                    viscous,
                } => {
                    let w = window(t, t0, t1);
                    if w > 0.0 {
                        let speed = v.norm();
                        let dir = v / (speed + 1e-3);
                        f -= dir * (w * (coulomb + viscous * speed));
                        out.in_contact[i] = true;
                    }
                }
                Load::Thread {
                    t0,
                    t1,
                    anchor,
                    length,
                    k,
                    drag,
                } => {
                    let w = window(t, t0, t1);
                    if w > 0.0 {
                        let r = p - anchor;
                        let d = r.norm().max(1e-9);
                        let u = r / d;
                        let rate = v.dot(&u);
                        let tension = if d > length {
                            (k * (d - length) + 5.0 * rate.max(0.0)).max(0.0)
                        } else {
                            0.0
                        };
                        // Slack thread sliding through the tissue drags lightly while it moves.
                        let speed = v.norm();
                        let slide = drag * (speed / (speed + 5e-3));
                        out.thread[i] -= u * (w * (tension + slide));
                        out.tension[i] = w * tension;
                    }
                }
            }
        }
        out.contact[i] = f;
    }
    out
}

/// Tissue (sponge) properties of one session.
#[derive(Debug, Clone)]
pub struct Tissue {
    pub k: f64,
    pub lambda: f64,
    pub mu: f64,
}

impl Tissue {
    pub fn draw(rng: &mut ChaCha8Rng) -> Tissue {
        Tissue {
            k: uniform(rng, 150.0, 400.0),
            lambda: uniform(rng, 2000.0, 6000.0),
            mu: uniform(rng, 0.2, 0.5),
        }
    }
}

/// Ground-truth state per sample from the physics and the plan, before short runs are merged.
pub fn states(tr: &ForceTrace, moving: &[bool]) -> Vec<&'static str> {
    (0..tr.tension.len())
        .map(|i| {
            if tr.tension[i] >= TRACTION_THRESHOLD {
                THREAD_TRACTION
            } else if tr.in_contact[i] {
                INTERACTION
            } else if moving[i] {
                FREE_MOTION
            } else {
                IDLE
            }
        })
        .collect()
}

/// Runs of equal labels as (start index, end index exclusive, label).
pub fn runs(labels: &[&'static str]) -> Vec<(usize, usize, &'static str)> {
    let mut out: Vec<(usize, usize, &'static str)> = Vec::new();
    for (i, &l) in labels.iter().enumerate() {
        match out.last_mut() {
            Some(r) if r.2 == l => r.1 = i + 1,
            _ => out.push((i, i + 1, l)),
        }
    }
    out
}

/// The operator keeps tissue contact gentle (paper 001: "very low intensity (||f|| ≤ 1 N) during the
/// interaction with the tissues"): a contact whose peak would exceed what this operator allows (0.65–0.8 N) is
/// scaled down, which is the same as a softer spot of the phantom (force is linear in stiffness and damping).
/// Shallow touches stay light (often 0.05–0.2 N, barely above the sensor noise).
pub fn regulate_contacts(rng: &mut ChaCha8Rng, tr: &mut ForceTrace) {
    let mut i = 0;
    let n = tr.in_contact.len();
    while i < n {
        if !tr.in_contact[i] {
            i += 1;
            continue;
        }
        let mut j = i;
        while j < n && tr.in_contact[j] {
            j += 1;
        }
        let peak = tr.contact[i..j]
            .iter()
            .map(|f| f.norm())
            .fold(0.0, f64::max);
        let cap = uniform(rng, 0.65, CONTACT_CAP);
        if peak > cap {
            let s = cap / peak;
            tr.contact[i..j].iter_mut().for_each(|f| *f *= s);
        }
        i = j;
    }
}

/// The force sensor: zero offset, bounded noise, 0.01 N quantisation, ±10 N range.
pub fn measure(
    rng: &mut ChaCha8Rng,
    f: Vector3<f64>,
    offset: &Vector3<f64>,
    sigma: f64,
) -> Vector3<f64> {
    let mut out = Vector3::zeros();
    for a in 0..3 {
        let x = f[a] + offset[a] + sigma * normal_truncated(rng, 3.0);
        out[a] = quantise(x, FORCE_RESOLUTION).clamp(-FORCE_RANGE, FORCE_RANGE);
    }
    out
}

/// Round to a multiple of `step`, written so that e.g. 0.37 comes out as the double nearest to 0.37.
pub fn quantise(x: f64, step: f64) -> f64 {
    let inv = (1.0 / step).round();
    (x * inv).round() / inv
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantise_gives_hundredths() {
        assert_eq!(quantise(0.3749, 0.01), 0.37);
        assert_eq!(quantise(-1.005_000_1, 0.01), -1.01);
        assert_eq!(quantise(0.0049, 0.01), 0.0);
    }

    #[test]
    fn runs_split_labels() {
        let r = runs(&[IDLE, IDLE, FREE_MOTION, IDLE]);
        assert_eq!(r, vec![(0, 2, IDLE), (2, 3, FREE_MOTION), (3, 4, IDLE)]);
    }
}
