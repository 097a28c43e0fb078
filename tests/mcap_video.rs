//! Compressed video in MCAP (`foxglove.CompressedVideo`, H.264 and H.265 access units), in files written by
//! independent writers (Python `mcap` / `mcap_ros2`, streams encoded by the ffmpeg command line;
//! tests/fixtures/images/foxglove_video_{cdr,json}.mcap, made by scripts/fixtures/make_video_fixtures.py): every
//! frame decoded from its keyframe gives the pixels of a decoding of the whole stream from its start, in any order
//! asked; playback needs one ffmpeg run per second of video; frames before the first keyframe, data without start
//! codes, an unknown format and ffmpeg absent are errors naming stream, frame and time. Needs ffmpeg (`.ci/run`
//! installs it).

use serde_json::Value;
use std::path::{Path, PathBuf};
use surgemark::session::images::ImageStream;
use surgemark::session::load_session;
use surgemark::video::fetch::VIDEO_AHEAD_FRAMES;
use surgemark::video::{FrameSource, decode_frame, ffmpeg, origin_ns};

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/images")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(dir().join("video_expected.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn require_ffmpeg() {
    assert!(
        ffmpeg::available(),
        "these tests need ffmpeg on PATH: apt-get install ffmpeg (.ci/run installs it)"
    );
}

/// ffmpeg versions may convert YUV to RGB a level or two apart.
const TOLERANCE: i32 = 4;

fn check_pixels(img: &image::RgbImage, want: &Value, what: &str) {
    assert_eq!(
        img.width() as u64,
        want["width"].as_u64().unwrap(),
        "{what}"
    );
    assert_eq!(
        img.height() as u64,
        want["height"].as_u64().unwrap(),
        "{what}"
    );
    for p in want["pixels"].as_array().unwrap() {
        let (x, y) = (
            p["x"].as_u64().unwrap() as u32,
            p["y"].as_u64().unwrap() as u32,
        );
        let px = img.get_pixel(x, y).0;
        for c in 0..3 {
            let w = p["rgb"][c].as_i64().unwrap() as i32;
            assert!(
                (px[c] as i32 - w).abs() <= TOLERANCE,
                "{what} ({x},{y}): {px:?} vs {}",
                p["rgb"]
            );
        }
    }
}

/// The frames of every video stream, asked in `order(n)`; returns (frames decoded, errors checked).
fn decode_all(order: impl Fn(usize) -> Vec<usize>) -> (usize, usize) {
    require_ffmpeg();
    let exp = expected();
    let (mut ok, mut errors) = (0, 0);
    for (file, f) in exp["files"].as_object().unwrap() {
        let path = dir().join(file);
        let s = load_session(&path).unwrap_or_else(|e| panic!("{file}: {e}"));
        let origin = origin_ns(&s);
        let mut src = FrameSource::new(&path);
        for (topic, t) in f["topics"].as_object().unwrap() {
            if t["kind"] != "compressed_video" {
                continue;
            }
            let im: &ImageStream = s.images.iter().find(|i| i.name == *topic).unwrap();
            assert_eq!(im.schema, t["schema"].as_str().unwrap());
            let frames = t["frames"].as_array().unwrap();
            assert_eq!(im.frames.len(), frames.len(), "{file} {topic}");
            for k in order(frames.len()) {
                let want = &frames[k];
                assert_eq!(im.frames[k].time_ns, want["stamp"].as_i64().unwrap());
                let got = decode_frame(im, k, &mut src, origin);
                let what = format!("{file} {topic} frame {k}");
                if want["status"] == "ok" {
                    let img = got.unwrap_or_else(|e| panic!("{what}: {e}"));
                    check_pixels(&img, want, &what);
                    ok += 1;
                    continue;
                }
                let e = got.expect_err(&what).to_string();
                assert!(
                    e.starts_with(&format!("image stream {topic}, frame {k} at ")),
                    "{e}"
                );
                let problem = match want["status"].as_str().unwrap() {
                    "before the first keyframe" => {
                        format!("no keyframe with its parameter sets at or before frame {k}")
                    }
                    "no start code" => "has no NAL unit start code".to_string(),
                    "unknown format" => "unknown video format \"vp9\"".to_string(),
                    other => panic!("status {other}"),
                };
                assert!(e.contains(&problem), "{what}: {e}");
                errors += 1;
            }
        }
    }
    (ok, errors)
}

