//! The bench-top tasks of JIGSAWS (suturing, needle passing, knot tying) as scripts of gestures. Each gesture
//! is a motion primitive that does what the gesture physically is (JIGSAWS gesture vocabulary, Gao et al. 2014):
//!
//! - G1 reaching for the needle with the right hand: reach, jaw opens on the way, fine descent, grasp, lift.
//! - G5 moving to centre with the needle in grip: one transport reach of both tools.
//! - G8 orienting the needle: the left tool takes the needle, the right wrist rotates and regrasps.
//! - G2 positioning the needle: a coarse approach then a slow, precise approach so the needle tip rests on the
//!   entry point, with the wrist aligned to the needle's plane.
//! - G3 pushing the needle through tissue: rigid rotation of the right tool about the curved needle's centre.
//! - G6 pulling the suture with the left hand: the left tool grasps the emerging tip, the right releases, the
//!   left follows the needle's curve out of the tissue and then pulls the suture in a long stroke.
//! - G4 transferring the needle from left to right: both tools meet in the air, the right grasps, the left lets go.
//! - G9 using the right hand to help tighten the suture; G10 loosening more suture.
//! - G11 dropping the suture at the end and moving to the end points.
//! - G12 reaching for the needle (suture) with the left hand; G13 making a C loop around the right tool (the left
//!   tool circles the right one); G14 reaching for the suture with the right hand; G15 pulling with both hands.
//!
//! Geometry is in metres in a patient-side frame with the pad surface at z = 0.

use super::camera::{Mark, Suture};
use super::plan::{LEFT, NEEDLE_WIDTH, Planner, RIGHT, SUTURE_WIDTH};
use super::uniform;
use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

/// Where the tools rest and how they are held.
#[derive(Debug, Clone)]
pub struct Bench {
    pub rest: [Vector3<f64>; 2],
    pub end_points: [Vector3<f64>; 2],
    pub q_nominal: [UnitQuaternion<f64>; 2],
    pub needle_radius: f64,
}

impl Bench {
    pub fn draw(rng: &mut ChaCha8Rng, offset: Vector3<f64>) -> Bench {
        let j = |rng: &mut ChaCha8Rng, s: f64| {
            Vector3::new(
                uniform(rng, -s, s),
                uniform(rng, -s, s),
                uniform(rng, -s, s) * 0.5,
            )
        };
        let rest = [
            Vector3::new(0.035, -0.025, 0.03) + offset + j(rng, 0.004),
            Vector3::new(-0.035, -0.025, 0.03) + offset + j(rng, 0.004),
        ];
        let end_points = [rest[0] + j(rng, 0.008), rest[1] + j(rng, 0.008)];
        let q_nominal = [
            UnitQuaternion::from_euler_angles(
                0.3 + uniform(rng, -0.1, 0.1),
                -0.5 + uniform(rng, -0.1, 0.1),
                0.2,
            ),
            UnitQuaternion::from_euler_angles(
                0.3 + uniform(rng, -0.1, 0.1),
                0.5 + uniform(rng, -0.1, 0.1),
                -0.2,
            ),
        ];
        Bench {
            rest,
            end_points,
            q_nominal,
            needle_radius: uniform(rng, 0.011, 0.013),
        }
    }
}

/// Before labelling starts: the tools wait at rest with small adjustments. In the real release (JIGSAWS,
/// Gao et al. 2014; `scripts/calibrate/calibrate_sim.py`) labelling starts anywhere from frame 1 to 239 but
/// mostly at once: the first labelled frame has median 6.5 (suturing) and 26.5 (knot tying), so the lead is
/// 8 s · u⁴ (median 0.5 s = 15 frames, at most 240 frames). Returns the time the first gesture starts.
///
/// The fidgets are scheduled over 8 s · u and kept only within the lead, so the random stream that plans the
/// gestures is the one simulator version 1 used (the same draws, whatever the lead's length).
pub fn pre_roll(p: &mut Planner) -> f64 {
    let schedule = p.uniform(0.0, 8.0);
    let pre = 8.0 * (schedule / 8.0).powi(4);
    p.fidget_within(RIGHT, 0.0, schedule, pre);
    p.fidget_within(LEFT, 0.0, schedule, pre);
    p.t = pre;
    pre
}

