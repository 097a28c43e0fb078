//! JIGSAWS videos (`video/<Trial>_capture1.avi`): found by `load_task`, recorded by `import jigsaws` and read
//! back by `load_session`, frame k shown at kinematics row k, decoded by ffmpeg with a seek or read on in
//! playback, and the bad inputs (no video, a video shorter than the kinematics, a corrupt video, no ffmpeg).
//!
//! The test videos are written here with ffmpeg: frame k is one solid colour, R = 6k, G = 255 − 6k, B = 40,
//! 64×48 at 30 frames/s in an .avi, so a decoded pixel names its frame: FFV1 (lossless, every frame a
//! keyframe), and MPEG-4 with B-frames like the JIGSAWS videos, whose decoded frames are time-stamped from one
//! frame in (1/30 s), so a seek by time alone would give frame k − 1. These tests need ffmpeg and fail, saying
//! so, without it (`.ci/run` installs it); only the test of a missing ffmpeg does not.

use assert_cmd::Command;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::OnceLock;
use surgemark::cli::import::import_jigsaws;
use surgemark::session::images::{FrameLoc, ImageSource, ImageStream};
use surgemark::session::jigsaws::{self, COLUMNS, TaskLoad};
use surgemark::session::load_session;
use surgemark::video::{FrameSource, decode_frame, ffmpeg};

const W: u32 = 64;
const H: u32 = 48;
/// Frames of the test video.
const VIDEO_FRAMES: usize = 40;

fn bin() -> Command {
    Command::cargo_bin("surgemark").unwrap()
}

/// The colour of frame k of the test video (B far from the grey, 130, of a frame decoded without its keyframe).
fn colour(k: usize) -> [u8; 3] {
    [(6 * k) as u8, (255 - 6 * k) as u8, 40]
}

/// How the test videos are encoded.
#[derive(Clone, Copy)]
enum Codec {
    /// Lossless, intra only.
    Ffv1,
    /// MPEG-4 part 2 with 2 B-frames and a keyframe every 12 frames, at the best quality.
    Mpeg4BFrames,
}

fn require_ffmpeg() {
    assert!(
        ffmpeg::available(),
        "these tests need ffmpeg (and ffprobe) on PATH: apt-get install ffmpeg (.ci/run installs it)"
    );
}

/// Write the test video of `frames` frames to `path` with ffmpeg (raw RGB frames on its stdin).
fn write_video(path: &Path, frames: usize, codec: Codec) {
    require_ffmpeg();
    let encode: &[&str] = match codec {
        Codec::Ffv1 => &["-c:v", "ffv1", "-pix_fmt", "bgr0"],
        Codec::Mpeg4BFrames => &["-c:v", "mpeg4", "-q:v", "1", "-bf", "2", "-g", "12"],
    };
    let mut child = std::process::Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24"])
        .args(["-s", &format!("{W}x{H}"), "-r", "30", "-i", "-"])
        .args(encode)
        .arg(path)
        .stdin(Stdio::piped())
        .spawn()
        .expect("ffmpeg runs");
    let mut stdin = child.stdin.take().unwrap();
    for k in 0..frames {
        let px = colour(k);
        let frame: Vec<u8> = (0..W * H).flat_map(|_| px).collect();
        stdin.write_all(&frame).unwrap();
    }
    drop(stdin);
    assert!(child.wait().unwrap().success(), "ffmpeg wrote {path:?}");
}

/// A kinematics file of `rows` rows of 76 numbers (smooth, distinct per column).
fn write_kinematics(path: &Path, rows: usize) {
    let text: String = (0..rows)
        .map(|k| {
            let row: Vec<String> = (0..COLUMNS)
                .map(|c| format!("{:.6}", ((k * 7 + c * 13) as f64 * 0.01).sin()))
                .collect();
            row.join(" ") + "\n"
        })
        .collect();
    std::fs::write(path, text).unwrap();
}

