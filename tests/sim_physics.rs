//! Physical sanity of the simulated sessions: velocities are derivatives of positions, masters drive slaves
//! through the 3:1 motion scale, the force sensor's resolution and range hold, the force-state ground truth
//! obeys paper 001's bounds, skill shows in how the motion is made, and the surgeme ground truth looks like
//! real JIGSAWS transcriptions (METHODS.md).

use nalgebra::{UnitQuaternion, Vector3};
use surgemark::annotate::{SURGEME_TRACK, Segment, TrackKind};
use surgemark::session::{Arm, Session, Skill, Stream};
use surgemark::simulate::{self, Simulated, Task, TrialSpec, force_track, protocol};

/// Kinematics and ground truth only (the endoscope frames have no physics to check; tests/sim_camera.rs
/// shows they leave the streams unchanged).
fn sim(seed: u64, task: Task, surgeon: &str, n: u32) -> Simulated {
    simulate::simulate_kinematics(&TrialSpec {
        id: format!("{}_{surgeon}_{n:03}", task.name()),
        task,
        surgeon: protocol::surgeon(seed, surgeon),
        seed,
        start_ns: 1_709_542_800_000_000_000,
    })
}

fn vec3(s: &Stream, prefix: &str, i: usize) -> Vector3<f64> {
    let c = |a: &str| s.channel(&format!("{prefix}.{a}")).unwrap().values[i];
    Vector3::new(c("x"), c("y"), c("z"))
}

fn quat(s: &Stream, i: usize) -> UnitQuaternion<f64> {
    let c = |a: &str| s.channel(&format!("pose.orientation.{a}")).unwrap().values[i];
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(c("w"), c("x"), c("y"), c("z")))
}

/// RMS of (central difference of position − reported velocity) relative to the RMS velocity.
fn derivative_error(s: &Session, arm: Arm) -> (f64, f64) {
    let cp = s.stream(&format!("/{arm}/measured_cp")).unwrap();
    let cv = s.stream(&format!("/{arm}/measured_cv")).unwrap();
    let (mut e, mut n, mut ew, mut nw) = (0.0, 0.0, 0.0, 0.0);
    for i in 1..cp.len() - 1 {
        let h = (cp.timestamps[i + 1] - cp.timestamps[i - 1]) as f64 * 1e-9;
        let fd = (vec3(cp, "pose.position", i + 1) - vec3(cp, "pose.position", i - 1)) / h;
        let v = vec3(cv, "twist.linear", i);
        e += (fd - v).norm_squared();
        n += v.norm_squared();
        let dq = quat(cp, i + 1) * quat(cp, i - 1).inverse();
        let w_fd = dq.scaled_axis() / h;
        let w = vec3(cv, "twist.angular", i);
        ew += (w_fd - w).norm_squared();
        nw += w.norm_squared();
    }
    ((e / n).sqrt(), (ew / nw).sqrt())
}

fn speeds(s: &Session, topic: &str) -> Vec<f64> {
    let cv = s.stream(topic).unwrap();
    (0..cv.len())
        .map(|i| vec3(cv, "twist.linear", i).norm())
        .collect()
}

