//! The video path with a decoder that misbehaves: a fake `ffmpeg` (a shell script named by
//! `SURGEMARK_FFMPEG`, with the real `ffprobe` beside it) that hangs, exits early or writes garbage,
//! as told by a file it reads at each start. Each case asserts the message the pane gets and that
//! the player answers the next request (recovered). Also: a paused player keeps no `ffmpeg` alive,
//! and a video or MCAP file deleted or replaced while open gives a message, not a panic.
//!
//! The fake is named by a process-wide variable, which other tests (whose decoders must be the real ffmpeg) may
//! not see: the one test that runs a decoder runs in a child process of its own, with the variable set there
//! only. The decoder timeout is set to 1 s so a hang costs a second; every wait for a reply has a generous safety
//! limit, and nothing is timed.

use crate::own_process;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, channel};
use std::time::Duration;
use surgemark::session::images::{FrameLoc, FrameRef, ImageSource, ImageStream};
use surgemark::video::player::{FrameReply, FrameRequest, Player};
use surgemark::video::{FrameSource, decode_frame};

const W: u32 = 32;
const H: u32 = 24;
const FRAMES: usize = 200;
/// The safety net of every wait: far above what any answer needs.
const SAFETY: Duration = Duration::from_secs(60);

fn which(name: &str) -> PathBuf {
    let out = std::process::Command::new("sh")
        .args(["-c", &format!("command -v {name}")])
        .output()
        .expect("sh");
    let p = String::from_utf8_lossy(&out.stdout).trim().to_string();
    assert!(
        !p.is_empty(),
        "this test needs {name} on PATH: apt-get install ffmpeg (.ci/run installs it)"
    );
    PathBuf::from(p)
}

/// A 32×24 FFV1 video whose frame k is one solid colour with red = k (+ `shift`).
fn write_video(path: &Path, shift: u8) {
    let mut child = std::process::Command::new(which("ffmpeg"))
        .args(["-v", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24"])
        .args(["-s", &format!("{W}x{H}"), "-r", "30", "-i", "-"])
        .args(["-c:v", "ffv1", "-pix_fmt", "bgr0"])
        .arg(path)
        .stdin(Stdio::piped())
        .spawn()
        .expect("ffmpeg runs");
    let mut stdin = child.stdin.take().expect("stdin");
    for k in 0..FRAMES {
        let px = [(k as u8).wrapping_add(shift), 100, 40];
        let frame: Vec<u8> = (0..W * H).flat_map(|_| px).collect();
        stdin.write_all(&frame).expect("write");
    }
    drop(stdin);
    assert!(child.wait().expect("wait").success());
}

/// The fake: `mode` says what it does; `ok` runs the real ffmpeg (recording the pids of playback
/// readers, the runs without `-frames:v`), `hang` sleeps, `crash` exits 1 with a message, `garbage`
/// writes a few bytes and exits 0, `play-hang` seeks with the real one but hangs as a playback reader.
fn write_fake(dir: &Path) -> PathBuf {
    let ffmpeg = which("ffmpeg");
    let ffprobe = which("ffprobe");
    let fake = dir.join("ffmpeg");
    let script = format!(
        r#"#!/bin/sh
mode=$(cat "{dir}/mode")
seek=no
for a in "$@"; do [ "$a" = "-frames:v" ] && seek=yes; done
case "$mode" in
  hang) exec sleep 600 ;;
  crash) echo "fake ffmpeg: crashed on purpose" >&2; exit 1 ;;
  garbage) printf 'this is not a video frame'; exit 0 ;;
  play-hang) [ "$seek" = no ] && exec sleep 600 ;;
esac
[ "$seek" = no ] && echo $$ >> "{dir}/readers"
exec "{ffmpeg}" "$@"
"#,
        dir = dir.display(),
        ffmpeg = ffmpeg.display()
    );
    std::fs::write(&fake, script).expect("fake");
    std::os::unix::fs::symlink(&ffprobe, dir.join("ffprobe")).expect("ffprobe link");
    std::process::Command::new("chmod")
        .arg("+x")
        .arg(&fake)
        .status()
        .expect("chmod");
    fake
}

fn set_mode(dir: &Path, mode: &str) {
    std::fs::write(dir.join("mode"), mode).expect("mode");
}

struct Pane {
    player: Player,
    replies: Receiver<FrameReply<[u8; 3]>>,
    stream: Arc<ImageStream>,
}

impl Pane {
    /// Ask for frame k and wait for its answer: the first pixel, or the message.
    fn show(&self, k: usize) -> Result<[u8; 3], String> {
        assert!(self.player.request(FrameRequest {
            session: 0,
            stream: self.stream.clone(),
            index: k,
            origin_ns: 0,
            size: (10, 10),
        }));
        loop {
            let r = self
                .replies
                .recv_timeout(SAFETY)
                .expect("the player answers");
            if r.index == k {
                return r.result;
            }
        }
    }
}

fn alive(pid: i32) -> bool {
    // The player reaps what it kills, so a pid that answers signal 0 is a live process.
    unsafe { libc::kill(pid, 0) == 0 }
}

/// The child's folder (the fake, its mode file, the video), made by the parent.
const DIR: &str = "SURGEMARK_TEST_FAKE_FFMPEG_DIR";

