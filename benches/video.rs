//! Decoding speed of a video file (JIGSAWS `video/<Trial>_capture1.avi`, 640×480 MPEG-4 at 30 frames/s):
//!
//! - `seek_one_frame`: `ffmpeg::frame`, one ffmpeg process that seeks and decodes one frame, at frames spread
//!   over the video (what stepping to an arbitrary time costs);
//! - `playback_60_frames`: 60 consecutive frames through `video::decode_frame` with one `FrameSource`, as the
//!   TUI's player asks for them at 1×: the first is sought, the other 59 are read on from one running ffmpeg
//!   (`ffmpeg::Sequential`). Throughput is in frames/s; the TUI needs ≥ 30 for 1× playback.
//!
//! No video ships with the repository (JIGSAWS may not be redistributed): the file is given by
//! `SURGEMARK_BENCH_VIDEO`; without it the benchmark says so and measures nothing.
//! Run: `SURGEMARK_BENCH_VIDEO=../realdata/jigsaws/Suturing/video/Suturing_B001_capture1.avi cargo bench --bench video`

use criterion::{Criterion, Throughput};
use std::path::{Path, PathBuf};
use std::time::Duration;
use surgemark::session::images::{FrameLoc, FrameRef, ImageSource, ImageStream};
use surgemark::video::{FrameSource, decode_frame, ffmpeg};

const RUN: usize = 60;

/// Frames in the video: its duration (ffprobe, container) × frame rate.
fn frame_count(path: &Path, fps: f64) -> usize {
    let out = std::process::Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-show_entries",
            "format=duration",
            "-of",
            "csv=p=0",
        ])
        .arg(path)
        .output()
        .expect("ffprobe runs");
    let secs: f64 = String::from_utf8_lossy(&out.stdout)
        .trim()
        .parse()
        .expect("ffprobe gives the duration");
    (secs * fps).floor() as usize
}

fn bench(c: &mut Criterion, path: PathBuf) {
    let info = ffmpeg::info(&path).expect("ffprobe reads the video");
    let n = frame_count(&path, info.fps);
    assert!(n > 2 * RUN, "{}: {n} frames is too short", path.display());
    eprintln!(
        "{}: {}×{} at {} frames/s, {n} frames",
        path.display(),
        info.width,
        info.height,
        info.fps
    );
    let stream = ImageStream {
        name: "left".into(),
        schema: "video".into(),
        source: ImageSource::Video { path: path.clone() },
        frames: (0..n)
            .map(|k| FrameRef {
                time_ns: (k as f64 * 1e9 / info.fps).round() as i64,
                loc: FrameLoc::VideoFrame(k as u64),
            })
            .collect(),
    };
    // Starting points spread over the video, a different one each iteration (no page-cache or seek luck).
    let starts: Vec<usize> = (0..16).map(|i| i * (n - RUN - 1) / 15).collect();

    let mut g = c.benchmark_group("video");
    g.sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(20));
    let mut i = 0;
    g.throughput(Throughput::Elements(1));
    g.bench_function("seek_one_frame", |b| {
        b.iter(|| {
            i += 1;
            let k = starts[i % starts.len()] as u64;
            ffmpeg::frame(&path, k).expect("frame decodes")
        })
    });
    g.throughput(Throughput::Elements(RUN as u64));
    g.bench_function("playback_60_frames", |b| {
        b.iter(|| {
            i += 1;
            let start = starts[i % starts.len()];
            let mut src = FrameSource::new(&path);
            let mut last = None;
            for k in start..start + RUN {
                last = Some(decode_frame(&stream, k, &mut src, 0).expect("frame decodes"));
            }
            last
        })
    });
    g.finish();
}

fn main() {
    let Some(path) = std::env::var_os("SURGEMARK_BENCH_VIDEO") else {
        eprintln!(
            "benches/video.rs: set SURGEMARK_BENCH_VIDEO to a video file (e.g. a JIGSAWS \
             video/<Trial>_capture1.avi) to measure decoding; nothing measured"
        );
        return;
    };
    if !ffmpeg::available() {
        eprintln!("benches/video.rs: {}", ffmpeg::INSTALL_HINT);
        return;
    }
    let mut c = Criterion::default().configure_from_args();
    bench(&mut c, PathBuf::from(path));
    c.final_summary();
}
