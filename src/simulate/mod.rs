//! The session simulator: deterministic for a seed, physically plausible, and always marked as simulated.
//!
//! - da Vinci bench-top trials (suturing, needle passing, knot tying) at 30 Hz: patient-side tools PSM1
//!   (right hand) and PSM2 (left hand) and the masters MTMR / MTML that drive them, with the surgeme ground
//!   truth in the JIGSAWS vocabulary ([`tasks`]).
//! - dVRK reconstructive-suturing sessions at 200 Hz: PSM1 and PSM2 position, velocity and tool-tip force with
//!   the force-state ground truth ([`force`]).
//!
//! Motion is planned as minimum-jerk submovements shaped by each simulated surgeon's style ([`plan`],
//! [`surgeon`]) and evaluated analytically ([`motion`]), so every velocity is the derivative of its position.
//! The masters are the slaves seen through the motion scale (3:1), a fixed frame rotation and a 30 ms
//! teleoperation lag, plus the operator's physiological tremor, which reaches the patient side only scaled and
//! filtered. [`protocol`] writes whole datasets (MCAP + ground-truth annotation files + manifest).
//!
//! Every session also gets a simulated endoscope ([`camera`]): JPEG frames at 10 Hz on
//! `/endoscope/left/image_raw/compressed`, drawn from the recorded PSM poses and jaws through a fixed virtual
//! pinhole camera, each captioned `SIMULATED`.

pub mod calibration;
pub mod camera;
pub mod force;
pub mod motion;
pub mod plan;
pub mod protocol;
pub mod surgeon;
pub mod tasks;

use crate::annotate::{Annotation, Segment, Track, TrackKind};
use crate::session::{Arm, Channel, Session, SessionMeta, Stream};
use motion::{JawSample, ToolMotion, ToolSamples, Tremor};
use nalgebra::{UnitQuaternion, Vector3};
use plan::{ArmPlan, LEFT, Label, Planner, RIGHT};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::f64::consts::TAU;
use surgeon::Surgeon;

/// Version of the simulator's output: bump when the same seed gives different data. Version 3 added the
/// endoscope camera stream; its kinematics and ground truth are those of version 2, bit for bit.
pub const SIMULATOR_VERSION: &str = "3";

/// Annotator name of the ground truth the simulator writes: files are `<id>.simulator.annotation.json`.
pub const GROUND_TRUTH_ANNOTATOR: &str = "simulator";

pub use crate::annotate::model::{FORCE_TRACK, SURGEME_TRACK};

/// Name of the force-state track of one arm (vocabulary `force_states`): PSM1's states are the session's
/// main force-state track [`FORCE_TRACK`] (`force_states`, as paper 001 reports PSM1), PSM2's are
/// `force_states PSM2`.
pub fn force_track(arm: Arm) -> String {
    if arm == Arm::PSM1 {
        FORCE_TRACK.to_string()
    } else {
        format!("{FORCE_TRACK} {arm}")
    }
}

/// An independent, reproducible random stream for `(seed, label)`.
pub fn rng_for(seed: u64, label: &str) -> ChaCha8Rng {
    let mut h = Sha256::new();
    h.update(b"surgemark-simulate/");
    h.update(seed.to_le_bytes());
    h.update(label.as_bytes());
    ChaCha8Rng::from_seed(h.finalize().into())
}

/// Standard normal variate (Box–Muller).
pub(crate) fn normal(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = 1.0 - rng.r#gen::<f64>();
    let u2: f64 = rng.r#gen::<f64>();
    (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
}

/// Standard normal variate truncated to ±`limit` (resampled), for noise with a hard bound.
pub(crate) fn normal_truncated(rng: &mut ChaCha8Rng, limit: f64) -> f64 {
    loop {
        let x = normal(rng);
        if x.abs() <= limit {
            return x;
        }
    }
}

pub(crate) fn uniform(rng: &mut ChaCha8Rng, a: f64, b: f64) -> f64 {
    a + (b - a) * rng.r#gen::<f64>()
}

/// Simulated tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    Suturing,
    KnotTying,
    NeedlePassing,
    /// dVRK reconstructive suturing with force sensing (paper 001).
    ReconstructiveSuturing,
}

