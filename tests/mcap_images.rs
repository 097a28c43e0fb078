//! Image streams in MCAP files written by an independent writer (Python `mcap` / `mcap_ros2` +
//! Pillow, tests/fixtures/images, made by scripts/fixtures/make_image_fixtures.py): every format
//! indexed at load with its frame times, decoded to the pixels Pillow decodes, the nearest frame at
//! a cursor time, and the bad frames as errors naming stream, frame and problem.

use serde_json::Value;
use std::path::{Path, PathBuf};
use surgemark::session::images::{FrameLoc, ImageSource};
use surgemark::session::load_session;
use surgemark::video::{FrameSource, decode_frame, origin_ns};

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/images")
}

fn expected() -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir().join("expected.json")).unwrap()).unwrap()
}

/// JPEG decoders differ by a few levels (Pillow / libjpeg-turbo against zune-jpeg).
const JPEG_TOLERANCE: i32 = 12;

#[test]
fn every_fixture_stream_is_indexed_and_decodes_to_the_writers_pixels() {
    let exp = expected();
    let mut frames_checked = 0;
    let mut errors_checked = 0;
    for (file, f) in exp["files"].as_object().unwrap() {
        let path = dir().join(file);
        let s = load_session(&path).unwrap_or_else(|e| panic!("{file}: {e}"));
        let origin = origin_ns(&s);
        let mut src = FrameSource::new(&path);
        for (topic, t) in f["topics"].as_object().unwrap() {
            if t["kind"] == "kinematics" {
                assert!(s.stream(topic).is_some(), "{file} {topic}");
                continue;
            }
            let im = s
                .images
                .iter()
                .find(|i| i.name == *topic)
                .unwrap_or_else(|| panic!("{file}: no image stream {topic}"));
            assert_eq!(im.schema, t["schema"].as_str().unwrap(), "{file} {topic}");
            assert!(
                s.stream(topic).is_none(),
                "{file} {topic}: an image topic is not a plot stream"
            );
            let frames = t["frames"].as_array().unwrap();
            assert_eq!(im.frames.len(), frames.len(), "{file} {topic}");
            match &im.source {
                ImageSource::Mcap { path: p, .. } => assert_eq!(p, &path),
                other => panic!("{other:?}"),
            }
            for (k, (fr, want)) in im.frames.iter().zip(frames).enumerate() {
                // The message's own stamp (1 ms after the log time) is the frame's time.
                assert_eq!(
                    fr.time_ns,
                    want["stamp"].as_i64().unwrap(),
                    "{file} {topic} frame {k}"
                );
                // Indexed, not held: a place in the file.
                let chunked = f["chunked"].as_bool().unwrap();
                match (&fr.loc, chunked) {
                    (FrameLoc::Chunk { .. }, true) | (FrameLoc::File { .. }, false) => {}
                    (loc, _) => panic!("{file} {topic} frame {k}: {loc:?}"),
                }
                let got = decode_frame(im, k, &mut src, origin);
                if want["status"] != "ok" {
                    let e = got.expect_err("a bad frame is an error");
                    let text = e.to_string();
                    assert!(
                        text.starts_with(&format!("image stream {topic}, frame {k} at ")),
                        "{text}"
                    );
                    let problem = match want["status"].as_str().unwrap() {
                        "truncated jpeg" | "random bytes" => "the jpeg data cannot be decoded",
                        "size mismatch" => "it needs 2304 bytes, the message has 100",
                        "unknown encoding" => "unknown image encoding \"yuv422_weird\"",
                        "unknown format" => "unknown compressed format \"webp2\"",
                        other => panic!("status {other}"),
                    };
                    assert!(text.contains(problem), "{text}");
                    errors_checked += 1;
                    continue;
                }
                let img = got.unwrap_or_else(|e| panic!("{file}: {e}"));
                assert_eq!(img.width() as u64, want["width"].as_u64().unwrap());
                assert_eq!(img.height() as u64, want["height"].as_u64().unwrap());
                let exact = want["exact"].as_bool().unwrap();
                for p in want["pixels"].as_array().unwrap() {
                    let (x, y) = (
                        p["x"].as_u64().unwrap() as u32,
                        p["y"].as_u64().unwrap() as u32,
                    );
                    let rgb: Vec<i32> = p["rgb"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|v| v.as_i64().unwrap() as i32)
                        .collect();
                    let px = img.get_pixel(x, y).0;
                    for c in 0..3 {
                        let d = (px[c] as i32 - rgb[c]).abs();
                        let tol = if exact { 0 } else { JPEG_TOLERANCE };
                        assert!(
                            d <= tol,
                            "{file} {topic} frame {k} ({x},{y}): {px:?} vs {rgb:?}"
                        );
                    }
                }
                frames_checked += 1;
            }
        }
    }
    // 3 frames × (1 + 1 + 7 + 2 + 3 + 1) streams + 300, and 12 bad ones less the valid first frames.
    assert_eq!(frames_checked, 3 * 15 + 300 + 1);
    assert_eq!(errors_checked, 2 + 3 + 3 + 3);
}