fn pearson(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

#[test]
fn velocity_is_the_derivative_of_position() {
    let k = sim(2, Task::Suturing, "I1", 1);
    // At 30 Hz the central difference itself errs on fast reaches and, on the masters, on the operator's
    // ≈ 10 Hz tremor (the difference quotient of a 10 Hz sine sampled at 30 Hz has 41 % of its amplitude).
    // A sign, scale or timing error in the velocity would give errors near or above 1.
    for (arm, tol) in [
        (Arm::PSM1, 0.12),
        (Arm::PSM2, 0.12),
        (Arm::MTML, 0.25),
        (Arm::MTMR, 0.25),
    ] {
        let (lin, ang) = derivative_error(&k.session, arm);
        assert!(
            lin < tol,
            "{arm}: linear velocity vs d/dt position, relative RMS error {lin}"
        );
        assert!(
            ang < 0.25,
            "{arm}: angular velocity vs d/dt orientation, relative RMS error {ang}"
        );
    }
    let f = sim(2, Task::ReconstructiveSuturing, "R1", 1);
    for arm in [Arm::PSM1, Arm::PSM2] {
        let (lin, ang) = derivative_error(&f.session, arm);
        assert!(lin < 0.1, "{arm} at 200 Hz: relative RMS error {lin}");
        assert!(
            ang < 0.15,
            "{arm} at 200 Hz: angular relative RMS error {ang}"
        );
    }
}

#[test]
fn masters_drive_slaves_through_the_motion_scale() {
    let k = sim(2, Task::NeedlePassing, "E2", 1);
    for (m, s) in [
        ("/MTMR/measured_cv", "/PSM1/measured_cv"),
        ("/MTML/measured_cv", "/PSM2/measured_cv"),
    ] {
        let vm = speeds(&k.session, m);
        let vs = speeds(&k.session, s);
        let r = pearson(&vm, &vs);
        assert!(r > 0.95, "{m} vs {s}: speed correlation {r}");
        let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
        let ratio = rms(&vm) / rms(&vs);
        assert!(
            (2.7..3.3).contains(&ratio),
            "{m}/{s} speed ratio {ratio}, motion scale is 3"
        );
        // The right master drives the right slave, not the left one.
        let cross = pearson(
            &vm,
            &speeds(
                &k.session,
                if s.contains("PSM1") {
                    "/PSM2/measured_cv"
                } else {
                    "/PSM1/measured_cv"
                },
            ),
        );
        assert!(cross < r - 0.3, "{m}: cross correlation {cross} vs own {r}");
    }
}

fn forces(s: &Session, arm: Arm) -> (Vec<i64>, Vec<Vector3<f64>>) {
    let cf = s.stream(&format!("/{arm}/body/measured_cf")).unwrap();
    (
        cf.timestamps.clone(),
        (0..cf.len()).map(|i| vec3(cf, "wrench.force", i)).collect(),
    )
}

fn in_segment(seg: &Segment, ts: &[i64]) -> std::ops::Range<usize> {
    ts.partition_point(|&t| t < seg.start_ns)..ts.partition_point(|&t| t < seg.end_ns)
}

#[test]
fn force_sensor_and_force_state_ground_truth() {
    let mut light_contacts = 0;
    let mut slow_free = 0;
    let mut tractions = 0;
    for n in 1..=4 {
        let f = sim(
            4,
            Task::ReconstructiveSuturing,
            ["R1", "R2", "R3", "R4"][n as usize - 1],
            n,
        );
        for arm in [Arm::PSM1, Arm::PSM2] {
            let (ts, fs) = forces(&f.session, arm);
            for v in &fs {
                for a in 0..3 {
                    assert!(v[a].abs() <= 10.0, "range ±10 N: {}", v[a]);
                    let q = v[a] * 100.0;
                    assert!((q - q.round()).abs() < 1e-6, "0.01 N resolution: {}", v[a]);
                }
            }
            let track = f.annotation.track(&force_track(arm)).unwrap();
            assert_eq!(track.kind, TrackKind::ForceState);
            assert!(track.check().is_ok());
            // The states cover the whole recording without holes.
            assert_eq!(track.segments[0].start_ns, ts[0]);
            assert!(
                track
                    .segments
                    .windows(2)
                    .all(|w| w[0].end_ns == w[1].start_ns)
            );
            assert!(track.segments.last().unwrap().end_ns > *ts.last().unwrap());
            let cv = f.session.stream(&format!("/{arm}/measured_cv")).unwrap();
            for seg in &track.segments {
                let r = in_segment(seg, &ts);
                let norms: Vec<f64> = fs[r.clone()].iter().map(|v| v.norm()).collect();
                let max = norms.iter().cloned().fold(0.0, f64::max);
                let min = norms.iter().cloned().fold(f64::INFINITY, f64::min);
                let speed: f64 = r
                    .clone()
                    .map(|i| vec3(cv, "twist.linear", i).norm())
                    .sum::<f64>()
                    / r.len() as f64;
                match seg.label.as_str() {
                    "interaction" => {
                        assert!(max <= 1.0, "interaction ≤ 1 N, got {max}");
                        if max < 0.25 {
                            light_contacts += 1;
                        }
                    }
                    "thread_traction" => {
                        assert!(min >= 5.0, "thread traction ≥ 5 N, got {min}");
                        tractions += 1;
                    }
                    "idle" => {
                        assert!(max <= 0.12, "idle is near-zero force, got {max}");
                        assert!(speed < 0.003, "idle is still, mean speed {speed}");
                    }
                    "free_motion" => {
                        // Half-second stretches of free motion slower than 3 mm/s: a speed threshold would call
                        // them idle.
                        let v: Vec<f64> = r
                            .clone()
                            .map(|i| vec3(cv, "twist.linear", i).norm())
                            .collect();
                        slow_free += v
                            .chunks_exact(100)
                            .filter(|w| w.iter().sum::<f64>() / 100.0 < 0.003)
                            .count();
                    }
                    other => panic!("label {other} is not a force state"),
                }
            }
        }
    }
    assert!(
        tractions >= 4,
        "every stitch ends in thread traction: {tractions}"
    );
    // The hard cases are there: light contacts and slow motion that looks idle.
    assert!(light_contacts > 0, "no light contact in 4 sessions");
    assert!(slow_free > 0, "no slow free motion in 4 sessions");
}

#[test]
fn skill_shows_in_speed_and_path() {
    let mut dur = [0.0; 3];
    let mut path = [0.0; 3];
    let trials = 3;
    for (k, (skill, who)) in [
        (Skill::Expert, "E1"),
        (Skill::Intermediate, "I1"),
        (Skill::Novice, "N1"),
    ]
    .into_iter()
    .enumerate()
    {
        for n in 1..=trials {
            let s = sim(9, Task::Suturing, who, n);
            assert_eq!(s.session.meta.skill, Some(skill));
            let t = s.annotation.track(SURGEME_TRACK).unwrap();
            // Duration of the labelled task, and the right tool's path length over it.
            let (a, b) = (t.segments[0].start_ns, t.segments.last().unwrap().end_ns);
            dur[k] += (b - a) as f64 * 1e-9 / trials as f64;
            let cp = s.session.stream("/PSM1/measured_cp").unwrap();
            let r = cp.timestamps.partition_point(|&x| x < a)
                ..cp.timestamps.partition_point(|&x| x < b);
            let mut l = 0.0;
            for i in r.start + 1..r.end {
                l += (vec3(cp, "pose.position", i) - vec3(cp, "pose.position", i - 1)).norm();
            }
            path[k] += l / trials as f64;
        }
    }
    assert!(
        dur[0] < dur[1] && dur[1] < dur[2],
        "durations expert < intermediate < novice: {dur:?}"
    );
    assert!(dur[2] > 1.5 * dur[0], "novices take much longer: {dur:?}");
    assert!(
        path[0] < path[2],
        "experts move more economically: {path:?}"
    );
}

#[test]
fn surgeme_ground_truth_looks_like_jigsaws() {
    let mut counts = Vec::new();
    let mut off_template = 0;
    for (i, who) in [
        "E1", "E2", "I1", "I2", "N1", "N2", "N3", "N1", "N2", "I3", "E3", "N3",
    ]
    .iter()
    .enumerate()
    {
        let s = sim(21, Task::Suturing, who, i as u32);
        let t = s.annotation.track(SURGEME_TRACK).unwrap();
        assert_eq!(t.vocabulary, "jigsaws");
        assert!(t.check().is_ok());
        let labels: Vec<&str> = t.segments.iter().map(|s| s.label.as_str()).collect();
        assert_eq!(labels.first(), Some(&"G1"), "{labels:?}");
        assert_eq!(labels.last(), Some(&"G11"), "{labels:?}");
        assert!(
            labels.iter().all(|l| l.starts_with('G')
                && l[1..].parse::<u32>().is_ok_and(|k| (1..=15).contains(&k)))
        );
        counts.push(labels.len());
        let template: Vec<&str> = ["G1", "G5", "G8"]
            .into_iter()
            .chain(
                std::iter::repeat_n(["G2", "G3", "G6", "G4"], 4)
                    .flatten()
                    .take(15),
            )
            .chain(["G11"])
            .collect();
        if labels != template {
            off_template += 1;
        }
        // Labelling starts late and ends before the recording does (within what real trials show).
        let ts = &s.session.stream("/PSM1/measured_cp").unwrap().timestamps;
        let lead = (t.segments[0].start_ns - ts[0]) as f64 * 1e-9;
        let tail = (ts.last().unwrap() - t.segments.last().unwrap().end_ns) as f64 * 1e-9;
        assert!((0.0..=8.0).contains(&lead), "labelling starts at {lead} s");
        assert!(
            (-0.1..=32.0).contains(&tail),
            "labelling ends {tail} s before the end"
        );
    }
    assert!(
        counts.iter().all(|&n| (17..=29).contains(&n)),
        "segment counts {counts:?}"
    );
    assert!(
        off_template >= 3,
        "trials should not all follow the template ({off_template} of 12 do not)"
    );
    for task in [Task::KnotTying, Task::NeedlePassing] {
        let s = sim(21, task, "I2", 1);
        let labels: Vec<&str> = s.annotation.tracks[0]
            .segments
            .iter()
            .map(|s| s.label.as_str())
            .collect();
        assert_eq!(labels.first(), Some(&"G1"));
        assert_eq!(labels.last(), Some(&"G11"));
        let allowed: &[&str] = match task {
            Task::KnotTying => &["G1", "G11", "G12", "G13", "G14", "G15"],
            _ => &["G1", "G2", "G3", "G4", "G5", "G6", "G8", "G11"],
        };
        assert!(
            labels.iter().all(|l| allowed.contains(l)),
            "{}: {labels:?}",
            task.name()
        );
    }
}