/// After the last label: the recording goes on for up to 951 frames in real trials, but the unlabelled tail
/// has median 0 (suturing) and 62.5 frames (knot tying) (JIGSAWS; `calibrate_sim.py`), so it is
/// 31.7 s · u⁵ (median 1 s, at most 951 frames) after the last motion. Returns the end.
pub fn post_roll(p: &mut Planner) -> f64 {
    // From the end of the last label: a recording may stop while a tool still settles.
    let end = p.t;
    let u: f64 = p.uniform(0.0, 1.0);
    let post = 31.7 * u.powi(5);
    p.fidget(RIGHT, end, end + post);
    p.fidget(LEFT, end, end + post);
    end + post
}

/// G11: release what the left holds and move both tools to their end points.
fn g11(p: &mut Planner, b: &Bench) {
    let t0 = p.t;
    let t = p.hesitate(t0);
    if p.arms[RIGHT].holding() {
        p.release(RIGHT, t, 0.45);
    }
    let tr = p.release(LEFT, t, 0.5);
    let e1 = p.reach(
        LEFT,
        tr - 0.1,
        1.6,
        b.end_points[LEFT],
        Some(b.q_nominal[LEFT]),
        6e-3,
    );
    let e0 = p.reach(
        RIGHT,
        t + 0.2,
        1.6,
        b.end_points[RIGHT],
        Some(b.q_nominal[RIGHT]),
        6e-3,
    );
    let j0 = p.set_jaw(RIGHT, e0 - 0.4, 0.4, 0.2);
    let j1 = p.set_jaw(LEFT, e1 - 0.4, 0.4, 0.2);
    p.label(t0, e0.max(e1).max(j0).max(j1), "G11");
}

/// G1: the right tool picks up the needle lying on the pad at `needle`.
fn g1(p: &mut Planner, b: &Bench, needle: Vector3<f64>, left_ready: Option<Vector3<f64>>) {
    let t0 = p.t;
    let t = p.hesitate(t0);
    let hover = needle + Vector3::new(0.003, -0.002, 0.010);
    let t1 = p.reach(RIGHT, t, 1.3, hover, Some(b.q_nominal[RIGHT]), 2.5e-3);
    let open = p.style.jaw_open;
    p.set_jaw(RIGHT, t + 0.3 * (t1 - t), 0.5, open);
    let t1 = p.hesitate_short(t1);
    let t2 = p.reach(RIGHT, t1 - 0.08, 0.7, needle, None, 0.6e-3);
    let t3 = p.grasp(RIGHT, t2, NEEDLE_WIDTH);
    let t4 = p.reach_by(RIGHT, t3, 0.5, Vector3::new(0.0, 0.0, 0.006), 3e-3);
    let mut end = t4;
    if let Some(l) = left_ready {
        end = end.max(p.reach(LEFT, t + 0.4, 1.3, l, None, 4e-3));
    }
    p.label(t0, end, "G1");
}

/// G5: carry the needle to the centre; the left tool comes along.
fn g5(p: &mut Planner, right_to: Vector3<f64>, left_to: Vector3<f64>) {
    let t0 = p.t;
    let t = p.hesitate(t0);
    let a = p.reach(RIGHT, t, 1.4, right_to, None, 2.5e-3);
    let b = p.reach(LEFT, t + 0.15, 1.3, left_to, None, 3e-3);
    p.label(t0, a.max(b), "G5");
}

