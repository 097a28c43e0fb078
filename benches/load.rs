//! Loading speed and peak memory of MCAP recordings.
//!
//! Generates (once, cached under `target/bench-data/`) a one-hour dVRK-like recording — PSM1, PSM2, MTML, MTMR at
//! 200 Hz, each with measured_cp, measured_cv, body/measured_cf, measured_js and jaw/ or gripper/measured_js, i.e.
//! 4 × 5 × 200 Hz × 3600 s = 14.4 M messages, zstd-chunked — and a 10-minute one (2.4 M messages), then:
//!
//! - criterion: `load_session` of each file, throughput in messages/s;
//! - peak memory: this binary re-runs itself as a child (`SURGEMARK_LOAD_PEAK=<file>`), loads the file once and
//!   reports VmHWM from /proc/self/status against the size of the decoded f64 channel data;
//! - the Python reader (`scripts/bench/load_python.py`: `mcap` + `mcap-ros2-support`) on the 10-minute file, and
//!   the speed ratio.
//!
//! Run: `cargo bench --bench load -- --sample-size 10`

use criterion::{Criterion, Throughput};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use surgemark::session::mcap::{Compression, WriteOptions, write_session};
use surgemark::session::{Channel, Session, Stream, load_session};

const RATE_HZ: i64 = 200;
const T0: i64 = 1_718_000_000_000_000_000;

fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-data")
}

fn channel(name: &str, values: Vec<f64>) -> Channel {
    Channel {
        name: name.to_string(),
        values,
    }
}

/// Smooth motion (a few slow sinusoids, like hand motion at 0.1–2 Hz) plus sensor noise.
fn signal(rng: &mut ChaCha8Rng, n: usize, scale: f64, noise: f64) -> Vec<f64> {
    let parts: Vec<(f64, f64, f64)> = (0..3)
        .map(|_| {
            (
                rng.gen_range(0.1..2.0) * std::f64::consts::TAU,
                rng.gen_range(0.0..std::f64::consts::TAU),
                rng.gen_range(0.2..1.0) * scale,
            )
        })
        .collect();
    let dt = 1.0 / RATE_HZ as f64;
    (0..n)
        .map(|i| {
            let t = i as f64 * dt;
            parts
                .iter()
                .map(|(w, p, a)| a * (w * t + p).sin())
                .sum::<f64>()
                + noise * (rng.r#gen::<f64>() - 0.5)
        })
        .collect()
}

/// A dVRK-like session of `seconds` seconds for PSM1, PSM2, MTML, MTMR.
fn dvrk_session(seconds: i64) -> Session {
    let n = (seconds * RATE_HZ) as usize;
    let period = 1_000_000_000 / RATE_HZ;
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let mut session = Session::default();
    for (ai, arm) in ["PSM1", "PSM2", "MTML", "MTMR"].iter().enumerate() {
        let psm = arm.starts_with("PSM");
        let times = |k: i64| -> Vec<i64> {
            (0..n as i64)
                .map(|i| T0 + i * period + ai as i64 * 37_000 + k * 1_000)
                .collect()
        };
        let mut add = |topic: &str, k: i64, chans: Vec<Channel>| {
            let mut s = Stream::new(format!("/{arm}/{topic}"), "");
            s.timestamps = times(k);
            s.channels = chans;
            session.streams.push(s);
        };
        let mut cp = Vec::new();
        for a in ["x", "y", "z"] {
            cp.push(channel(
                &format!("pose.position.{a}"),
                signal(&mut rng, n, 0.05, 1e-5),
            ));
        }
        for a in ["x", "y", "z", "w"] {
            cp.push(channel(
                &format!("pose.orientation.{a}"),
                signal(&mut rng, n, 0.7, 1e-4),
            ));
        }
        add("measured_cp", 0, cp);
        let mut cv = Vec::new();
        for (part, s) in [("linear", 0.05), ("angular", 1.0)] {
            for a in ["x", "y", "z"] {
                cv.push(channel(
                    &format!("twist.{part}.{a}"),
                    signal(&mut rng, n, s, s * 0.01),
                ));
            }
        }
        add("measured_cv", 1, cv);
        let mut cf = Vec::new();
        for (part, s) in [("force", 3.0), ("torque", 0.05)] {
            for a in ["x", "y", "z"] {
                // Force sensors resolve 0.01 N: quantised values, as the dVRK publishes them.
                let v = signal(&mut rng, n, s, s * 0.02)
                    .into_iter()
                    .map(|x| (x * 100.0).round() / 100.0)
                    .collect();
                cf.push(channel(&format!("wrench.{part}.{a}"), v));
            }
        }
        add("body/measured_cf", 2, cf);
        let joints = if psm { 6 } else { 7 };
        let mut js = Vec::new();
        for (field, s) in [("position", 1.0), ("velocity", 0.5), ("effort", 0.3)] {
            for j in 0..joints {
                js.push(channel(
                    &format!("{field}[{j}]"),
                    signal(&mut rng, n, s, s * 0.01),
                ));
            }
        }
        add("measured_js", 3, js);
        let jaw = if psm {
            "jaw/measured_js"
        } else {
            "gripper/measured_js"
        };
        let mut g = Vec::new();
        for (field, s) in [("position", 0.6), ("velocity", 1.0), ("effort", 0.1)] {
            g.push(channel(
                &format!("{field}[0]"),
                signal(&mut rng, n, s, s * 0.01),
            ));
        }
        add(jaw, 4, g);
    }
    session
}

/// The cached recording of `seconds` seconds, generated when missing.
fn recording(seconds: i64) -> PathBuf {
    let dir = data_dir();
    std::fs::create_dir_all(&dir).expect("create target/bench-data");
    let path = dir.join(format!("dvrk_{seconds}s_zstd_v1.mcap"));
    if !path.exists() {
        let t = Instant::now();
        let session = dvrk_session(seconds);
        write_session(
            &session,
            &path,
            WriteOptions {
                compression: Compression::Zstd,
                chunked: true,
                ..WriteOptions::default()
            },
        )
        .expect("write the benchmark recording");
        eprintln!(
            "generated {} ({} messages, {:.0} MB) in {:.1} s",
            path.display(),
            session.message_count(),
            std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0) as f64 / 1e6,
            t.elapsed().as_secs_f64()
        );
    }
    path
}