/// A Suturing task folder in `root`:
/// - B001: 40 rows, `capture1` = the 40-frame FFV1 video, `capture2` = the 40-frame MPEG-4 one;
/// - B002: 60 rows, `capture1` = the 40-frame FFV1 video (shorter than the kinematics);
/// - C001: 40 rows, `capture1` = random bytes, no `capture2`;
/// - D001: 40 rows, no video.
fn write_task(root: &Path) -> PathBuf {
    let task = root.join("Suturing");
    let kin = task.join("kinematics/AllGestures");
    let video = task.join("video");
    std::fs::create_dir_all(&kin).unwrap();
    std::fs::create_dir_all(task.join("transcriptions")).unwrap();
    std::fs::create_dir_all(&video).unwrap();
    for (trial, rows) in [
        ("Suturing_B001", 40),
        ("Suturing_B002", 60),
        ("Suturing_C001", 40),
        ("Suturing_D001", 40),
    ] {
        write_kinematics(&kin.join(format!("{trial}.txt")), rows);
    }
    std::fs::write(
        task.join("transcriptions/Suturing_B001.txt"),
        "1 20 G1 \n21 40 G2 \n",
    )
    .unwrap();
    std::fs::write(
        task.join("meta_file_Suturing.txt"),
        "Suturing_B001\tE\t25\t5\t5\t5\t5\t3\t2\nSuturing_B002\tE\t20\t4\t4\t4\t4\t2\t2\n\
         Suturing_C001\tN\t10\t2\t2\t2\t2\t1\t1\nSuturing_D001\tI\t15\t3\t3\t3\t3\t2\t1\n",
    )
    .unwrap();
    let good = video.join("Suturing_B001_capture1.avi");
    write_video(&good, VIDEO_FRAMES, Codec::Ffv1);
    write_video(
        &video.join("Suturing_B001_capture2.avi"),
        VIDEO_FRAMES,
        Codec::Mpeg4BFrames,
    );
    std::fs::copy(&good, video.join("Suturing_B002_capture1.avi")).unwrap();
    // Deterministic junk (an LCG), no AVI header anywhere.
    let mut x: u32 = 12345;
    let junk: Vec<u8> = (0..20_000)
        .map(|_| {
            x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
            (x >> 16) as u8
        })
        .collect();
    std::fs::write(video.join("Suturing_C001_capture1.avi"), junk).unwrap();
    task
}

struct Fixture {
    task: PathBuf,
    load: TaskLoad,
    /// `import jigsaws` of the task into this folder.
    imported: PathBuf,
}

/// Made once per test process under Cargo's per-target temporary folder.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("jigsaws_video");
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        let task = write_task(&root);
        let load = jigsaws::load_task(&task, None).unwrap();
        let imported = root.join("imported");
        import_jigsaws(&task, &imported, None).unwrap();
        Fixture {
            task,
            load,
            imported,
        }
    })
}

fn trial(name: &str) -> &'static jigsaws::Trial {
    fixture()
        .load
        .trials
        .iter()
        .find(|t| t.name == name)
        .unwrap_or_else(|| panic!("{name} not loaded"))
}

fn camera<'a>(s: &'a surgemark::session::Session, name: &str) -> &'a ImageStream {
    s.images
        .iter()
        .find(|i| i.name == name)
        .unwrap_or_else(|| panic!("no {name} stream in {:?}", s.images))
}

fn left(s: &surgemark::session::Session) -> &ImageStream {
    camera(s, "left")
}

fn video_path(im: &ImageStream) -> &Path {
    match &im.source {
        ImageSource::Video { path } => path,
        other => panic!("{} is not a video stream: {other:?}", im.name),
    }
}

/// The pixel at the centre of `img`.
fn centre(img: &image::RgbImage) -> [u8; 3] {
    img.get_pixel(img.width() / 2, img.height() / 2).0
}

/// The frame whose colour `px` is: the nearest colour (sum of absolute differences), which must be within 9
/// (MPEG-4 at its best quality is off by up to 3 per channel here, FFV1 not at all; neighbouring frames are
/// 12 apart, a grey frame more than 90).
fn frame_of(px: [u8; 3]) -> Option<usize> {
    let d = |k: usize| -> i32 {
        px.iter()
            .zip(colour(k))
            .map(|(&a, b)| (a as i32 - b as i32).abs())
            .sum()
    };
    let k = (0..VIDEO_FRAMES).min_by_key(|&k| d(k))?;
    (d(k) <= 9).then_some(k)
}

fn is_frame(px: [u8; 3], k: usize) -> bool {
    frame_of(px) == Some(k)
}