/// G8: the left tool steadies the needle while the right wrist turns and regrasps.
fn g8(p: &mut Planner, b: &Bench) {
    let t0 = p.t;
    let t = p.hesitate(t0);
    let near = p.arms[RIGHT].p + Vector3::new(-0.007, 0.001, -0.001);
    let t1 = p.reach(LEFT, t, 0.9, near, None, 0.7e-3);
    let t2 = p.grasp(LEFT, t1, NEEDLE_WIDTH);
    let t3 = p.release(RIGHT, t2 - 0.05, 0.45);
    let turn = UnitQuaternion::from_scaled_axis(Vector3::new(
        0.0,
        p.uniform(0.3, 0.8),
        p.uniform(-0.2, 0.2),
    ));
    let q = turn * b.q_nominal[RIGHT];
    let d = Vector3::new(p.uniform(0.001, 0.003), p.uniform(-0.001, 0.001), 0.001);
    let t4 = p.reach_by(RIGHT, t3, 0.6, d, 1.5e-3);
    let back = p.arms[RIGHT].p - d * 0.7;
    let t5 = p.reach(RIGHT, t4, 0.5, back, Some(q), 0.5e-3);
    let t6 = p.grasp(RIGHT, t5, NEEDLE_WIDTH);
    let t7 = p.release(LEFT, t6 - 0.05, 0.5);
    let t8 = p.reach_by(LEFT, t7, 0.6, Vector3::new(-0.008, 0.0, 0.004), 3e-3);
    p.label(t0, t8, "G8");
}

/// G4: the left tool brings the needle to `meet`, the right grasps it there, the left lets go. With
/// `drop`, the left opens before the right has closed and the needle falls (an error): returns false.
fn g4(p: &mut Planner, b: &Bench, meet: Vector3<f64>, drop: bool) -> bool {
    let t0 = p.t;
    let t = p.hesitate(t0);
    let t1 = p.reach(LEFT, t, 1.3, meet, Some(b.q_nominal[LEFT]), 1.5e-3);
    let receive = p.arms[LEFT].p + Vector3::new(0.006, 0.0, 0.001);
    let t2 = p.reach(
        RIGHT,
        t + 0.3,
        1.3,
        receive,
        Some(b.q_nominal[RIGHT]),
        0.6e-3,
    );
    let end = if drop {
        let tr = p.release(LEFT, t1.min(t2) - 0.2, 0.5);
        let tc = p.close_empty(RIGHT, t2);
        let tb = p.reach_by(LEFT, tr, 0.8, Vector3::new(-0.01, -0.003, 0.005), 4e-3);
        tc.max(tb)
    } else {
        let tg = p.grasp(RIGHT, t1.max(t2), NEEDLE_WIDTH);
        let tr = p.release(LEFT, tg - 0.05, 0.5);
        p.reach_by(LEFT, tr, 0.8, Vector3::new(-0.012, -0.003, 0.004), 4e-3)
    };
    p.label(t0, end, "G4");
    !drop
}

/// G6: the left tool grasps the needle tip at `tip`, the right lets go, the left draws the needle out along
/// its curve (about `center`, `axis`) and pulls the suture away in a long stroke towards `pull_dir`.
fn g6(
    p: &mut Planner,
    tip: Vector3<f64>,
    center: Vector3<f64>,
    axis: nalgebra::Unit<Vector3<f64>>,
    pull: Vector3<f64>,
    label: &str,
) {
    let t0 = p.t;
    let t = p.hesitate(t0);
    let t1 = p.reach(LEFT, t, 1.1, tip, None, 0.7e-3);
    let t2 = p.grasp(LEFT, t1, NEEDLE_WIDTH);
    let t3 = p.release(RIGHT, t2 - 0.05, 0.45);
    let back = Vector3::new(0.005, -0.002, 0.006);
    let tb = p.reach_by(RIGHT, t3, 0.6, back, 3e-3);
    let out = p.uniform(1.1, 1.5);
    let t4 = p.arc(LEFT, t2 + 0.1, 1.0, center, axis, out, 1);
    let t5 = p.hesitate_short(t4);
    let mut end = p.reach_by(LEFT, t5 - 0.1, 1.6, pull, 8e-3);
    if p.chance(0.3) {
        // A second stroke when there is more suture to draw through.
        let more = pull.normalize() * p.uniform(0.01, 0.02);
        end = p.reach_by(LEFT, end, 0.9, more, 8e-3);
    }
    p.label(t0, end.max(tb), label);
}