#[test]
fn every_frame_decodes_from_its_keyframe_to_the_whole_stream_decoding() {
    // In file order (playback), backwards (each frame from its keyframe again) and in a scrambled order.
    let forward = decode_all(|n| (0..n).collect());
    assert_eq!(forward, (45 + 15 + 20 + 20, 10 + 3 + 3));
    assert_eq!(decode_all(|n| (0..n).rev().collect()), forward);
    assert_eq!(
        decode_all(|n| (0..n).map(|i| (i * 7 + 3) % n).collect()),
        forward
    );
}

#[test]
fn playback_needs_one_ffmpeg_run_per_second_and_a_jump_one_more() {
    require_ffmpeg();
    let path = dir().join("foxglove_video_cdr.mcap");
    let s = load_session(&path).unwrap();
    let im = s
        .images
        .iter()
        .find(|i| i.name == "/fg/video/h264")
        .unwrap();
    let mut src = FrameSource::new(&path);
    let origin = origin_ns(&s);
    // Frame 0 decodes 0..=30 (keyframe 0), frame 31 decodes 30..=44 (keyframe 30): two runs for 45 frames.
    for k in 0..45 {
        decode_frame(im, k, &mut src, origin).unwrap();
    }
    assert_eq!(VIDEO_AHEAD_FRAMES, 30);
    assert_eq!(src.video_decodes(), 2);
    // Back to frame 20: its run (keyframe 15) again; then 21..44 are in memory.
    decode_frame(im, 20, &mut src, origin).unwrap();
    for k in 21..45 {
        decode_frame(im, k, &mut src, origin).unwrap();
    }
    assert_eq!(src.video_decodes(), 3);
    // Another stream of the same file does not use this one's frames.
    let h265 = s
        .images
        .iter()
        .find(|i| i.name == "/fg/video/h265")
        .unwrap();
    decode_frame(h265, 21 % 20, &mut src, origin).unwrap();
    assert_eq!(src.video_decodes(), 4);
}

fn bin() -> assert_cmd::Command {
    assert_cmd::Command::cargo_bin("surgemark").unwrap()
}

#[test]
fn info_export_frame_and_ffmpeg_absent() {
    require_ffmpeg();
    let path = dir().join("foxglove_video_cdr.mcap");
    let out = bin().args(["info", "--json"]).arg(&path).output().unwrap();
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let h264 = v[0]["images"]
        .as_array()
        .unwrap()
        .iter()
        .find(|i| i["topic"] == "/fg/video/h264")
        .unwrap()
        .clone();
    assert_eq!(h264["schema"], "foxglove_msgs/msg/CompressedVideo");
    assert_eq!(
        (h264["frames"].as_u64(), h264["width"].as_u64()),
        (Some(45), Some(64))
    );
    assert!((h264["rate_hz"].as_f64().unwrap() - 30.0).abs() < 0.01);

    // Frame 37 (7 after the keyframe at 30) by time: the same picture as decoding the whole stream.
    let tmp = tempfile::tempdir().unwrap();
    let png = tmp.path().join("f.png");
    let run = |envs: &[(&str, &str)]| {
        let mut c = bin();
        for (k, v) in envs {
            c.env(k, v);
        }
        c.args(["export", "frame"])
            .arg(&path)
            .args(["--stream", "/fg/video/h264", "--time", "1.234", "--out"])
            .arg(&png)
            .output()
            .unwrap()
    };
    let out = run(&[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains("frame 37 of /fg/video/h264 at 1.233 s (64×48)"),
        "{said}"
    );
    let exp = expected();
    let want = &exp["files"]["foxglove_video_cdr.mcap"]["topics"]["/fg/video/h264"]["frames"][37];
    check_pixels(
        &image::open(&png).unwrap().to_rgb8(),
        want,
        "export frame 37",
    );

    let out = run(&[("SURGEMARK_FFMPEG", "/nonexistent/ffmpeg")]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("image stream /fg/video/h264, frame 37 at 1.233 s")
            && err.contains(ffmpeg::INSTALL_HINT),
        "{err}"
    );
}