impl Task {
    /// The JIGSAWS bench-top tasks.
    pub const KINEMATIC: [Task; 3] = [Task::Suturing, Task::KnotTying, Task::NeedlePassing];

    pub fn name(self) -> &'static str {
        match self {
            Task::Suturing => "suturing",
            Task::KnotTying => "knot_tying",
            Task::NeedlePassing => "needle_passing",
            Task::ReconstructiveSuturing => "reconstructive_suturing",
        }
    }

    pub fn parse(s: &str) -> Option<Task> {
        [
            Task::Suturing,
            Task::KnotTying,
            Task::NeedlePassing,
            Task::ReconstructiveSuturing,
        ]
        .into_iter()
        .find(|t| t.name() == s)
    }

    /// Sampling rate of this task's recordings.
    pub fn rate_hz(self) -> f64 {
        match self {
            Task::ReconstructiveSuturing => 200.0,
            _ => 30.0,
        }
    }
}

/// What to simulate: one trial of `task` by `surgeon`.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialSpec {
    pub id: String,
    pub task: Task,
    pub surgeon: Surgeon,
    /// Dataset seed; the trial's own random streams are derived from it and `id`.
    pub seed: u64,
    /// Wall-clock time of the first sample (ns since the Unix epoch).
    pub start_ns: i64,
}

/// A simulated session and its ground truth (not yet written; `content_hash` is empty until then).
#[derive(Debug, Clone, PartialEq)]
pub struct Simulated {
    pub session: Session,
    pub annotation: Annotation,
}

/// Simulate one trial, with its endoscope image stream.
pub fn simulate(spec: &TrialSpec) -> Simulated {
    match spec.task {
        Task::ReconstructiveSuturing => force_session(spec, true),
        _ => kinematic_trial(spec, true),
    }
}

/// The same trial without the endoscope image stream: the same streams and ground truth as [`simulate`], bit
/// for bit, at a fraction of the cost (for statistics and learning that never look at the pictures).
pub fn simulate_kinematics(spec: &TrialSpec) -> Simulated {
    match spec.task {
        Task::ReconstructiveSuturing => force_session(spec, false),
        _ => kinematic_trial(spec, false),
    }
}

/// Add the simulated endoscope to a session: PSM1's and PSM2's recorded poses (and jaws, when the session has
/// `jaw/measured_js` streams; else the planned jaws) drawn with the task's `props`.
fn add_endoscope(
    session: &mut Session,
    motions: [&ToolMotion; 2],
    props: &camera::Props,
    start_ns: i64,
) {
    let mut warnings = Vec::new();
    let stream = {
        let pose = |arm: Arm| session.stream(&format!("/{arm}/measured_cp"));
        let jaw = |arm: Arm| session.stream(&format!("/{arm}/jaw/measured_js"));
        let (Some(p1), Some(p2)) = (pose(Arm::PSM1), pose(Arm::PSM2)) else {
            session.meta.warnings.push(
                "simulated endoscope: no PSM1 and PSM2 poses to draw; no image stream".into(),
            );
            return;
        };
        camera::endoscope_stream(
            [
                camera::ToolInput {
                    pose: p1,
                    jaw: jaw(Arm::PSM1),
                    motion: motions[0],
                },
                camera::ToolInput {
                    pose: p2,
                    jaw: jaw(Arm::PSM2),
                    motion: motions[1],
                },
            ],
            props,
            start_ns,
            &mut warnings,
        )
    };
    session.meta.warnings.extend(warnings);
    session.images.push(stream);
}

/// Teleoperation: slave displacement = master displacement / MOTION_SCALE.
const MOTION_SCALE: f64 = 3.0;
/// The slave follows the master this much later (s).
const TELEOP_LAG: f64 = 0.03;
/// Attenuation of tremor by the da Vinci's tremor filter (on top of the motion scale).
const TREMOR_FILTER: f64 = 0.4;