/// G9: the right tool grasps the suture near the tissue at `at` and pulls it tight.
fn g9(p: &mut Planner, at: Vector3<f64>) {
    let t0 = p.t;
    let t = p.hesitate(t0);
    let open = p.style.jaw_open * 0.7;
    let t1 = p.reach(RIGHT, t, 1.0, at, None, 1.0e-3);
    p.set_jaw(RIGHT, t + 0.2, 0.4, open);
    let t2 = p.grasp(RIGHT, t1, SUTURE_WIDTH);
    let t3 = p.reach_by(RIGHT, t2, 0.9, Vector3::new(0.015, -0.002, 0.015), 5e-3);
    let t4 = p.release(RIGHT, t3, 0.45);
    p.label(t0, t4, "G9");
}

/// G10: the left tool gives back some suture.
fn g10(p: &mut Planner) {
    let t0 = p.t;
    let t = p.hesitate(t0);
    let d = Vector3::new(p.uniform(0.01, 0.018), 0.0, -p.uniform(0.005, 0.01));
    let end = p.reach_by(LEFT, t, 1.2, d, 5e-3);
    p.label(t0, end, "G10");
}

/// G2: bring the needle so its tip rests on the entry point: grasp point `pg` of the needle, wrist `q`.
fn g2(p: &mut Planner, pg: Vector3<f64>, q: UnitQuaternion<f64>, left_to: Option<Vector3<f64>>) {
    let t0 = p.t;
    let t = p.hesitate(t0);
    let coarse = pg + Vector3::new(0.004, -0.002, 0.007);
    let t1 = p.reach(RIGHT, t, 1.2, coarse, Some(q), 2.5e-3);
    let t1 = p.hesitate_short(t1);
    // The fine approach is slow: the needle tip must land on the mark.
    let t2 = p.reach(RIGHT, t1 - 0.05, 1.0, pg, None, 0.3e-3);
    let mut end = t2;
    if let Some(l) = left_to {
        end = end.max(p.reach(LEFT, t + 0.2, 1.3, l, None, 3e-3));
    }
    p.label(t0, end, "G2");
}

/// G3: drive the needle about its centre; novices push in stages.
fn g3(p: &mut Planner, center: Vector3<f64>, axis: nalgebra::Unit<Vector3<f64>>, angle: f64) {
    let t0 = p.t;
    let t = p.hesitate(t0);
    let max_stages = 1 + (p.style.error_rate * 2.0).round() as usize;
    let stages = p.rng.gen_range(1..=max_stages);
    let end = p.arc(RIGHT, t, 2.2, center, axis, angle, stages);
    p.label(t0, end, "G3");
}

/// A failed insertion: part of the arc, then backing the needle out again (labelled G3).
fn g3_failed(
    p: &mut Planner,
    center: Vector3<f64>,
    axis: nalgebra::Unit<Vector3<f64>>,
    angle: f64,
) {
    let t0 = p.t;
    let t = p.hesitate(t0);
    let part = angle * p.uniform(0.25, 0.5);
    let t1 = p.arc(RIGHT, t, 1.0, center, axis, part, 1);
    let t1 = t1 + p.uniform(0.3, 1.0);
    let t2 = p.arc(RIGHT, t1, 0.8, center, axis, -part, 1);
    p.label(t0, t2, "G3");
}

/// Draw the per-trial unlabelled gap: rarely, the annotator leaves a hole between two gestures.
fn maybe_gap(p: &mut Planner, n_labels_hint: usize) {
    if p.chance(0.08) {
        let after = p.rng.gen_range(3..n_labels_hint.max(4));
        let gap = p.uniform(2.0, 5.0);
        p.gap_after = Some((after, gap));
    }
}

/// One suture throw's geometry: the curved needle's circle lies in the plane x–z across the incision.
#[derive(Debug, Clone, Copy)]
struct Throw {
    center: Vector3<f64>,
    /// Angle (in the x–z plane, from +x towards +z) of the entry point on the needle circle.
    entry: f64,
    /// Angle of the exit point.
    exit: f64,
}

impl Throw {
    fn point(&self, r: f64, angle: f64) -> Vector3<f64> {
        self.center + Vector3::new(r * angle.cos(), 0.0, r * angle.sin())
    }
}