#[test]
fn load_task_gives_a_left_stream_with_a_frame_per_kinematics_row() {
    let f = fixture();
    let b = trial("Suturing_B001");
    let names: Vec<&str> = b.session.images.iter().map(|i| i.name.as_str()).collect();
    assert_eq!(names, vec!["left", "right"]);
    assert_eq!(
        video_path(camera(&b.session, "right")),
        std::path::absolute(f.task.join("video/Suturing_B001_capture2.avi")).unwrap()
    );
    assert_eq!(camera(&b.session, "right").frames, left(&b.session).frames);
    let l = left(&b.session);
    assert_eq!(l.schema, "video");
    let expected = std::path::absolute(f.task.join("video/Suturing_B001_capture1.avi")).unwrap();
    assert_eq!(
        l.source,
        ImageSource::Video {
            path: expected.clone()
        }
    );
    assert!(expected.is_absolute());
    let rows = &b.session.stream("/PSM1/measured_cp").unwrap().timestamps;
    assert_eq!(rows.len(), 40);
    assert_eq!(l.frames.len(), rows.len());
    for (k, (fr, &t)) in l.frames.iter().zip(rows).enumerate() {
        assert_eq!(fr.time_ns, t, "frame {k}");
        assert_eq!(fr.loc, FrameLoc::VideoFrame(k as u64));
    }
    assert_eq!(
        (l.frames[1].time_ns, l.frames[30].time_ns),
        (33_333_333, 1_000_000_000)
    );
    // No video: no stream, and no warning about it.
    let d = trial("Suturing_D001");
    assert!(d.session.images.is_empty());
    assert!(
        !d.warnings.iter().any(|w| w.contains("video")),
        "{:?}",
        d.warnings
    );
    // The shorter video and the corrupt one are not looked into at load: a frame per row all the same.
    assert_eq!(left(&trial("Suturing_B002").session).frames.len(), 60);
    // C001 has capture1 only: no right stream.
    let c = &trial("Suturing_C001").session;
    let names: Vec<&str> = c.images.iter().map(|i| i.name.as_str()).collect();
    assert_eq!(names, vec!["left"]);
    assert_eq!(left(c).frames.len(), 40);
}

#[test]
fn frame_k_is_kinematics_row_k() {
    let s = &trial("Suturing_B001").session;
    let l = left(s);
    let origin = surgemark::video::origin_ns(s);
    assert_eq!(origin, 0);
    // The MPEG-4 video's frames are time-stamped from one frame in, the FFV1 one's from 0.
    let first_s = |im: &ImageStream| ffmpeg::info(video_path(im)).unwrap().first_s;
    assert_eq!(first_s(l), 0.0);
    assert!((first_s(camera(s, "right")) - 1.0 / 30.0).abs() < 1e-3);
    // Frames in an order that is never "the next frame", so each is fetched alone: decoded from the start
    // (frames 0–28, before 1 s) or sought (29 on).
    for im in [l, camera(s, "right")] {
        let mut src = FrameSource::new(Path::new(""));
        // (Each is before the last or more than READ_AHEAD_FRAMES after it.)
        for k in [0, 39, 7, 33, 1, 20, 2, 28, 3, 30, 4, 29] {
            let img = decode_frame(im, k, &mut src, origin).unwrap();
            assert_eq!((img.width(), img.height()), (W, H));
            assert_eq!(
                frame_of(centre(&img)),
                Some(k),
                "{} frame {k}: {:?}",
                im.name,
                centre(&img)
            );
            assert_eq!(src.reader_position(), None);
        }
    }
    // A cursor between rows 10 and 11: the nearer row's frame.
    let (t10, t11) = (l.frames[10].time_ns, l.frames[11].time_ns);
    let near10 = l.nearest(t10 + (t11 - t10) * 4 / 10).unwrap();
    let near11 = l.nearest(t10 + (t11 - t10) * 6 / 10).unwrap();
    assert_eq!((near10, near11), (10, 11));
    let img = decode_frame(l, near11, &mut FrameSource::new(Path::new("")), origin).unwrap();
    assert!(is_frame(centre(&img), 11), "{:?}", centre(&img));
}