fn meta(spec: &TrialSpec) -> SessionMeta {
    SessionMeta {
        id: spec.id.clone(),
        task: Some(spec.task.name().to_string()),
        surgeon: Some(spec.surgeon.id.clone()),
        skill: Some(spec.surgeon.skill),
        simulated: true,
        ..Default::default()
    }
}

/// The operator's physiological tremor at the master (8–12 Hz, RMS `rms` metres).
fn draw_tremor(rng: &mut ChaCha8Rng, rms: f64) -> Tremor {
    let n = 3;
    // RMS of a sum of sinusoids of amplitudes a_i is sqrt(Σ a_i² / 2).
    let a = rms * (2.0 / n as f64).sqrt();
    let components = (0..n)
        .map(|_| {
            let d = Vector3::new(normal(rng), normal(rng), normal(rng)).normalize();
            (d * a, uniform(rng, 8.0, 12.0), uniform(rng, 0.0, TAU))
        })
        .collect();
    Tremor {
        components,
        envelope_hz: uniform(rng, 0.1, 0.4),
        envelope_depth: uniform(rng, 0.3, 0.6),
        envelope_phase: uniform(rng, 0.0, TAU),
    }
}

/// Storage resolution of the written values, as binary grids (value = k · 2^−bits) finer than what the
/// instruments resolve: position 2^−20 m (0.95 µm), orientation 2^−24, linear velocity 2^−16 m/s
/// (15 µm/s), angular velocity 2^−14 rad/s, jaw angle 2^−16 rad. On a binary grid the low mantissa bits are
/// zero, so the recordings compress like real sensor data does instead of like random bits.
const POSITION_BITS: i32 = 20;
const ORIENTATION_BITS: i32 = 20;
const VELOCITY_BITS: i32 = 14;
const ANGULAR_BITS: i32 = 12;
const JAW_BITS: i32 = 14;
const TORQUE_BITS: i32 = 14;

/// Round to the nearest multiple of 2^−bits (exact in binary floating point).
pub fn grid(x: f64, bits: i32) -> f64 {
    let s = (bits as f64).exp2();
    (x * s).round() / s
}

fn stream(
    topic: String,
    schema: &str,
    ts: &[i64],
    channels: Vec<(&str, Vec<f64>, Option<i32>)>,
) -> Stream {
    let mut s = Stream::new(topic, schema);
    s.timestamps = ts.to_vec();
    s.channels = channels
        .into_iter()
        .map(|(name, values, bits)| Channel {
            name: name.to_string(),
            values: match bits {
                Some(b) => values.into_iter().map(|x| grid(x, b)).collect(),
                None => values,
            },
        })
        .collect();
    s
}

/// One sampled tool ready to be written: pose, twist and (optionally) jaw.
struct ToolData {
    position: Vec<Vector3<f64>>,
    orientation: Vec<UnitQuaternion<f64>>,
    velocity: Vec<Vector3<f64>>,
    angular: Vec<Vector3<f64>>,
    jaw: Vec<(f64, f64, f64)>,
}

fn pose_stream(arm: Arm, ts: &[i64], d: &ToolData) -> Stream {
    let c = |f: &dyn Fn(usize) -> f64| (0..ts.len()).map(f).collect::<Vec<f64>>();
    let (p, o) = (Some(POSITION_BITS), Some(ORIENTATION_BITS));
    stream(
        format!("/{arm}/measured_cp"),
        "geometry_msgs/msg/PoseStamped",
        ts,
        vec![
            ("pose.position.x", c(&|i| d.position[i].x), p),
            ("pose.position.y", c(&|i| d.position[i].y), p),
            ("pose.position.z", c(&|i| d.position[i].z), p),
            ("pose.orientation.x", c(&|i| d.orientation[i].coords.x), o),
            ("pose.orientation.y", c(&|i| d.orientation[i].coords.y), o),
            ("pose.orientation.z", c(&|i| d.orientation[i].coords.z), o),
            ("pose.orientation.w", c(&|i| d.orientation[i].coords.w), o),
        ],
    )
}