#[test]
fn a_misbehaving_decoder_gives_a_message_and_the_player_recovers() {
    const TEST: &str = "a_misbehaving_decoder_gives_a_message_and_the_player_recovers";
    if !own_process::is_child(module_path!(), TEST) {
        let dir = tempfile::tempdir().expect("tempdir");
        let fake = write_fake(dir.path());
        own_process::run(
            module_path!(),
            TEST,
            &[
                ("SURGEMARK_FFMPEG", fake.as_os_str()),
                ("SURGEMARK_FFMPEG_TIMEOUT_S", "1".as_ref()),
                (DIR, dir.path().as_os_str()),
            ],
        );
        return;
    }
    let dir = PathBuf::from(std::env::var_os(DIR).expect("the parent names the folder"));
    let video = dir.join("capture1.avi");
    write_video(&video, 0);
    set_mode(&dir, "ok");
    let stream = Arc::new(ImageStream {
        name: "left".into(),
        schema: "video".into(),
        source: ImageSource::Video {
            path: video.clone(),
        },
        frames: (0..FRAMES)
            .map(|k| FrameRef {
                time_ns: k as i64 * 33_333_333,
                loc: FrameLoc::VideoFrame(k as u64),
            })
            .collect(),
    });
    let (tx, replies) = channel();
    let player = Player::spawn(
        |img, _| Ok(img.get_pixel(0, 0).0),
        move |r| {
            let _ = tx.send(r);
        },
    )
    .expect("player");
    let pane = Pane {
        player,
        replies,
        stream,
    };
    let red = |k: usize| [k as u8, 100, 40];
    assert_eq!(pane.show(3), Ok(red(3)));

    // A hung seek: stopped, said so; the next frame decodes.
    set_mode(&dir, "hang");
    let e = pane.show(90).expect_err("a hung ffmpeg gives no frame");
    assert!(
        e.contains("gave nothing in 1.0 s") && e.contains("stopped it"),
        "{e}"
    );
    assert!(e.contains("frame 90"), "{e}");
    set_mode(&dir, "ok");
    assert_eq!(pane.show(91), Ok(red(91)), "recovered after the hang");

    // An ffmpeg that exits at once with a message: the message reaches the pane.
    set_mode(&dir, "crash");
    let e = pane.show(120).expect_err("a crashed ffmpeg gives no frame");
    assert!(e.contains("fake ffmpeg: crashed on purpose"), "{e}");
    set_mode(&dir, "ok");
    assert_eq!(pane.show(121), Ok(red(121)));

    // Garbage on stdout (too few bytes for a frame).
    set_mode(&dir, "garbage");
    let e = pane.show(150).expect_err("garbage is no frame");
    assert!(e.contains("gave no frame 150"), "{e}");
    set_mode(&dir, "ok");
    assert_eq!(pane.show(151), Ok(red(151)));

    // Playback whose reader hangs: the frame after the sought one times out, then playback goes on
    // with a sought frame.
    set_mode(&dir, "play-hang");
    assert_eq!(pane.show(40), Ok(red(40)));
    let e = pane.show(41).expect_err("the hung reader gives no frame");
    assert!(
        e.contains("gave no frame 41") && e.contains("stopped it"),
        "{e}"
    );
    set_mode(&dir, "ok");
    assert_eq!(pane.show(42), Ok(red(42)));

    // Playback, then a pause: the reader's ffmpeg is gone and the player still answers.
    let _ = std::fs::remove_file(dir.join("readers"));
    for k in 60..66 {
        assert_eq!(pane.show(k), Ok(red(k)), "playing frame {k}");
    }
    let readers = std::fs::read_to_string(dir.join("readers")).expect("a reader ran");
    let pids: Vec<i32> = readers
        .lines()
        .filter_map(|l| l.trim().parse().ok())
        .collect();
    assert!(!pids.is_empty(), "playback read on from one ffmpeg");
    let deadline = std::time::Instant::now() + SAFETY;
    while pids.iter().any(|&p| alive(p)) {
        assert!(
            std::time::Instant::now() < deadline,
            "a paused player keeps ffmpeg {pids:?} alive"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(pane.show(66), Ok(red(66)), "resumes after the pause");

    // The video deleted while open: a message; replaced: the new file's frames.
    std::fs::remove_file(&video).expect("delete");
    let e = pane.show(10).expect_err("no file, no frame");
    assert!(e.contains("missing") && e.contains("capture1.avi"), "{e}");
    write_video(&video, 7);
    assert_eq!(
        pane.show(11),
        Ok([18, 100, 40]),
        "the replacing video's frame"
    );
}

/// An MCAP whose frames are shown, rewritten on disk while open: a message naming the file instead
/// of reading through a stale (or truncated) map.
#[test]
fn an_mcap_rewritten_while_open_gives_a_message() {
    let dir = tempfile::tempdir().expect("tempdir");
    let src =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_sessions/suturing/suturing_E1_001.mcap");
    let path = dir.path().join("s.mcap");
    std::fs::copy(&src, &path).expect("copy");
    let s = surgemark::session::load_session(&path).expect("load");
    let stream = s.images.first().expect("the sample sessions have a camera");
    let mut fs = FrameSource::new(&path);
    decode_frame(stream, 0, &mut fs, 0).expect("frame 0 decodes");
    let bytes = std::fs::read(&path).expect("read");
    std::fs::write(&path, &bytes[..bytes.len() / 3]).expect("truncate in place");
    let last = stream.frames.len() - 1;
    let e = decode_frame(stream, last, &mut fs, 0).expect_err("the file changed");
    assert!(
        e.message.contains("changed on disk") && e.message.contains("s.mcap"),
        "{e}"
    );
    std::fs::remove_file(&path).expect("delete");
    let e = decode_frame(stream, 1, &mut fs, 0).expect_err("the file is gone");
    assert!(e.message.contains("deleted or moved"), "{e}");
}