/// Suturing: lead-in (G1 G5 G8), four throws of G2 G3 G6 G4 across an incision along y, ending G6 → G11;
/// with the variations real trials show.
pub fn suturing(p: &mut Planner, b: &Bench) -> f64 {
    let r = b.needle_radius;
    let x_inc = p.uniform(-0.004, 0.004);
    let y0 = p.uniform(-0.013, -0.008);
    let spacing = p.uniform(0.006, 0.009);
    let throws: Vec<Throw> = (0..5)
        .map(|k| {
            let y = y0 + spacing * k as f64 + p.uniform(-0.001, 0.001);
            // Bite depth 3–6 mm: the circle's centre sits r − depth above the surface.
            let zc = r - p.uniform(0.003, 0.006);
            let entry = -(zc / r).asin();
            Throw {
                center: Vector3::new(x_inc + p.uniform(-0.0008, 0.0008), y, zc),
                entry,
                exit: -PI - entry,
            }
        })
        .collect();
    let axis = Vector3::y_axis();
    // The needle is grasped about three quarters of the way back from its tip.
    let grasp_back = p.uniform(2.2, 2.5);
    maybe_gap(p, 19);
    pre_roll(p);

    let needle = Vector3::new(p.uniform(0.018, 0.032), y0 + p.uniform(-0.01, 0.02), 0.0015);
    // For the camera: the incision the throws cross, and the needle on the pad.
    p.props.needle = Some((r, grasp_back));
    p.props.marks.push(Mark::Incision {
        from: Vector3::new(x_inc, y0 - 0.006, 0.0),
        to: Vector3::new(x_inc, y0 + 4.0 * spacing + 0.006, 0.0),
    });
    p.needle_down(needle);
    let lead: f64 = p.uniform(0.0, 1.0);
    let centre_r = throws[0].center + Vector3::new(0.010, -0.002, 0.012);
    let centre_l = throws[0].center + Vector3::new(-0.014, 0.004, 0.008);
    // Lead-in: mostly G1 G5 G8; some surgeons skip moving to the centre or orienting the needle. (The
    // gesture durations are left as they were: docs/simulator-calibration.md says why.)
    g1(p, b, needle, None);
    if lead < 0.88 {
        g5(p, centre_r, centre_l);
    }
    if (0.06..0.97).contains(&lead) {
        g8(p, b);
    }
    let err = p.style.error_rate;
    for k in 0..4 {
        let th = throws[k];
        if p.chance(0.15 * err + 0.1 * p.style.extra_gestures) {
            g8(p, b);
        }
        let pg = th.point(r, th.entry + grasp_back);
        let exit_prep = th.point(r, th.exit) + Vector3::new(-0.01, -0.002, 0.012);
        g2(p, pg, b.q_nominal[RIGHT], Some(exit_prep));
        let angle = (th.entry - th.exit) + p.uniform(0.1, 0.3);
        if p.chance(0.1 * err) {
            g3_failed(p, th.center, axis, angle);
            g2(p, pg, b.q_nominal[RIGHT], None);
        }
        g3(p, th.center, axis, angle);
        let tip = th.point(r, th.entry - angle) + Vector3::new(0.0015, 0.0, 0.0005);
        let pull = Vector3::new(
            -p.uniform(0.03, 0.05),
            p.uniform(-0.01, 0.01),
            p.uniform(0.02, 0.035),
        );
        g6(p, tip, th.center, axis, pull, "G6");
        if p.chance(0.3 * p.style.extra_gestures + 0.03) {
            let at = th.point(r, th.exit) + Vector3::new(0.0, 0.0, 0.003);
            g9(p, at);
        }
        if p.chance(0.04 * err) {
            g10(p);
        }
        // The last throw ends G6 → G11 in nearly every real trial: the 16th surgeme (G4) rarely occurs.
        if k < 3 || p.chance(0.1) {
            let next = throws[k + 1];
            let meet =
                Vector3::new(x_inc - 0.004, next.center.y - 0.002, 0.024) + p.gauss_vec(0.0015);
            let drop = p.chance(0.06 * err);
            if !g4(p, b, meet, drop) {
                // The needle fell onto the pad: pick it up again and re-orient it.
                let fallen = Vector3::new(
                    meet.x + p.uniform(-0.006, 0.006),
                    meet.y + p.uniform(-0.006, 0.006),
                    0.0015,
                );
                p.needle_down(fallen);
                g1(p, b, fallen, None);
                g8(p, b);
            }
        }
    }
    g11(p, b);
    post_roll(p)
}