fn twist_stream(arm: Arm, ts: &[i64], d: &ToolData) -> Stream {
    let c = |f: &dyn Fn(usize) -> f64| (0..ts.len()).map(f).collect::<Vec<f64>>();
    let (v, w) = (Some(VELOCITY_BITS), Some(ANGULAR_BITS));
    stream(
        format!("/{arm}/measured_cv"),
        "geometry_msgs/msg/TwistStamped",
        ts,
        vec![
            ("twist.linear.x", c(&|i| d.velocity[i].x), v),
            ("twist.linear.y", c(&|i| d.velocity[i].y), v),
            ("twist.linear.z", c(&|i| d.velocity[i].z), v),
            ("twist.angular.x", c(&|i| d.angular[i].x), w),
            ("twist.angular.y", c(&|i| d.angular[i].y), w),
            ("twist.angular.z", c(&|i| d.angular[i].z), w),
        ],
    )
}

fn jaw_stream(topic: String, ts: &[i64], d: &ToolData) -> Stream {
    let j = Some(JAW_BITS);
    stream(
        topic,
        "sensor_msgs/msg/JointState",
        ts,
        vec![
            ("position[0]", d.jaw.iter().map(|j| j.0).collect(), j),
            (
                "velocity[0]",
                d.jaw.iter().map(|j| j.1).collect(),
                Some(ANGULAR_BITS),
            ),
            (
                "effort[0]",
                d.jaw.iter().map(|j| j.2).collect(),
                Some(ANGULAR_BITS),
            ),
        ],
    )
}

/// Add bounded measurement noise to a sampled tool.
fn add_noise(rng: &mut ChaCha8Rng, d: &mut ToolData, pos: f64, vel: f64, ang: f64, jaw: f64) {
    let v3 = |rng: &mut ChaCha8Rng, s: f64| {
        Vector3::new(
            normal_truncated(rng, 3.0),
            normal_truncated(rng, 3.0),
            normal_truncated(rng, 3.0),
        ) * s
    };
    for i in 0..d.position.len() {
        d.position[i] += v3(rng, pos);
        d.velocity[i] += v3(rng, vel);
        d.angular[i] += v3(rng, ang);
        let j = &mut d.jaw[i];
        j.0 += jaw * normal_truncated(rng, 3.0);
        j.1 += 10.0 * jaw * normal_truncated(rng, 3.0);
        j.2 += 5.0 * jaw * normal_truncated(rng, 3.0);
    }
}

/// Segments on the sample grid: a label's boundaries move to the first sample at or after them, so that
/// exports to frame-based formats (JIGSAWS) are exact.
fn grid_segments(labels: &[Label], ts_s: &[f64], ts_ns: &[i64], period_ns: i64) -> Vec<Segment> {
    let at = |t: f64| -> i64 {
        let i = ts_s.partition_point(|&x| x < t - 1e-9);
        match ts_ns.get(i) {
            Some(&ns) => ns,
            None => ts_ns.last().map_or(0, |&l| l + period_ns),
        }
    };
    let mut out: Vec<Segment> = Vec::new();
    for l in labels {
        let (a, b) = (at(l.start), at(l.end));
        if b > a {
            out.push(Segment::new(a, b, l.label.clone()));
        }
    }
    out
}