#[test]
fn playback_reads_on_and_gives_the_seeks_pixels() {
    let l = left(&trial("Suturing_B001").session);
    let path = video_path(l);
    // Playback through decode_frame: 5, 6, …, 14, then skips ahead (17, 25 within the read-ahead), then back.
    // After each frame: the position of the running reader (None: the frame was sought). The first frame
    // is sought; 6 starts the reader; 17 and 25 read on past the frames between; 3 (back) and 33 (more than
    // READ_AHEAD_FRAMES ahead of 17) are sought and stop the reader; 4 and 34 start it again.
    let plan: [(usize, Option<u64>); 17] = [
        (5, None),
        (6, Some(7)),
        (7, Some(8)),
        (8, Some(9)),
        (9, Some(10)),
        (10, Some(11)),
        (11, Some(12)),
        (12, Some(13)),
        (13, Some(14)),
        (14, Some(15)),
        (17, Some(18)),
        (25, Some(26)),
        (3, None),
        (4, Some(5)),
        (5, Some(6)),
        (33, None),
        (34, Some(35)),
    ];
    let mut src = FrameSource::new(Path::new(""));
    for (k, reader) in plan {
        let played = decode_frame(l, k, &mut src, 0).unwrap();
        assert_eq!(src.reader_position(), reader, "after frame {k}");
        let sought = ffmpeg::frame(path, k as u64).unwrap();
        assert_eq!(played.as_raw(), sought.as_raw(), "frame {k}");
        assert!(
            is_frame(centre(&played), k),
            "frame {k}: {:?}",
            centre(&played)
        );
    }
    assert_eq!(surgemark::video::fetch::READ_AHEAD_FRAMES, 15);
    // The reader itself: from frame 30 to the end of the video, then the end is an error, and stays one.
    let mut seq = ffmpeg::Sequential::open(path, 30).unwrap();
    assert_eq!(seq.position(), 30);
    for k in 30..VIDEO_FRAMES {
        let img = seq.next_frame().unwrap();
        assert_eq!(
            img.as_raw(),
            ffmpeg::frame(path, k as u64).unwrap().as_raw(),
            "frame {k}"
        );
    }
    let e = seq.next_frame().unwrap_err();
    assert!(
        e.contains("no frame 40") && e.contains("Suturing_B001_capture1.avi"),
        "{e}"
    );
    assert_eq!(seq.next_frame().unwrap_err(), e);
    // Skipping reads and discards.
    let mut seq = ffmpeg::Sequential::open(path, 2).unwrap();
    seq.skip(9).unwrap();
    assert_eq!(seq.position(), 11);
    assert!(is_frame(centre(&seq.next_frame().unwrap()), 11));
    // The MPEG-4 video with B-frames: playback from before and from after the first second, frame by frame.
    let r = camera(&trial("Suturing_B001").session, "right");
    for start in [0, 26, 31] {
        let mut src = FrameSource::new(Path::new(""));
        for k in start..(start + 8).min(VIDEO_FRAMES) {
            let played = decode_frame(r, k, &mut src, 0).unwrap();
            assert_eq!(frame_of(centre(&played)), Some(k), "right frame {k}");
            let sought = ffmpeg::frame(video_path(r), k as u64).unwrap();
            assert_eq!(played.as_raw(), sought.as_raw(), "right frame {k}");
        }
        assert!(src.reader_position().is_some());
    }
}

#[test]
fn import_records_the_video_and_load_session_reads_it_back() {
    let f = fixture();
    let direct = left(&trial("Suturing_B001").session);
    let s = load_session(&f.imported.join("Suturing_B001.mcap")).unwrap();
    assert!(s.meta.warnings.is_empty(), "{:?}", s.meta.warnings);
    let l = left(&s);
    assert_eq!(l, direct, "the same stream as load_task's");
    assert_eq!(s.images, trial("Suturing_B001").session.images);
    let img = decode_frame(l, 23, &mut FrameSource::new(Path::new("")), 0).unwrap();
    assert!(is_frame(centre(&img), 23), "{:?}", centre(&img));
    let img = decode_frame(
        camera(&s, "right"),
        31,
        &mut FrameSource::new(Path::new("")),
        0,
    )
    .unwrap();
    assert!(is_frame(centre(&img), 31), "{:?}", centre(&img));
    // The trial without a video has no video record and no stream.
    let d = load_session(&f.imported.join("Suturing_D001.mcap")).unwrap();
    assert!(d.images.is_empty());
    // The recorded path is absolute: a copy of the MCAP in another folder still finds the video.
    let moved = f.imported.join("moved");
    std::fs::create_dir_all(&moved).unwrap();
    let copy = moved.join("Suturing_B001.mcap");
    std::fs::copy(f.imported.join("Suturing_B001.mcap"), &copy).unwrap();
    assert_eq!(left(&load_session(&copy).unwrap()), direct);
}

