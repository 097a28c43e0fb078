//! Decoding speed of MCAP compressed video (`foxglove.CompressedVideo`, H.264 Annex B, 640×480 at 30 frames/s,
//! a keyframe every 60 frames — a common recorder setting), through `video::decode_frame`:
//!
//! - `playback_60_frames`: 60 consecutive frames with one `FrameSource`, as the TUI's player asks for them at 1×
//!   (one ffmpeg run per 31 frames, the rest from memory); throughput in frames/s, the TUI needs ≥ 30;
//! - `jump_one_frame`: one frame at a new place with a fresh `FrameSource` (decoding from its keyframe, on
//!   average half a group of pictures, plus 30 frames ahead) — what a cursor jump costs.
//!
//! The stream is 20 s of the video file `SURGEMARK_BENCH_VIDEO` (e.g. a JIGSAWS `video/<Trial>_capture1.avi`)
//! re-encoded with libx264, or without it ffmpeg's `testsrc2` pattern; either way the messages are built in memory
//! (CDR `foxglove_msgs/msg/CompressedVideo`, one access unit each, split at ffprobe's packet boundaries).
//! Run: `SURGEMARK_BENCH_VIDEO=../realdata/jigsaws/Suturing/video/Suturing_B001_capture1.avi cargo bench --bench compressed_video`

use criterion::{Criterion, Throughput};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::Duration;
use surgemark::session::images::{
    FrameLoc, FrameRef, ImageKind, ImageSource, ImageStream, MessageEncoding,
};
use surgemark::video::{FrameSource, decode_frame, ffmpeg};

const RUN: usize = 60;
const SECONDS: usize = 20;

/// The H.264 elementary stream and its access units.
fn encode() -> Vec<Vec<u8>> {
    let mut cmd = Command::new("ffmpeg");
    cmd.args(["-v", "error"]);
    match std::env::var_os("SURGEMARK_BENCH_VIDEO") {
        Some(p) => {
            eprintln!(
                "benches/compressed_video.rs: {SECONDS} s of {}",
                p.to_string_lossy()
            );
            cmd.arg("-i").arg(p);
        }
        None => {
            eprintln!(
                "benches/compressed_video.rs: ffmpeg's testsrc2 pattern (SURGEMARK_BENCH_VIDEO not set)"
            );
            cmd.args(["-f", "lavfi", "-i", "testsrc2=size=640x480:rate=30"]);
        }
    }
    let out = cmd
        .args([
            "-t",
            &SECONDS.to_string(),
            "-vf",
            "scale=640:480",
            "-r",
            "30",
        ])
        .args([
            "-c:v", "libx264", "-preset", "veryfast", "-bf", "0", "-g", "60", "-pix_fmt", "yuv420p",
        ])
        .args(["-f", "h264", "-"])
        .stdin(Stdio::null())
        .output()
        .expect("ffmpeg runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stream = out.stdout;
    let mut probe = Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-f",
            "h264",
            "-show_entries",
            "packet=pos,size",
            "-of",
            "json",
            "-",
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("ffprobe runs");
    let mut stdin = probe.stdin.take().unwrap();
    let data = stream.clone();
    let feeder = std::thread::spawn(move || {
        use std::io::Write as _;
        stdin.write_all(&data).unwrap();
    });
    let listed = probe.wait_with_output().unwrap();
    feeder.join().unwrap();
    let v: serde_json::Value = serde_json::from_slice(&listed.stdout).expect("ffprobe's JSON");
    v["packets"]
        .as_array()
        .expect("packets")
        .iter()
        .map(|p| {
            let num = |k: &str| {
                p[k].as_str()
                    .and_then(|x| x.parse::<usize>().ok())
                    .expect(k)
            };
            let (pos, size) = (num("pos"), num("size"));
            stream[pos..pos + size].to_vec()
        })
        .collect()
}

/// A CDR (little endian) `foxglove_msgs/msg/CompressedVideo`: timestamp, frame_id, data, format.
fn message(k: usize, unit: &[u8]) -> Vec<u8> {
    let mut m = vec![0, 1, 0, 0];
    m.extend_from_slice(&(k as u32 / 30).to_le_bytes());
    m.extend_from_slice(&((k as u32 % 30) * 33_333_333).to_le_bytes());
    let string = |m: &mut Vec<u8>, s: &str| {
        while !(m.len() - 4).is_multiple_of(4) {
            m.push(0);
        }
        m.extend_from_slice(&(s.len() as u32 + 1).to_le_bytes());
        m.extend_from_slice(s.as_bytes());
        m.push(0);
    };
    string(&mut m, "camera");
    while !(m.len() - 4).is_multiple_of(4) {
        m.push(0);
    }
    m.extend_from_slice(&(unit.len() as u32).to_le_bytes());
    m.extend_from_slice(unit);
    string(&mut m, "h264");
    m
}

fn main() {
    if !ffmpeg::available() {
        eprintln!("benches/compressed_video.rs: {}", ffmpeg::INSTALL_HINT);
        return;
    }
    let units = encode();
    let n = units.len();
    assert!(n > 2 * RUN, "{n} frames");
    let stream = ImageStream {
        name: "/camera/h264".into(),
        schema: "foxglove_msgs/msg/CompressedVideo".into(),
        source: ImageSource::Mcap {
            path: "memory".into(),
            kind: ImageKind::FoxgloveVideo,
            encoding: MessageEncoding::Cdr,
        },
        frames: units
            .iter()
            .enumerate()
            .map(|(k, u)| FrameRef {
                time_ns: k as i64 * 33_333_333,
                loc: FrameLoc::Inline(Arc::from(message(k, u))),
            })
            .collect(),
    };
    let bytes: usize = units.iter().map(Vec::len).sum();
    eprintln!(
        "{n} frames, {:.0} kB/s",
        bytes as f64 / SECONDS as f64 / 1e3
    );
    let starts: Vec<usize> = (0..16).map(|i| 7 + i * (n - RUN - 8) / 15).collect();
    let mut c = Criterion::default().configure_from_args();
    let mut g = c.benchmark_group("compressed_video");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(15));
    let mut i = 0;
    g.throughput(Throughput::Elements(RUN as u64));
    g.bench_function("playback_60_frames", |b| {
        b.iter(|| {
            i += 1;
            let start = starts[i % starts.len()];
            let mut src = FrameSource::new("memory".as_ref());
            let mut last = None;
            for k in start..start + RUN {
                last = Some(decode_frame(&stream, k, &mut src, 0).expect("frame decodes"));
            }
            last
        })
    });
    g.throughput(Throughput::Elements(1));
    g.bench_function("jump_one_frame", |b| {
        b.iter(|| {
            i += 1;
            let k = starts[i % starts.len()];
            decode_frame(&stream, k, &mut FrameSource::new("memory".as_ref()), 0)
                .expect("frame decodes")
        })
    });
    g.finish();
    c.final_summary();
}