fn kinematic_trial(spec: &TrialSpec, with_camera: bool) -> Simulated {
    let style = &spec.surgeon.style;
    let mut rng = rng_for(spec.seed, &format!("trial/{}", spec.id));
    let bench = tasks::Bench::draw(&mut rng, style.workspace_offset);
    let arms = [
        ArmPlan::new(bench.rest[RIGHT], bench.q_nominal[RIGHT], 0.3),
        ArmPlan::new(bench.rest[LEFT], bench.q_nominal[LEFT], 0.3),
    ];
    let mut plan_rng = rng_for(spec.seed, &format!("plan/{}", spec.id));
    let mut p = Planner::new(&mut plan_rng, style, arms);
    let end = match spec.task {
        Task::Suturing => tasks::suturing(&mut p, &bench),
        Task::NeedlePassing => tasks::needle_passing(&mut p, &bench),
        _ => tasks::knot_tying(&mut p, &bench),
    };
    p.finish(end);
    let labels = std::mem::take(&mut p.labels);
    let props = std::mem::take(&mut p.props);
    let [right, left] = p.arms.clone();
    let planned = [right.motion.clone(), left.motion.clone()];

    let rate = spec.task.rate_hz();
    let n = (end * rate).floor() as usize + 1;
    let ts_s: Vec<f64> = (0..n).map(|k| k as f64 / rate).collect();
    let ts_ns: Vec<i64> = (0..n)
        .map(|k| spec.start_ns + (k as f64 * 1e9 / rate).round() as i64)
        .collect();
    let ts_lead: Vec<f64> = ts_s.iter().map(|t| t + TELEOP_LAG).collect();

    let mut noise = rng_for(spec.seed, &format!("noise/{}", spec.id));
    let mut session = Session {
        meta: meta(spec),
        ..Default::default()
    };
    let masters = [
        (
            Arm::PSM1,
            Arm::MTMR,
            right.motion,
            Vector3::new(0.09, -0.03, -0.06),
            0.1,
        ),
        (
            Arm::PSM2,
            Arm::MTML,
            left.motion,
            Vector3::new(-0.09, -0.03, -0.06),
            -0.1,
        ),
    ];
    let mut psm: Vec<Vec<Stream>> = Vec::new();
    let mut mtm: Vec<Vec<Stream>> = Vec::new();
    for (k, (slave, master, motion, base, yaw)) in masters.into_iter().enumerate() {
        let tremor = draw_tremor(&mut noise, style.tremor_m);
        let reference = bench.rest[k];
        let frame = UnitQuaternion::from_euler_angles(-0.5, 0.0, yaw);
        // Patient side: the planned motion, plus tremor that left the hand TELEOP_LAG earlier, scaled down.
        let s = motion.sample(&ts_s);
        let slave_tremor = tremor.scaled(TREMOR_FILTER / MOTION_SCALE);
        let mut sd = to_data(&s, |i| slave_tremor.eval(ts_s[i] - TELEOP_LAG));
        add_noise(&mut noise, &mut sd, 3e-6, 0.2e-3, 2e-3, 1e-3);
        // Master: the slave's motion TELEOP_LAG ahead, scaled up and rotated into the console frame.
        let m = motion.sample(&ts_lead);
        let mut md = master_data(&m, &ts_s, &tremor, reference, base, frame);
        add_noise(&mut noise, &mut md, 5e-6, 0.5e-3, 3e-3, 1.5e-3);
        psm.push(vec![
            pose_stream(slave, &ts_ns, &sd),
            twist_stream(slave, &ts_ns, &sd),
            jaw_stream(format!("/{slave}/jaw/measured_js"), &ts_ns, &sd),
        ]);
        mtm.push(vec![
            pose_stream(master, &ts_ns, &md),
            twist_stream(master, &ts_ns, &md),
            jaw_stream(format!("/{master}/gripper/measured_js"), &ts_ns, &md),
        ]);
    }
    // MTML, MTMR, PSM1, PSM2.
    let [psm1, psm2]: [Vec<Stream>; 2] = psm.try_into().expect("two arms were sampled");
    let [mtmr, mtml]: [Vec<Stream>; 2] = mtm.try_into().expect("two arms were sampled");
    session.streams = [mtml, mtmr, psm1, psm2].concat();
    session.groups = crate::session::groups::find_groups(&session.streams);
    if with_camera {
        add_endoscope(
            &mut session,
            [&planned[0], &planned[1]],
            &props,
            spec.start_ns,
        );
    }

    let period_ns = (1e9 / rate).round() as i64;
    let mut track = Track::new(SURGEME_TRACK, TrackKind::Surgeme, "jigsaws");
    track.segments = grid_segments(&labels, &ts_s, &ts_ns, period_ns);
    let mut annotation = Annotation::new(spec.id.clone(), String::new(), GROUND_TRUTH_ANNOTATOR);
    annotation.tracks.push(track);
    Simulated {
        session,
        annotation,
    }
}