#[test]
fn missing_video_after_import_is_a_warning_and_no_stream() {
    require_ffmpeg();
    let dir = tempfile::tempdir().unwrap();
    let task = dir.path().join("Suturing");
    std::fs::create_dir_all(task.join("kinematics/AllGestures")).unwrap();
    std::fs::create_dir_all(task.join("video")).unwrap();
    write_kinematics(&task.join("kinematics/AllGestures/Suturing_B001.txt"), 40);
    let video = task.join("video/Suturing_B001_capture2.avi");
    write_video(&video, VIDEO_FRAMES, Codec::Ffv1);
    let out = dir.path().join("out");
    import_jigsaws(&task, &out, None).unwrap();
    let mcap = out.join("Suturing_B001.mcap");
    let names: Vec<String> = load_session(&mcap)
        .unwrap()
        .images
        .iter()
        .map(|i| i.name.clone())
        .collect();
    assert_eq!(names, vec!["right"]);
    std::fs::remove_file(&video).unwrap();
    let s = load_session(&mcap).unwrap();
    assert!(s.images.is_empty());
    assert_eq!(s.streams.len(), 12, "the kinematics load as before");
    assert!(
        s.meta.warnings.iter().any(|w| w.contains("surgemark.video")
            && w.contains("the right video")
            && w.contains("Suturing_B001_capture2.avi is missing")),
        "{:?}",
        s.meta.warnings
    );
}

#[test]
fn info_lists_the_video_stream() {
    let f = fixture();
    let out = bin()
        .args(["info"])
        .arg(f.imported.join("Suturing_B001.mcap"))
        .assert()
        .success();
    let text = String::from_utf8_lossy(&out.get_output().stdout).into_owned();
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("left "))
        .unwrap_or_else(|| panic!("no left line in:\n{text}"));
    assert!(line.contains("40 frames"), "{line}");
    assert!(line.contains("30.00 Hz"), "{line}");
    assert!(line.contains("video"), "{line}");
    assert!(line.contains("64×48"), "{line}");
    let right = text
        .lines()
        .find(|l| l.trim_start().starts_with("right "))
        .unwrap_or_else(|| panic!("no right line in:\n{text}"));
    assert!(
        right.contains("40 frames") && right.contains("64×48"),
        "{right}"
    );
}

#[test]
fn export_frame_writes_the_frame_of_the_time() {
    let f = fixture();
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("f.png");
    // 0.51 s from the start: nearest row 15 (0.500 s; row 16 is at 0.533 s).
    let out = bin()
        .args(["export", "frame"])
        .arg(f.imported.join("Suturing_B001.mcap"))
        .args(["--time", "0.51", "--out"])
        .arg(&png)
        .assert()
        .success();
    let text = String::from_utf8_lossy(&out.get_output().stdout).into_owned();
    assert!(
        text.contains("frame 15 of left at 0.500 s (64×48)"),
        "{text}"
    );
    let img = image::open(&png).unwrap().to_rgb8();
    assert_eq!((img.width(), img.height()), (W, H));
    assert!(is_frame(centre(&img), 15), "{:?}", centre(&img));
    // The right camera at 1.2 s: row 36.
    bin()
        .args(["export", "frame"])
        .arg(f.imported.join("Suturing_B001.mcap"))
        .args(["--time", "1.2", "--stream", "right", "--out"])
        .arg(&png)
        .assert()
        .success();
    let img = image::open(&png).unwrap().to_rgb8();
    assert_eq!(frame_of(centre(&img)), Some(36), "{:?}", centre(&img));
}