/// Radius of a needle-passing ring (m), as the camera draws it.
const RING_RADIUS: f64 = 0.004;

/// Needle passing: the needle passes through four rings from right to left; each pass is G2 G3 G6 G4.
pub fn needle_passing(p: &mut Planner, b: &Bench) -> f64 {
    let r = b.needle_radius;
    let rings: Vec<Vector3<f64>> = (0..4)
        .map(|k| {
            Vector3::new(
                0.03 - 0.02 * k as f64 + p.uniform(-0.002, 0.002),
                0.004 * ((k as f64) * 1.3).sin() + p.uniform(-0.002, 0.002),
                0.018 + p.uniform(-0.002, 0.002),
            )
        })
        .collect();
    // The needle's circle lies in the horizontal plane through the ring; it passes the ring moving +y,
    // i.e. rotating about −z. The ring point is at angle π on the circle.
    let axis = -Vector3::z_axis();
    let grasp_back = p.uniform(1.9, 2.3);
    maybe_gap(p, 19);
    pre_roll(p);
    let needle = Vector3::new(p.uniform(0.03, 0.045), p.uniform(-0.025, -0.01), 0.0015);
    // For the camera: the rings and the needle on the pad.
    p.props.needle = Some((r, grasp_back));
    p.props.marks.extend(rings.iter().map(|&center| Mark::Ring {
        center,
        radius: RING_RADIUS,
    }));
    p.needle_down(needle);
    g1(p, b, needle, None);
    let start = rings[0] + Vector3::new(r + 0.01, -0.012, 0.004);
    let lead: f64 = p.uniform(0.0, 1.0);
    if lead < 0.85 {
        g5(p, start, rings[0] + Vector3::new(-0.012, 0.012, 0.0));
    }
    if lead > 0.1 {
        g8(p, b);
    }
    let err = p.style.error_rate;
    for (k, ring) in rings.iter().enumerate() {
        let center = ring + Vector3::new(r, 0.0, 0.0);
        let pt = |a: f64| center + Vector3::new(r * a.cos(), r * a.sin(), 0.0);
        let before = p.uniform(0.45, 0.65);
        let tip0 = PI + before;
        if p.chance(0.1 * err + 0.05 * p.style.extra_gestures) {
            g8(p, b);
        }
        let pg = pt(tip0 + grasp_back);
        g2(
            p,
            pg,
            b.q_nominal[RIGHT],
            Some(ring + Vector3::new(-0.012, 0.014, 0.004)),
        );
        let angle = before + p.uniform(0.5, 0.8);
        if p.chance(0.1 * err) {
            // Missed the ring: back out and try again.
            g3_failed(p, center, axis, angle);
            g2(p, pg, b.q_nominal[RIGHT], None);
        }
        g3(p, center, axis, angle);
        let tip = pt(tip0 - angle) + Vector3::new(-0.001, 0.0015, 0.0);
        let pull = Vector3::new(
            -p.uniform(0.01, 0.02),
            p.uniform(0.015, 0.03),
            p.uniform(0.008, 0.015),
        );
        g6(p, tip, center, axis, pull, "G6");
        if k < 3 || p.chance(0.1) {
            let target = if k < 3 { rings[k + 1] } else { *ring };
            let meet = target + Vector3::new(0.018, -0.016, 0.006) + p.gauss_vec(0.0015);
            let drop = p.chance(0.05 * err);
            if !g4(p, b, meet, drop) {
                let fallen = Vector3::new(
                    meet.x + p.uniform(-0.006, 0.006),
                    meet.y + p.uniform(-0.006, 0.006),
                    0.0015,
                );
                p.needle_down(fallen);
                g1(p, b, fallen, None);
                g8(p, b);
            }
        }
    }
    g11(p, b);
    post_roll(p)
}