fn vm_hwm_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// User + system CPU time of this process so far, in seconds.
fn cpu_seconds() -> f64 {
    // SAFETY: getrusage only writes the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

/// Child mode: load once, print `messages channel_bytes timestamp_bytes vmhwm_kb seconds cpu_seconds`.
fn peak_child(path: &str) {
    let t = Instant::now();
    let cpu0 = cpu_seconds();
    let s = load_session(Path::new(path)).expect("load");
    let secs = t.elapsed().as_secs_f64();
    let cpu = cpu_seconds() - cpu0;
    let channel_bytes: usize = s
        .streams
        .iter()
        .map(|st| {
            st.channels
                .iter()
                .map(|c| c.values.len() * 8)
                .sum::<usize>()
        })
        .sum();
    let ts_bytes: usize = s.streams.iter().map(|st| st.timestamps.len() * 8).sum();
    println!(
        "{} {} {} {} {} {}",
        s.message_count(),
        channel_bytes,
        ts_bytes,
        vm_hwm_kb().unwrap_or(0),
        secs,
        cpu
    );
}

fn peak_memory(path: &Path) {
    let exe = std::env::current_exe().expect("current exe");
    let out = Command::new(exe)
        .env("SURGEMARK_LOAD_PEAK", path)
        .output()
        .expect("run the peak-memory child");
    let text = String::from_utf8_lossy(&out.stdout);
    let f: Vec<f64> = text
        .split_whitespace()
        .filter_map(|x| x.parse().ok())
        .collect();
    if f.len() != 6 {
        eprintln!(
            "peak memory child failed: {text} {}",
            String::from_utf8_lossy(&out.stderr)
        );
        return;
    }
    let (msgs, chan, ts, hwm_kb, secs, cpu) = (f[0], f[1], f[2], f[3], f[4], f[5]);
    let peak = hwm_kb * 1024.0;
    println!(
        "peak memory {}: {:.0} MB VmHWM for {:.0} MB of f64 channel data (+{:.0} MB timestamps): {:.2}× the channel \
         data, {:.2}× channels+timestamps; one run: {msgs:.0} messages in {secs:.2} s wall ({:.2} M msg/s), \
         {cpu:.2} s CPU ({:.2} M msg/s per CPU-second)",
        path.file_name().unwrap_or_default().to_string_lossy(),
        peak / 1e6,
        chan / 1e6,
        ts / 1e6,
        peak / chan,
        peak / (chan + ts),
        msgs / secs / 1e6,
        msgs / cpu / 1e6
    );
}

/// Messages, wall seconds and CPU seconds of one load.
struct Rate {
    msgs: f64,
    wall: f64,
    cpu: f64,
}

/// Run the Python reader on `path`.
fn python_rate(path: &Path) -> Option<Rate> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/bench/load_python.py");
    let out = Command::new("python3")
        .arg(script)
        .arg(path)
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!(
            "python reader failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(text.trim()).ok()?;
    let r = Rate {
        msgs: v["messages"].as_f64()?,
        wall: v["seconds"].as_f64()?,
        cpu: v["cpu_seconds"].as_f64()?,
    };
    println!(
        "python mcap + mcap-ros2-support: {:.0} messages into {} columns in {:.1} s wall, {:.1} s CPU = {:.0} msg/s \
         wall, {:.0} msg/CPU-s",
        r.msgs,
        v["columns"].as_u64().unwrap_or(0),
        r.wall,
        r.cpu,
        r.msgs / r.wall,
        r.msgs / r.cpu
    );
    Some(r)
}

/// Best of `runs` loads in this process.
fn rust_rate(path: &Path, runs: usize) -> Rate {
    let mut best = Rate {
        msgs: 0.0,
        wall: f64::INFINITY,
        cpu: f64::INFINITY,
    };
    for _ in 0..runs {
        let t = Instant::now();
        let c = cpu_seconds();
        let s = load_session(path).expect("load");
        best.wall = best.wall.min(t.elapsed().as_secs_f64());
        best.cpu = best.cpu.min(cpu_seconds() - c);
        best.msgs = s.message_count() as f64;
    }
    best
}

fn main() {
    if let Ok(path) = std::env::var("SURGEMARK_LOAD_PEAK") {
        peak_child(&path);
        return;
    }
    let hour = recording(3600);
    let ten = recording(600);
    let mut c = Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(20))
        .configure_from_args();
    // What `surgemark open` does before it draws a long recording's first minutes (the first look): read the
    // chunks of the first 2 minutes and build the min/max pyramids of every channel.
    let mut g = c.benchmark_group("first_look");
    g.bench_function("dvrk_1h_first_2min_read_and_index", |b| {
        b.iter(|| {
            let s = surgemark::session::load_first(&hour, surgemark::session::load::FIRST_LOOK_NS)
                .expect("load")
                .expect("a 1 h file has a first look");
            surgemark::tui::app::Opened::new(s, "bench")
        })
    });
    g.finish();
    if std::env::var_os("SURGEMARK_BENCH_ONLY_FIRST_LOOK").is_some() {
        c.final_summary();
        return;
    }
    let mut g = c.benchmark_group("load");
    for (label, path, msgs) in [
        ("dvrk_10min_2.4M_msgs", &ten, 600 * 20 * RATE_HZ),
        ("dvrk_1h_14.4M_msgs", &hour, 3600 * 20 * RATE_HZ),
    ] {
        g.throughput(Throughput::Elements(msgs as u64));
        g.bench_function(label, |b| b.iter(|| load_session(path).expect("load")));
    }
    g.finish();
    c.final_summary();
    peak_memory(&hour);
    peak_memory(&ten);
    if std::env::var_os("SURGEMARK_BENCH_NO_PYTHON").is_none() {
        let rust = rust_rate(&ten, 3);
        if let Some(py) = python_rate(&ten) {
            println!(
                "10-minute file: surgemark {:.2} M msg/s wall, {:.2} M msg/CPU-s (best of 3); python {:.0} msg/s \
                 wall, {:.0} msg/CPU-s; surgemark is {:.0}× faster (wall), {:.0}× (CPU time)",
                rust.msgs / rust.wall / 1e6,
                rust.msgs / rust.cpu / 1e6,
                py.msgs / py.wall,
                py.msgs / py.cpu,
                (rust.msgs / rust.wall) / (py.msgs / py.wall),
                (rust.msgs / rust.cpu) / (py.msgs / py.cpu)
            );
        }
    }
}