#[test]
fn a_video_shorter_than_the_kinematics_fails_per_frame_beyond_its_end() {
    let s = &trial("Suturing_B002").session;
    let l = left(s);
    // Playback across the end of the video: 37, 38, 39 decode; 40 and 41 are errors naming stream and frame.
    let mut src = FrameSource::new(Path::new(""));
    for k in 37..40 {
        let img = decode_frame(l, k, &mut src, 0).unwrap();
        assert!(is_frame(centre(&img), k), "frame {k}");
    }
    for k in [40, 41, 55] {
        let e = decode_frame(l, k, &mut src, 0).unwrap_err();
        assert_eq!((e.stream.as_str(), e.index), ("left", k));
        let msg = e.to_string();
        assert!(
            msg.starts_with(&format!("image stream left, frame {k} at "))
                && msg.contains(&format!("ffmpeg gave no frame {k} of"))
                && msg.contains("Suturing_B002_capture1.avi"),
            "{msg}"
        );
    }
    assert_eq!(src.reader_position(), None, "a failed reader is dropped");
    // A frame the stream does not have at all.
    let e = decode_frame(l, 60, &mut src, 0).unwrap_err();
    assert!(e.to_string().contains("the stream has 60 frames"), "{e}");
    // Frames before the end still decode after the errors.
    assert!(is_frame(
        centre(&decode_frame(l, 12, &mut src, 0).unwrap()),
        12
    ));
}

#[test]
fn a_corrupt_video_is_an_error_naming_the_file() {
    require_ffmpeg();
    let l = left(&trial("Suturing_C001").session);
    let mut src = FrameSource::new(Path::new(""));
    for k in [0, 1, 2] {
        let e = decode_frame(l, k, &mut src, 0).unwrap_err().to_string();
        assert!(
            e.starts_with(&format!("image stream left, frame {k} at "))
                && e.contains("ffprobe cannot read")
                && e.contains("Suturing_C001_capture1.avi"),
            "{e}"
        );
    }
    assert!(ffmpeg::Sequential::open(video_path(l), 0).is_err());
}

#[test]
fn without_ffmpeg_the_session_loads_and_frames_say_how_to_install_it() {
    // Needs no ffmpeg itself: the video is any file (only its existence counts at load), and ffmpeg is made
    // absent for the child processes only.
    let dir = tempfile::tempdir().unwrap();
    let task = dir.path().join("Suturing");
    std::fs::create_dir_all(task.join("kinematics/AllGestures")).unwrap();
    std::fs::create_dir_all(task.join("video")).unwrap();
    write_kinematics(&task.join("kinematics/AllGestures/Suturing_B001.txt"), 40);
    std::fs::write(
        task.join("video/Suturing_B001_capture1.avi"),
        b"not decoded",
    )
    .unwrap();
    let out = dir.path().join("out");
    let absent = "/nonexistent/ffmpeg";
    bin()
        .env("SURGEMARK_FFMPEG", absent)
        .args(["import", "jigsaws"])
        .arg(&task)
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    let mcap = out.join("Suturing_B001.mcap");
    let info = bin()
        .env("SURGEMARK_FFMPEG", absent)
        .arg("info")
        .arg(&mcap)
        .assert()
        .success();
    let text = String::from_utf8_lossy(&info.get_output().stdout).into_owned();
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("left "))
        .unwrap_or_else(|| panic!("no left line in:\n{text}"));
    assert!(line.contains("40 frames"), "{line}");
    assert!(line.contains(ffmpeg::INSTALL_HINT), "{line}");
    let png = dir.path().join("f.png");
    let e = bin()
        .env("SURGEMARK_FFMPEG", absent)
        .args(["export", "frame"])
        .arg(&mcap)
        .args(["--time", "0.2", "--out"])
        .arg(&png)
        .assert()
        .failure()
        .code(1);
    let err = String::from_utf8_lossy(&e.get_output().stderr).into_owned();
    assert!(
        err.contains("image stream left, frame 6 at 0.200 s") && err.contains(ffmpeg::INSTALL_HINT),
        "{err}"
    );
    assert!(!png.exists());
}