#[test]
fn the_frame_nearest_a_cursor_time_and_chunks_fetched_in_any_order() {
    let path = dir().join("long_jpeg.mcap");
    let s = load_session(&path).unwrap();
    let im = &s.images[0];
    assert_eq!(im.frames.len(), 300);
    assert!((im.rate_hz() - 30.0).abs() < 0.01, "{}", im.rate_hz());
    let origin = origin_ns(&s);
    // Pose and image stamps both start 1 ms after t0: frame k is at k/30 s of the session.
    assert_eq!(origin, 1_700_000_000_001_000_000);
    let at = |secs: f64| im.nearest(origin + (secs * 1e9) as i64).unwrap();
    assert_eq!(at(0.0), 0);
    assert_eq!(at(5.0), 150);
    assert_eq!(at(5.0 + 0.4 / 30.0), 150);
    assert_eq!(at(5.0 + 0.6 / 30.0), 151);
    assert_eq!(at(-3.0), 0);
    assert_eq!(at(100.0), 299);
    // Several chunks, fetched backwards and forwards: the same pixels as in file order.
    let mut chunks: Vec<u64> = im
        .frames
        .iter()
        .filter_map(|f| match f.loc {
            FrameLoc::Chunk { chunk, .. } => Some(chunk),
            _ => None,
        })
        .collect();
    chunks.dedup();
    assert!(chunks.len() >= 10, "{} chunks", chunks.len());
    let mut src = FrameSource::new(&path);
    let forward: Vec<_> = [0usize, 1, 150, 299]
        .iter()
        .map(|&k| decode_frame(im, k, &mut src, origin).unwrap())
        .collect();
    let mut src = FrameSource::new(&path);
    let backward: Vec<_> = [299usize, 150, 1, 0]
        .iter()
        .map(|&k| decode_frame(im, k, &mut src, origin).unwrap())
        .collect();
    for (a, b) in forward.iter().zip(backward.iter().rev()) {
        assert_eq!(a, b);
    }
    assert_ne!(forward[0], forward[1], "neighbouring frames differ");
    let e = decode_frame(im, 300, &mut src, origin).unwrap_err();
    assert_eq!(
        e.to_string(),
        "image stream /endoscope/left/compressed, frame 300 at 0.000 s: the stream has 300 frames"
    );
}

#[test]
fn info_lists_image_streams_and_export_frame_writes_the_nearest_frame() {
    let path = dir().join("long_jpeg.mcap");
    let out = assert_cmd::Command::cargo_bin("surgemark")
        .unwrap()
        .args(["info", "--json"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let im = &v[0]["images"][0];
    assert_eq!(im["topic"], "/endoscope/left/compressed");
    assert_eq!(im["frames"], 300);
    assert_eq!(im["width"], 64);
    assert_eq!(im["height"], 48);
    assert!((im["rate_hz"].as_f64().unwrap() - 30.0).abs() < 0.01);

    let tmp = tempfile::tempdir().unwrap();
    let png = tmp.path().join("f.png");
    let out = assert_cmd::Command::cargo_bin("surgemark")
        .unwrap()
        .args(["export", "frame"])
        .arg(&path)
        .args(["--time", "5.01", "--out"])
        .arg(&png)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        said.contains("frame 150 of /endoscope/left/compressed at 5.000 s (64×48)"),
        "{said}"
    );
    let written = image::open(&png).unwrap().to_rgb8();
    let s = load_session(&path).unwrap();
    let direct = decode_frame(
        &s.images[0],
        150,
        &mut FrameSource::new(&path),
        origin_ns(&s),
    )
    .unwrap();
    assert_eq!(written, direct);

    // Bad requests are errors naming the problem.
    let run = |args: &[&str], file: &Path| {
        let o = assert_cmd::Command::cargo_bin("surgemark")
            .unwrap()
            .args(["export", "frame"])
            .arg(file)
            .args(args)
            .arg("--out")
            .arg(&png)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(1));
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let e = run(&["--time", "1", "--stream", "/nope"], &path);
    assert!(
        e.contains("no image stream \"/nope\" (it has /endoscope/left/compressed)"),
        "{e}"
    );
    let e = run(
        &["--time", "0.2", "--stream", "/bad/corrupt_jpeg"],
        &dir().join("bad_images.mcap"),
    );
    assert!(
        e.contains(
            "image stream /bad/corrupt_jpeg, frame 2 at 0.200 s: the jpeg data cannot be decoded"
        ),
        "{e}"
    );
    let plain = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/mcap/mcap_ros2_everything_lz4.mcap");
    let e = run(&["--time", "1"], &plain);
    assert!(e.contains("the session has no image stream"), "{e}");
}