fn to_data(s: &ToolSamples, tremor: impl Fn(usize) -> (Vector3<f64>, Vector3<f64>)) -> ToolData {
    let n = s.position.len();
    let mut position = Vec::with_capacity(n);
    let mut velocity = Vec::with_capacity(n);
    for i in 0..n {
        let (tp, tv) = tremor(i);
        position.push(s.position[i] + tp);
        velocity.push(s.velocity[i] + tv);
    }
    ToolData {
        position,
        orientation: s.orientation.clone(),
        velocity,
        angular: s.angular_velocity.clone(),
        jaw: s
            .jaw
            .iter()
            .map(|j: &JawSample| (j.angle, j.velocity, j.effort))
            .collect(),
    }
}

fn master_data(
    m: &ToolSamples,
    ts: &[f64],
    tremor: &Tremor,
    reference: Vector3<f64>,
    base: Vector3<f64>,
    frame: UnitQuaternion<f64>,
) -> ToolData {
    let n = ts.len();
    let mut d = ToolData {
        position: Vec::with_capacity(n),
        orientation: Vec::with_capacity(n),
        velocity: Vec::with_capacity(n),
        angular: Vec::with_capacity(n),
        jaw: Vec::with_capacity(n),
    };
    for (i, &t) in ts.iter().enumerate() {
        let (tp, tv) = tremor.eval(t);
        d.position
            .push(base + frame * ((m.position[i] - reference) * MOTION_SCALE) + tp);
        d.velocity.push(frame * (m.velocity[i] * MOTION_SCALE) + tv);
        d.orientation.push(frame * m.orientation[i]);
        d.angular.push(frame * m.angular_velocity[i]);
        // The gripper shows what the hand commands (it closes further than a jaw stopped by the needle).
        let j = m.jaw[i];
        d.jaw
            .push((1.1 * j.command + 0.05, 1.1 * j.command_velocity, 0.0));
    }
    d
}

