//! Loading speed of ROS 1 bags beside MCAP, on the same messages.
//!
//! Generates (once, cached under `target/bench-data/`) a 2-minute dVRK-like recording — PSM1, PSM2, MTML, MTMR at
//! 200 Hz, each with measured_cp, measured_cv, body/measured_cf, measured_js and jaw/ or gripper/measured_js, i.e.
//! 4 × 5 × 200 Hz × 120 s = 480 000 messages — written as zstd-chunked MCAP by `write_session`, then converted
//! message for message into ROS 1 bags by Python `rosbags` (`scripts/bench/mcap_to_bag.py`: uncompressed, as
//! `rosbag record` writes by default, and lz4 and bz2 chunks). Then, best of 5 loads each: `load_session` of the
//! MCAP and of each bag (messages/s, wall and CPU), and the Python peer reading the uncompressed bag
//! (`scripts/bench/load_bag_python.py`: rosbags `Reader` + `deserialize_ros1` into per-channel lists).
//!
//! Run: `cargo bench --bench load_bag` (needs `pip install rosbags mcap`).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;
use surgemark::session::mcap::{Compression, WriteOptions, write_session};
use surgemark::session::{Channel, Session, Stream, load_session};

const RATE_HZ: i64 = 200;
const SECONDS: i64 = 120;
const T0: i64 = 1_718_000_000_000_000_000;

fn signal(rng: &mut ChaCha8Rng, n: usize, scale: f64) -> Vec<f64> {
    let (w, p) = (
        rng.gen_range(0.1..2.0) * std::f64::consts::TAU,
        rng.gen_range(0.0..std::f64::consts::TAU),
    );
    let dt = 1.0 / RATE_HZ as f64;
    (0..n)
        .map(|i| scale * (w * i as f64 * dt + p).sin() + 0.01 * scale * (rng.r#gen::<f64>() - 0.5))
        .collect()
}

fn dvrk_session() -> Session {
    let n = (SECONDS * RATE_HZ) as usize;
    let period = 1_000_000_000 / RATE_HZ;
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut session = Session::default();
    for (ai, arm) in ["PSM1", "PSM2", "MTML", "MTMR"].iter().enumerate() {
        let psm = arm.starts_with("PSM");
        let jaw = if psm { "jaw" } else { "gripper" };
        let joints = if psm { 6 } else { 7 };
        let mut topics: Vec<(String, Vec<String>)> = vec![
            (
                "measured_cp".into(),
                ["x", "y", "z"]
                    .map(|a| format!("pose.position.{a}"))
                    .into_iter()
                    .chain(["x", "y", "z", "w"].map(|a| format!("pose.orientation.{a}")))
                    .collect(),
            ),
            (
                "measured_cv".into(),
                ["linear", "angular"]
                    .iter()
                    .flat_map(|p| ["x", "y", "z"].map(|a| format!("twist.{p}.{a}")))
                    .collect(),
            ),
            (
                "body/measured_cf".into(),
                ["force", "torque"]
                    .iter()
                    .flat_map(|p| ["x", "y", "z"].map(|a| format!("wrench.{p}.{a}")))
                    .collect(),
            ),
        ];
        let js = |k: usize| -> Vec<String> {
            ["position", "velocity", "effort"]
                .iter()
                .flat_map(|f| (0..k).map(move |j| format!("{f}[{j}]")))
                .collect()
        };
        topics.push(("measured_js".into(), js(joints)));
        topics.push((format!("{jaw}/measured_js"), js(1)));
        for (k, (topic, names)) in topics.into_iter().enumerate() {
            let mut s = Stream::new(format!("/{arm}/{topic}"), "");
            s.timestamps = (0..n as i64)
                .map(|i| T0 + i * period + ai as i64 * 37_000 + k as i64 * 1_000)
                .collect();
            s.channels = names
                .iter()
                .map(|name| Channel {
                    name: name.clone(),
                    values: signal(&mut rng, n, 0.5),
                })
                .collect();
            session.streams.push(s);
        }
    }
    session
}

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-data")
}

/// The cached MCAP and bags (`none`, `lz4`, `bz2`), generated when missing.
fn recordings() -> Vec<PathBuf> {
    let dir = data_dir();
    std::fs::create_dir_all(&dir).expect("create target/bench-data");
    let mcap = dir.join(format!("dvrk_{SECONDS}s_zstd_v1.mcap"));
    if !mcap.exists() {
        let session = dvrk_session();
        write_session(
            &session,
            &mcap,
            WriteOptions {
                compression: Compression::Zstd,
                chunked: true,
                ..WriteOptions::default()
            },
        )
        .expect("write the benchmark recording");
    }
    let mut out = vec![mcap.clone()];
    for c in ["none", "lz4", "bz2"] {
        let bag = dir.join(format!("dvrk_{SECONDS}s_{c}_v1.bag"));
        if !bag.exists() {
            let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/bench/mcap_to_bag.py");
            let t = Instant::now();
            let st = Command::new("python3")
                .arg(script)
                .arg(&mcap)
                .arg(&bag)
                .arg(c)
                .status()
                .expect("run scripts/bench/mcap_to_bag.py");
            assert!(
                st.success(),
                "mcap_to_bag.py failed (pip install rosbags mcap)"
            );
            eprintln!(
                "wrote {} in {:.1} s",
                bag.display(),
                t.elapsed().as_secs_f64()
            );
        }
        out.push(bag);
    }
    out
}

/// User + system CPU time of this process so far, in seconds.
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    for path in recordings() {
        let (mut wall, mut cpu, mut msgs) = (f64::INFINITY, f64::INFINITY, 0usize);
        let mut warnings = 0;
        for _ in 0..5 {
            let t = Instant::now();
            let c = cpu_seconds();
            let s = load_session(&path).expect("load");
            wall = wall.min(t.elapsed().as_secs_f64());
            cpu = cpu.min(cpu_seconds() - c);
            msgs = s.message_count();
            warnings = s.meta.warnings.len();
        }
        let size = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
        println!(
            "{}: {msgs} messages, {:.0} MB, {warnings} warnings; best of 5: {wall:.3} s wall = {:.2} M msg/s, \
             {cpu:.3} s CPU = {:.2} M msg/CPU-s",
            path.file_name().unwrap_or_default().to_string_lossy(),
            size as f64 / 1e6,
            msgs as f64 / wall / 1e6,
            msgs as f64 / cpu / 1e6
        );
    }
    let bag = data_dir().join(format!("dvrk_{SECONDS}s_none_v1.bag"));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/bench/load_bag_python.py");
    match Command::new("python3").arg(script).arg(&bag).output() {
        Ok(o) if o.status.success() => {
            let text = String::from_utf8_lossy(&o.stdout);
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(text.trim()) {
                let (n, w, c) = (
                    v["messages"].as_f64().unwrap_or(0.0),
                    v["seconds"].as_f64().unwrap_or(f64::NAN),
                    v["cpu_seconds"].as_f64().unwrap_or(f64::NAN),
                );
                println!(
                    "python rosbags (deserialize_ros1) on the uncompressed bag: {n:.0} messages in {w:.1} s wall, \
                     {c:.1} s CPU = {:.0} msg/s wall, {:.0} msg/CPU-s",
                    n / w,
                    n / c
                );
            }
        }
        Ok(o) => eprintln!("python peer failed: {}", String::from_utf8_lossy(&o.stderr)),
        Err(e) => eprintln!("python peer not run: {e}"),
    }
}