/// The AVI header's frame count, and an annotated trial whose video is not its kinematics' recording:
/// skipped by `load_task` / `import jigsaws` with both counts named, kept with a warning by
/// `--keep-mismatched`; a trial without a transcription, or whose counts differ by a little, is kept.
#[test]
fn a_video_that_is_not_the_kinematics_recording_skips_the_annotated_trial() {
    let f = fixture();
    assert_eq!(
        jigsaws::avi_frame_count(&f.task.join("video/Suturing_B001_capture1.avi")),
        Some(VIDEO_FRAMES as u64)
    );
    assert_eq!(
        jigsaws::avi_frame_count(&f.task.join("video/Suturing_B001_capture2.avi")),
        Some(VIDEO_FRAMES as u64)
    );
    // Junk and a missing file have no count.
    assert_eq!(
        jigsaws::avi_frame_count(&f.task.join("video/Suturing_C001_capture1.avi")),
        None
    );
    assert_eq!(
        jigsaws::avi_frame_count(&f.task.join("video/nothing.avi")),
        None
    );
    // The tolerance: 60 frames (2 s) or 5 % of the rows, whichever is more.
    assert!(!jigsaws::video_mismatch(1830, 1835));
    assert!(!jigsaws::video_mismatch(100, 160));
    assert!(jigsaws::video_mismatch(100, 161));
    assert!(!jigsaws::video_mismatch(2000, 2100));
    assert!(jigsaws::video_mismatch(2000, 2101));
    assert!(jigsaws::video_mismatch(1849, 1379), "Knot_Tying_F005");

    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("jigsaws_video_mismatch");
    let _ = std::fs::remove_dir_all(&root);
    let task = root.join("Knot_Tying");
    let kin = task.join("kinematics/AllGestures");
    std::fs::create_dir_all(&kin).unwrap();
    std::fs::create_dir_all(task.join("transcriptions")).unwrap();
    std::fs::create_dir_all(task.join("video")).unwrap();
    // B001: 200 rows, annotated, a 40-frame video (not its recording). C001: 200 rows, the same video,
    // no transcription. D001: 40 rows, annotated, its 40-frame video.
    for (trial, rows) in [
        ("Knot_Tying_B001", 200),
        ("Knot_Tying_C001", 200),
        ("Knot_Tying_D001", 40),
    ] {
        write_kinematics(&kin.join(format!("{trial}.txt")), rows);
        std::fs::copy(
            f.task.join("video/Suturing_B001_capture1.avi"),
            task.join(format!("video/{trial}_capture1.avi")),
        )
        .unwrap();
    }
    for trial in ["Knot_Tying_B001", "Knot_Tying_D001"] {
        std::fs::write(
            task.join(format!("transcriptions/{trial}.txt")),
            "1 20 G1 \n21 40 G12 \n",
        )
        .unwrap();
    }
    let load = jigsaws::load_task(&task, None).unwrap();
    let names: Vec<&str> = load.trials.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names, ["Knot_Tying_C001", "Knot_Tying_D001"]);
    assert_eq!(load.skipped.len(), 1);
    let s = &load.skipped[0];
    assert_eq!(s.trial, "Knot_Tying_B001");
    for part in [
        "200 rows",
        "Knot_Tying_B001_capture1.avi",
        "40 frames",
        "--keep-mismatched",
    ] {
        assert!(s.reason.contains(part), "{part} not in {:?}", s.reason);
    }
    let kept = jigsaws::load_task_with(&task, None, true).unwrap();
    assert_eq!(kept.trials.len(), 3);
    assert!(kept.skipped.is_empty());
    let b = kept
        .trials
        .iter()
        .find(|t| t.name == "Knot_Tying_B001")
        .unwrap();
    assert!(b.annotation.is_some());
    assert!(
        b.warnings.iter().any(|w| w.contains("declares 40 frames")),
        "{:?}",
        b.warnings
    );

    // The command line: skipped and reported, or imported with --keep-mismatched.
    let out = root.join("imported");
    let o = bin()
        .args(["import", "jigsaws"])
        .arg(&task)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report = String::from_utf8_lossy(&o.stdout);
    assert!(report.contains("imported 2 trial(s)"), "{report}");
    assert!(
        report.contains("skipped Knot_Tying_B001: its kinematics have 200 rows"),
        "{report}"
    );
    assert!(!out.join("Knot_Tying_B001.mcap").exists());
    let out2 = root.join("kept");
    let o = bin()
        .args(["import", "jigsaws", "--keep-mismatched"])
        .arg(&task)
        .arg("--out")
        .arg(&out2)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("imported 3 trial(s)"));
    assert!(out2.join("Knot_Tying_B001.mcap").is_file());
    assert!(
        out2.join("Knot_Tying_B001.jigsaws.annotation.json")
            .is_file()
    );
}