fn force_session(spec: &TrialSpec, with_camera: bool) -> Simulated {
    let mut rng = rng_for(spec.seed, &format!("trial/{}", spec.id));
    let plan = force::plan_session(&mut rng, &spec.surgeon);
    let tissue = force::Tissue::draw(&mut rng);
    let rate = spec.task.rate_hz();
    let n = (plan.end * rate).floor() as usize + 1;
    let period_ns = (1e9 / rate).round() as i64;
    // ROS header stamps of the dVRK jitter by a fraction of a millisecond around the nominal period.
    let mut noise = rng_for(spec.seed, &format!("noise/{}", spec.id));
    let ts_s: Vec<f64> = (0..n)
        .map(|k| {
            (k as f64 / rate
                + if k > 0 {
                    uniform(&mut noise, -3e-4, 3e-4)
                } else {
                    0.0
                })
            .max(0.0)
        })
        .collect();
    let ts_ns: Vec<i64> = ts_s
        .iter()
        .map(|t| spec.start_ns + (t * 1e9).round() as i64)
        .collect();
    let offset = Vector3::new(
        uniform(&mut noise, -0.015, 0.015),
        uniform(&mut noise, -0.015, 0.015),
        uniform(&mut noise, -0.015, 0.015),
    );
    let mut session = Session {
        meta: meta(spec),
        ..Default::default()
    };
    let mut annotation = Annotation::new(spec.id.clone(), String::new(), GROUND_TRUTH_ANNOTATOR);
    let mut force_streams = Vec::new();
    for (k, arm) in [Arm::PSM1, Arm::PSM2].into_iter().enumerate() {
        let motion: &ToolMotion = &plan.arms[k].motion;
        let tremor =
            draw_tremor(&mut noise, spec.surgeon.style.tremor_m).scaled(1.0 / MOTION_SCALE);
        let s = motion.sample(&ts_s);
        let mut d = to_data(&s, |i| tremor.eval(ts_s[i]));
        let mut tr = force::trace(&d.position, &d.velocity, &ts_s, &plan.loads[k], &tissue);
        force::regulate_contacts(&mut noise, &mut tr);
        let moving = moving_mask(motion, &ts_s);
        let labels = ground_truth_states(&tr, &moving, &ts_s);
        let mut f = Vec::with_capacity(n);
        let mut tq = Vec::with_capacity(n);
        for i in 0..n {
            let clean = tr.contact[i] + tr.thread[i];
            let m = force::measure(&mut noise, clean, &offset, 0.008);
            // The wrench is reported at the wrist, 1 cm behind the jaw tip along the tool axis.
            let lever = d.orientation[i] * Vector3::new(0.0, 0.0, 0.01);
            let t = lever.cross(&m);
            tq.push(t.map(|x| x + 2e-5 * normal_truncated(&mut noise, 3.0)));
            f.push(m);
        }
        add_noise(&mut noise, &mut d, 5e-6, 0.3e-3, 3e-3, 0.0);
        session.streams.push(pose_stream(arm, &ts_ns, &d));
        session.streams.push(twist_stream(arm, &ts_ns, &d));
        let c = |g: &dyn Fn(usize) -> f64| (0..n).map(g).collect::<Vec<f64>>();
        force_streams.push(stream(
            format!("/{arm}/body/measured_cf"),
            "geometry_msgs/msg/WrenchStamped",
            &ts_ns,
            vec![
                ("wrench.force.x", c(&|i| f[i].x), None),
                ("wrench.force.y", c(&|i| f[i].y), None),
                ("wrench.force.z", c(&|i| f[i].z), None),
                ("wrench.torque.x", c(&|i| tq[i].x), Some(TORQUE_BITS)),
                ("wrench.torque.y", c(&|i| tq[i].y), Some(TORQUE_BITS)),
                ("wrench.torque.z", c(&|i| tq[i].z), Some(TORQUE_BITS)),
            ],
        ));
        let mut track = Track::new(force_track(arm), TrackKind::ForceState, "force_states");
        track.segments = grid_segments(&labels, &ts_s, &ts_ns, period_ns);
        annotation.tracks.push(track);
    }
    session.streams.extend(force_streams);
    session.groups = crate::session::groups::find_groups(&session.streams);
    if with_camera {
        add_endoscope(
            &mut session,
            [&plan.arms[0].motion, &plan.arms[1].motion],
            &plan.props,
            spec.start_ns,
        );
    }
    Simulated {
        session,
        annotation,
    }
}

/// Whether the planned motion of a tool is moving at each sample (some submovement active).
fn moving_mask(m: &ToolMotion, ts: &[f64]) -> Vec<bool> {
    let mut out = vec![false; ts.len()];
    for s in &m.subs {
        let a = ts.partition_point(|&t| t <= s.t0);
        let b = ts.partition_point(|&t| t < s.end());
        out[a..b].iter_mut().for_each(|x| *x = true);
    }
    out
}

/// Force-state labels of one tool: the physical state per sample, then the annotator's resolution — a pause
/// shorter than 0.3 s between movements is still free motion, and a graze shorter than 60 ms is not marked.
fn ground_truth_states(tr: &force::ForceTrace, moving: &[bool], ts: &[f64]) -> Vec<Label> {
    let mut states = force::states(tr, moving);
    let dt = |a: usize, b: usize| ts[b.min(ts.len() - 1)] - ts[a];
    for (a, b, l) in force::runs(&states) {
        if l == force::IDLE && dt(a, b) < 0.3 && a > 0 && b < states.len() {
            states[a..b]
                .iter_mut()
                .for_each(|x| *x = force::FREE_MOTION);
        }
    }
    for (a, b, l) in force::runs(&states) {
        if l == force::INTERACTION && dt(a, b) < 0.06 && a > 0 {
            let prev = states[a - 1];
            if prev != force::THREAD_TRACTION {
                states[a..b].iter_mut().for_each(|x| *x = prev);
            }
        }
    }
    let end = ts.last().copied().unwrap_or(0.0) + 1.0;
    force::runs(&states)
        .into_iter()
        .map(|(a, b, l)| Label {
            start: ts[a],
            end: if b < ts.len() { ts[b] } else { end },
            label: l.to_string(),
        })
        .collect()
}