/// Knot tying: pick up the suture (G1), take it with the left hand (G12), wrap a C loop around the right tool
/// (G13), reach for the short tail with the right (G14), pull both ways (G15); some surgeons throw a second
/// loop; novices repeat failed loops and grasps; end G11.
pub fn knot_tying(p: &mut Planner, b: &Bench) -> f64 {
    let anchor = Vector3::new(p.uniform(-0.004, 0.004), p.uniform(-0.004, 0.004), 0.004);
    let strand = anchor + Vector3::new(p.uniform(0.015, 0.025), p.uniform(-0.012, 0.0), -0.0025);
    let tail = anchor + Vector3::new(-p.uniform(0.008, 0.014), p.uniform(-0.008, 0.0), -0.0025);
    p.props.suture = Some(Suture {
        anchor,
        strand,
        tail,
    });
    let err = p.style.error_rate;
    maybe_gap(p, 6);
    pre_roll(p);
    // G1: the right tool picks up the long strand and lifts it towards the centre. The paces bring the
    // experts' median gesture durations to the real ones (JIGSAWS knot tying, experts: G1 2.7 s, G12 4.4 s,
    // G13 2.9 s, G15 4.9 s; docs/simulator-calibration.md).
    p.pace = 0.6;
    {
        let t0 = p.t;
        let t = p.hesitate(t0);
        let open = p.style.jaw_open;
        let t1 = p.reach(
            RIGHT,
            t,
            1.3,
            strand + Vector3::new(0.002, -0.002, 0.009),
            Some(b.q_nominal[RIGHT]),
            2.5e-3,
        );
        p.set_jaw(RIGHT, t + 0.3 * (t1 - t), 0.5, open);
        let t2 = p.reach(RIGHT, t1 - 0.08, 0.6, strand, None, 0.8e-3);
        let t3 = p.grasp(RIGHT, t2, SUTURE_WIDTH);
        let t4 = p.reach(
            RIGHT,
            t3,
            1.0,
            anchor + Vector3::new(0.008, 0.004, 0.016),
            None,
            3e-3,
        );
        p.label(t0, t4, "G1");
    }
    // Real knot-tying trials throw two loops (JIGSAWS: 2.08 G13 and 2.03 G15 per trial), a few only one.
    let loops = if p.chance(0.9) { 2 } else { 1 };
    // Where the left tool finds the strand: in the right tool's jaws, or on the pad after a drop.
    let mut strand_at: Option<Vector3<f64>> = None;
    let mut need_g12 = true;
    let mut l = 0;
    let mut attempts = 0;
    while l < loops && attempts < 5 {
        attempts += 1;
        if need_g12 {
            // G12: the left tool takes the strand (from the right tool, or from the pad).
            p.pace = 1.45;
            let t0 = p.t;
            let t = p.hesitate(t0);
            let at = strand_at.unwrap_or(p.arms[RIGHT].p + Vector3::new(-0.006, 0.002, 0.0));
            let open = p.style.jaw_open;
            let t1 = p.reach(LEFT, t, 1.3, at, None, 0.8e-3);
            p.set_jaw(LEFT, t + 0.2, 0.4, open);
            let t2 = p.grasp(LEFT, t1, SUTURE_WIDTH);
            let mut end = p.reach_by(LEFT, t2, 0.7, Vector3::new(-0.008, 0.0, 0.006), 3e-3);
            if p.arms[RIGHT].holding() && strand_at.is_none() {
                end = end.max(p.release(RIGHT, t2 - 0.05, 0.5));
            }
            p.label(t0, end, "G12");
            need_g12 = false;
        }
        // G13: the left tool circles the right tool's jaws, wrapping the strand into a C loop.
        p.pace = 0.55;
        {
            let t0 = p.t;
            let t = p.hesitate(t0);
            let hub = anchor + Vector3::new(0.004, 0.0, 0.014) + p.gauss_vec(0.001);
            let t1 = p.reach(RIGHT, t, 0.9, hub, None, 2e-3);
            let radius = p.uniform(0.008, 0.012);
            let start = p.arms[RIGHT].p + Vector3::new(-radius, 0.0, 0.003);
            let t2 = p.reach(LEFT, t, 1.0, start, None, 1.5e-3);
            let tilt = Vector3::new(p.uniform(-0.2, 0.2), p.uniform(-0.2, 0.2), 1.0);
            let axis = nalgebra::Unit::new_normalize(tilt);
            let around = p.uniform(5.0, 6.3);
            let stages = p.rng.gen_range(1..=1 + err.round() as usize);
            let centre = p.arms[RIGHT].p + Vector3::new(0.0, 0.0, 0.003);
            let t3 = p.arc(LEFT, t1.max(t2), 2.8, centre, axis, around, stages);
            p.label(t0, t3, "G13");
        }
        if p.chance(0.1 * err) {
            // The loop slipped off the jaws: make it again.
            continue;
        }
        // G14: the right tool, with the loop around it, reaches for the short tail.
        {
            let t0 = p.t;
            let t = p.hesitate(t0);
            let open = p.style.jaw_open * 0.8;
            p.set_jaw(RIGHT, t, 0.4, open);
            let t1 = p.reach(
                RIGHT,
                t,
                1.4,
                tail + Vector3::new(0.001, 0.0, 0.001),
                None,
                0.8e-3,
            );
            let t1 = if p.chance(0.15 * err) {
                // Missed the tail: close on nothing, open, try again.
                let tm = p.close_empty(RIGHT, t1);
                let to = p.set_jaw(RIGHT, tm, 0.3, open);
                p.reach(RIGHT, to, 0.6, tail, None, 0.6e-3)
            } else {
                t1
            };
            let t2 = p.grasp(RIGHT, t1, SUTURE_WIDTH);
            p.label(t0, t2, "G14");
        }
        // G15: pull both ends apart to tighten the knot, with a final tug.
        p.pace = 1.9;
        {
            let t0 = p.t;
            let t = p.hesitate(t0);
            let rpull = Vector3::new(
                p.uniform(0.025, 0.04),
                p.uniform(-0.006, 0.006),
                p.uniform(0.01, 0.02),
            );
            let lpull = Vector3::new(
                -p.uniform(0.025, 0.04),
                p.uniform(-0.006, 0.006),
                p.uniform(0.01, 0.02),
            );
            let a = p.reach_by(RIGHT, t, 1.5, rpull, 6e-3);
            let c = p.reach_by(LEFT, t + 0.05, 1.5, lpull, 6e-3);
            let tug = p.uniform(0.003, 0.006);
            let mut a = p.reach_by(RIGHT, a, 0.4, Vector3::new(tug, 0.0, 0.0), 3e-3);
            let c = p.reach_by(LEFT, c, 0.4, Vector3::new(-tug, 0.0, 0.0), 3e-3);
            l += 1;
            strand_at = None;
            if l < loops {
                // For the second throw the right lets go of the tail; the left keeps the strand unless it
                // slips out (then it is picked up from the pad in G12).
                a = p.release(RIGHT, a, 0.4);
                if p.chance(0.15 * err) {
                    let dropped = p.release(LEFT, c, 0.5);
                    a = a.max(dropped);
                    let pl = p.arms[LEFT].p;
                    strand_at = Some(Vector3::new(pl.x, pl.y, 0.0015));
                    p.strand_down(Vector3::new(pl.x, pl.y, 0.0015));
                    need_g12 = true;
                }
            }
            p.label(t0, a.max(c), "G15");
        }
        if l < loops {
            // Between the throws real surgeons take the strand again with the left hand (a G12 per loop:
            // JIGSAWS knot tying has 2.0 G12 per expert trial), often after the right tool has picked it up
            // once more (an extra G14 in 0.6–1 of the trials per level).
            if p.chance(0.7) {
                let t0 = p.t;
                let t = p.hesitate(t0);
                let open = p.style.jaw_open * 0.8;
                p.set_jaw(RIGHT, t, 0.4, open);
                let at = p.arms[LEFT].p + Vector3::new(0.008, 0.002, -0.002);
                let t1 = p.reach(RIGHT, t, 1.0, at, None, 0.8e-3);
                let t2 = p.grasp(RIGHT, t1, SUTURE_WIDTH);
                p.label(t0, t2, "G14");
            }
            need_g12 = true;
        }
    }
    // Real knot-tying experts take 2.8 s (median) for the closing G11 (JIGSAWS).
    p.pace = 1.2;
    g11(p, b);
    post_roll(p)
}
