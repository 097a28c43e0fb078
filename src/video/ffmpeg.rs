//! Video files (JIGSAWS `video/<Trial>_capture1.avi`) through an external `ffmpeg` / `ffprobe`
//! process: an optional run-time dependency. Without it the video pane says how to install it and
//! everything else works.

use image::RgbImage;
use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, sync_channel};
use std::sync::{Arc, Mutex};

/// What the pane and `export frame` say when `ffmpeg` cannot be run.
pub const INSTALL_HINT: &str = "video files are decoded by ffmpeg, which is not installed: install it (Debian/Ubuntu: `apt install ffmpeg`, macOS: `brew install ffmpeg`) and reopen";

/// The program run for decoding (`SURGEMARK_FFMPEG` overrides `ffmpeg`; `ffprobe` is looked up beside it).
fn program(name: &str) -> PathBuf {
    match std::env::var_os("SURGEMARK_FFMPEG") {
        Some(p) if name == "ffmpeg" => PathBuf::from(p),
        Some(p) => PathBuf::from(p).with_file_name(name),
        None => PathBuf::from(name),
    }
}

/// How long an `ffmpeg` / `ffprobe` may go without giving what was asked (a frame, the probe) before it is
/// killed: `SURGEMARK_FFMPEG_TIMEOUT_S` seconds, default 8 (a seek on a 640×480 JIGSAWS video takes 0.31 s).
/// A hung decoder then costs the pane one message, not the player.
pub fn timeout() -> std::time::Duration {
    let s = std::env::var("SURGEMARK_FFMPEG_TIMEOUT_S")
        .ok()
        .and_then(|v| v.trim().parse::<f64>().ok())
        .filter(|s| s.is_finite() && *s > 0.0)
        .unwrap_or(8.0);
    std::time::Duration::from_secs_f64(s)
}

/// Put the child in its own process group, so that killing it also kills what it started (a wrapper script's
/// decoder), and nothing keeps its pipes open after a kill.
fn own_group(cmd: &mut Command) -> &mut Command {
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt as _;
        cmd.process_group(0);
    }
    cmd
}

/// Kill a child started with [`own_group`] and everything in its group, and reap it.
fn kill_group(child: &mut Child) {
    #[cfg(unix)]
    if let Ok(pid) = i32::try_from(child.id()) {
        // SAFETY: kill(2) on the child's own process group (its pid, see `own_group`); no memory involved.
        unsafe {
            libc::kill(-pid, libc::SIGKILL);
        }
    }
    let _ = child.kill();
    let _ = child.wait();
}

/// Run `cmd` to its end with its output collected, killing it (and its group) when it takes longer than
/// [`timeout`]: `what` names it in the message ("ffmpeg, for frame 3 of a.avi").
fn output_within(cmd: &mut Command, what: &str) -> Result<std::process::Output, std::io::Error> {
    let mut child = own_group(cmd)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    let collect = |pipe: Option<Box<dyn Read + Send>>| {
        let (tx, rx) = std::sync::mpsc::channel();
        if let Some(mut p) = pipe {
            let _ = std::thread::Builder::new()
                .name("ffmpeg-output".into())
                .spawn(move || {
                    let mut all = Vec::new();
                    let _ = p.read_to_end(&mut all);
                    let _ = tx.send(all);
                });
        }
        rx
    };
    let out = collect(
        child
            .stdout
            .take()
            .map(|p| Box::new(p) as Box<dyn Read + Send>),
    );
    let err = collect(
        child
            .stderr
            .take()
            .map(|p| Box::new(p) as Box<dyn Read + Send>),
    );
    let limit = timeout();
    let deadline = std::time::Instant::now() + limit;
    let status = loop {
        match child.try_wait()? {
            Some(st) => break st,
            None if std::time::Instant::now() < deadline => {
                std::thread::sleep(std::time::Duration::from_millis(5))
            }
            None => {
                kill_group(&mut child);
                return Err(std::io::Error::new(
                    std::io::ErrorKind::TimedOut,
                    format!(
                        "{what} gave nothing in {:.1} s: stopped it (the next frame starts a new one)",
                        limit.as_secs_f64()
                    ),
                ));
            }
        }
    };
    // The child has exited; its pipes close unless something it started holds them: wait a little only.
    let rest = std::time::Duration::from_millis(500);
    Ok(std::process::Output {
        status,
        stdout: out.recv_timeout(rest).unwrap_or_default(),
        stderr: err.recv_timeout(rest).unwrap_or_default(),
    })
}

/// Whether `ffmpeg` runs.
pub fn available() -> bool {
    Command::new(program("ffmpeg"))
        .arg("-version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Frame rate, size and first frame time of a video file's first video stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VideoInfo {
    pub fps: f64,
    pub width: u32,
    pub height: u32,
    /// The time of the first decoded frame (frame 0) from the file's start, in seconds: what `ffmpeg -ss`
    /// counts from. Not 0 in the JIGSAWS videos: MPEG-4 with B-frames in AVI, whose decoded frames are time
    /// stamped from 1/30 s (ffprobe `best_effort_timestamp`, the time ffmpeg's `-ss` compares with).
    pub first_s: f64,
}

/// What tells a file replaced or rewritten since it was probed: its length and modification time.
type Stamp = (u64, Option<std::time::SystemTime>);

fn stamp(path: &Path) -> Option<Stamp> {
    let m = std::fs::metadata(path).ok()?;
    Some((m.len(), m.modified().ok()))
}

static INFO: Mutex<Option<HashMap<PathBuf, (VideoInfo, Stamp)>>> = Mutex::new(None);

/// Packets ffprobe reads to find the first decoded frame's time (more than any B-frame delay).
const PROBE_PACKETS: u32 = 16;

/// `ffprobe` of the file (cached per path).
pub fn info(path: &Path) -> Result<VideoInfo, String> {
    let Some(now) = stamp(path).filter(|_| path.is_file()) else {
        return Err(format!(
            "the video file {} is missing (deleted or moved?)",
            path.display()
        ));
    };
    if let Some((i, was)) = INFO
        .lock()
        .ok()
        .and_then(|m| m.as_ref()?.get(path).copied())
        && was == now
    {
        return Ok(i);
    }
    let mut cmd = Command::new(program("ffprobe"));
    cmd.args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
        .arg("stream=r_frame_rate,width,height:format=start_time:frame=best_effort_timestamp_time")
        .arg("-read_intervals")
        .arg(format!("%+#{PROBE_PACKETS}"))
        .args(["-of", "json"])
        .arg(path);
    let out = output_within(&mut cmd, &format!("ffprobe, for {}", path.display())).map_err(
        |e| match e.kind() {
            std::io::ErrorKind::NotFound => INSTALL_HINT.to_string(),
            std::io::ErrorKind::TimedOut => e.to_string(),
            _ => format!("ffprobe cannot run: {e}"),
        },
    )?;
    if !out.status.success() {
        return Err(format!(
            "ffprobe cannot read {}: {}",
            path.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let i = parse_probe(&text).ok_or_else(|| {
        format!(
            "{}: no video stream with a frame rate and size (ffprobe said {})",
            path.display(),
            text.split_whitespace().collect::<Vec<_>>().join(" ")
        )
    })?;
    if let Ok(mut m) = INFO.lock() {
        m.get_or_insert_with(HashMap::new)
            .insert(path.to_path_buf(), (i, now));
    }
    Ok(i)
}

/// The JSON of `ffprobe -show_entries stream=r_frame_rate,width,height:format=start_time:frame=
/// best_effort_timestamp_time -of json`. Without any frame time, frame 0 counts as at the file's start.
fn parse_probe(text: &str) -> Option<VideoInfo> {
    let v: serde_json::Value = serde_json::from_str(text).ok()?;
    let st = v.get("streams")?.get(0)?;
    let r = st.get("r_frame_rate")?.as_str()?;
    let fps = match r.split_once('/') {
        Some((a, b)) => a.parse::<f64>().ok()? / b.parse::<f64>().ok()?,
        None => r.parse().ok()?,
    };
    let dim = |k: &str| st.get(k)?.as_u64().and_then(|x| u32::try_from(x).ok());
    let (width, height) = (dim("width")?, dim("height")?);
    let secs = |x: Option<&serde_json::Value>| {
        x.and_then(|x| x.as_str())
            .and_then(|x| x.parse::<f64>().ok())
            .filter(|x| x.is_finite())
    };
    let start = secs(v.get("format").and_then(|f| f.get("start_time"))).unwrap_or(0.0);
    // The first frame with a time, `j` frames in, dates frame 0 at j frames before it (a frame decoded at a
    // flush may have none).
    let first = v.get("frames").and_then(|f| f.as_array()).and_then(|f| {
        f.iter().enumerate().find_map(|(j, fr)| {
            secs(fr.get("best_effort_timestamp_time")).map(|t| t - j as f64 / fps)
        })
    });
    let first_s = first.map_or(0.0, |t| (t - start).max(0.0));
    (fps.is_finite() && fps > 0.0 && width > 0 && height > 0).then_some(VideoInfo {
        fps,
        width,
        height,
        first_s,
    })
}

/// Frames whose seek time is earlier than this are not sought but decoded from the start of the file and
/// counted: ffmpeg moves an input seek 3/23 s earlier when a stream has B-frames (`dts_heuristic` in
/// fftools), which before the file's start lands on a frame that is not a keyframe and decodes grey (seen on
/// the JIGSAWS videos for seek times below 0.12 s). Decoding up to a second of video costs about a seek.
const SEEK_FROM_S: f64 = 1.0;

/// How ffmpeg is asked for frame `k`: `Some(t)` — input seek to `t` seconds, after which frame k is the first
/// frame out; `None` — no seek: frame k is the (k+1)-th frame out.
fn seek_time(i: &VideoInfo, k: u64) -> Option<f64> {
    // ffmpeg's input seek outputs from the frame at or nearest after `t`; +¼ frame so rounding never lands on
    // the previous frame.
    let t = i.first_s + (k as f64 + 0.25) / i.fps;
    (t >= SEEK_FROM_S).then_some(t)
}

fn cannot_run(e: std::io::Error) -> String {
    match e.kind() {
        std::io::ErrorKind::NotFound => INSTALL_HINT.to_string(),
        std::io::ErrorKind::TimedOut => e.to_string(),
        _ => format!("ffmpeg cannot run: {e}"),
    }
}

/// Frame `k` (from 0) of the video, as RGB: the (k+1)-th frame a decoding from the start gives.
pub fn frame(path: &Path, k: u64) -> Result<RgbImage, String> {
    let i = info(path)?;
    let mut cmd = Command::new(program("ffmpeg"));
    cmd.args(["-v", "error", "-nostdin"]);
    match seek_time(&i, k) {
        Some(t) => {
            cmd.args(["-ss", &format!("{t:.6}"), "-i"]).arg(path);
        }
        None => {
            // `n` of the select filter counts the decoded frames from 0.
            cmd.arg("-i")
                .arg(path)
                .args(["-vf", &format!("select=eq(n\\,{k})")]);
        }
    }
    cmd.args(["-frames:v", "1", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"]);
    let out = output_within(
        &mut cmd,
        &format!("ffmpeg, asked for frame {k} of {},", path.display()),
    )
    .map_err(cannot_run)?;
    let need = i.width as usize * i.height as usize * 3;
    if !out.status.success() || out.stdout.len() < need {
        let why = String::from_utf8_lossy(&out.stderr);
        return Err(format!(
            "ffmpeg gave no frame {k} of {}{}",
            path.display(),
            if why.trim().is_empty() {
                " (the video is shorter)".to_string()
            } else {
                format!(": {}", why.trim())
            }
        ));
    }
    RgbImage::from_raw(i.width, i.height, out.stdout[..need].to_vec())
        .ok_or_else(|| "ffmpeg's frame has the wrong size".to_string())
}

/// How much of a failing child's stderr is kept for its error message.
const STDERR_KEEP: usize = 2000;

/// Successive frames of a video from one `ffmpeg` process: it decodes from frame `start` on and writes raw RGB
/// frames to its stdout, which [`Sequential::next_frame`] reads one frame at a time. Playback asks for frame
/// after frame; a seek ([`frame`]) costs a process start, a seek and a decode each time (0.31 s per frame on a
/// 640×480 JIGSAWS video, benches/video.rs: 3 frames/s, too slow for 30), a read from the running process only
/// the decode (60 consecutive frames, the first sought, at 105 frames/s). The child is killed when this is
/// dropped.
pub struct Sequential {
    path: PathBuf,
    info: VideoInfo,
    child: Child,
    /// Frames read from the child's stdout by a thread (so that a hung child costs a [`timeout`], not the
    /// caller): each a frame's bytes, or the read error that ended the stream.
    frames: Receiver<std::io::Result<Vec<u8>>>,
    /// The last bytes of the child's stderr (collected by a thread so the child never blocks on a full pipe).
    stderr: Arc<Mutex<Vec<u8>>>,
    /// The thread copying stderr; it ends when the child's stderr closes (the child exits).
    drain: Option<std::thread::JoinHandle<()>>,
    /// The frame the next [`Sequential::next_frame`] returns.
    next: u64,
    buf: Vec<u8>,
    /// The first read error; every later read repeats it (the stream is not resumed).
    failed: Option<String>,
}

impl std::fmt::Debug for Sequential {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sequential")
            .field("path", &self.path)
            .field("next", &self.next)
            .finish()
    }
}

impl Sequential {
    /// Start decoding `path` at frame `start` (from 0).
    pub fn open(path: &Path, start: u64) -> Result<Sequential, String> {
        let info = info(path)?;
        let frame_bytes = info.width as usize * info.height as usize * 3;
        // The same start as `frame`, so both paths give the same frame k. The rawvideo output has no
        // timestamps, so ffmpeg's default constant-frame-rate output is used, as for `frame`: a frame missing
        // from the file repeats the previous one in both paths.
        let seek = seek_time(&info, start);
        let mut cmd = Command::new(program("ffmpeg"));
        cmd.args(["-v", "error", "-nostdin"]);
        if let Some(t) = seek {
            cmd.args(["-ss", &format!("{t:.6}")]);
        }
        let mut child = own_group(&mut cmd)
            .arg("-i")
            .arg(path)
            .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(cannot_run)?;
        let (Some(stdout), Some(mut err)) = (child.stdout.take(), child.stderr.take()) else {
            kill_group(&mut child);
            return Err("ffmpeg was started without its output pipes".into());
        };
        let frames = match read_frames(stdout, frame_bytes) {
            Ok(rx) => rx,
            Err(e) => {
                kill_group(&mut child);
                return Err(format!("cannot start a thread for ffmpeg's frames: {e}"));
            }
        };
        let stderr = Arc::new(Mutex::new(Vec::new()));
        let keep = stderr.clone();
        let drained = std::thread::Builder::new()
            .name("ffmpeg-stderr".into())
            .spawn(move || {
                let mut chunk = [0u8; 1024];
                while let Ok(n) = err.read(&mut chunk) {
                    if n == 0 {
                        break;
                    }
                    if let Ok(mut k) = keep.lock() {
                        k.extend_from_slice(&chunk[..n]);
                        let over = k.len().saturating_sub(STDERR_KEEP);
                        k.drain(..over);
                    }
                }
            });
        let drain = match drained {
            Ok(h) => Some(h),
            Err(e) => {
                kill_group(&mut child);
                return Err(format!("cannot start a thread for ffmpeg's messages: {e}"));
            }
        };
        let mut s = Sequential {
            path: path.to_path_buf(),
            info,
            child,
            frames,
            stderr,
            drain,
            next: if seek.is_some() { start } else { 0 },
            buf: vec![0; frame_bytes],
            failed: None,
        };
        // Without a seek the output starts at frame 0.
        s.skip(start - s.next)?;
        Ok(s)
    }

    /// The video file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The frame the next [`Sequential::next_frame`] returns.
    pub fn position(&self) -> u64 {
        self.next
    }

    /// Read the next frame into `buf`.
    fn read(&mut self) -> Result<(), String> {
        if let Some(e) = &self.failed {
            return Err(e.clone());
        }
        let limit = timeout();
        let got = match self.frames.recv_timeout(limit) {
            Ok(r) => r,
            Err(RecvTimeoutError::Disconnected) => Err(std::io::ErrorKind::UnexpectedEof.into()),
            Err(RecvTimeoutError::Timeout) => {
                kill_group(&mut self.child);
                let msg = format!(
                    "ffmpeg gave no frame {} of {} in {:.1} s: stopped it (the next frame starts a new one)",
                    self.next,
                    self.path.display(),
                    limit.as_secs_f64()
                );
                self.failed = Some(msg.clone());
                return Err(msg);
            }
        };
        match got {
            Ok(b) => {
                self.buf = b;
                self.next += 1;
                Ok(())
            }
            Err(e) => {
                let why = self.finish_child();
                let msg = match (e.kind(), why.is_empty()) {
                    (std::io::ErrorKind::UnexpectedEof, true) => format!(
                        "ffmpeg gave no frame {} of {} (the video is shorter)",
                        self.next,
                        self.path.display()
                    ),
                    (std::io::ErrorKind::UnexpectedEof, false) => format!(
                        "ffmpeg gave no frame {} of {}: {why}",
                        self.next,
                        self.path.display()
                    ),
                    _ => format!(
                        "cannot read frame {} of {} from ffmpeg: {e}",
                        self.next,
                        self.path.display()
                    ),
                };
                self.failed = Some(msg.clone());
                Err(msg)
            }
        }
    }

    /// The child after its output ended: wait for it to exit (up to 2 s, then kill it) and return what it said.
    fn finish_child(&mut self) -> String {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
        loop {
            match self.child.try_wait() {
                Ok(Some(_)) => break,
                Ok(None) if std::time::Instant::now() < deadline => {
                    std::thread::sleep(std::time::Duration::from_millis(10))
                }
                _ => {
                    kill_group(&mut self.child);
                    break;
                }
            }
        }
        // The child is gone, so its stderr closes and the thread ends after copying the last message (unless
        // something the child started holds it: then it is not waited for).
        if let Some(h) = self.drain.take() {
            let deadline = std::time::Instant::now() + std::time::Duration::from_millis(500);
            while !h.is_finished() && std::time::Instant::now() < deadline {
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            if h.is_finished() {
                let _ = h.join();
            }
        }
        self.stderr
            .lock()
            .map(|k| String::from_utf8_lossy(&k).trim().to_string())
            .unwrap_or_default()
    }

    /// Decode the next frame (frame [`Sequential::position`]).
    pub fn next_frame(&mut self) -> Result<RgbImage, String> {
        self.read()?;
        RgbImage::from_raw(self.info.width, self.info.height, self.buf.clone())
            .ok_or_else(|| "ffmpeg's frame has the wrong size".to_string())
    }

    /// Read and discard `n` frames.
    pub fn skip(&mut self, n: u64) -> Result<(), String> {
        for _ in 0..n {
            self.read()?;
        }
        Ok(())
    }
}

/// Decode a raw video byte stream (`demuxer`: `h264` or `hevc`, Annex B) written to ffmpeg's stdin, one
/// picture per frame in the order given (no frame dropped or repeated: `-vsync passthrough`). Returns frames
/// `skip..skip + keep` of the output and the number of frames ffmpeg gave in all, which a caller compares with
/// the number of frames it fed to tell a frame that did not decode from the next one.
pub fn decode_stream(
    demuxer: &str,
    data: Vec<u8>,
    skip: usize,
    keep: usize,
) -> Result<(Vec<RgbImage>, usize), String> {
    let mut child = Command::new(program("ffmpeg"))
        .args(["-v", "error", "-f", demuxer, "-i", "pipe:0"])
        .args([
            "-vsync",
            "passthrough",
            "-f",
            "image2pipe",
            "-c:v",
            "ppm",
            "pipe:1",
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(cannot_run)?;
    let (Some(mut stdin), Some(stdout), Some(mut err)) =
        (child.stdin.take(), child.stdout.take(), child.stderr.take())
    else {
        let _ = child.kill();
        let _ = child.wait();
        return Err("ffmpeg was started without its pipes".into());
    };
    // Writing and reading at once: ffmpeg blocks on a full output pipe while it still has input to read.
    let writer = std::thread::Builder::new()
        .name("ffmpeg-stdin".into())
        .spawn(move || {
            use std::io::Write as _;
            // A write error means ffmpeg stopped reading (it failed); its stderr says why.
            let _ = stdin.write_all(&data);
        });
    let messages = std::thread::Builder::new()
        .name("ffmpeg-stderr".into())
        .spawn(move || {
            let mut all = Vec::new();
            let _ = err.read_to_end(&mut all);
            let over = all.len().saturating_sub(STDERR_KEEP);
            String::from_utf8_lossy(&all[over..]).trim().to_string()
        });
    let (Ok(writer), Ok(messages)) = (writer, messages) else {
        let _ = child.kill();
        let _ = child.wait();
        return Err("cannot start the threads that feed ffmpeg".into());
    };
    let mut out = std::io::BufReader::new(stdout);
    let (mut frames, mut n, mut bad) = (Vec::new(), 0usize, None);
    loop {
        match read_ppm(&mut out) {
            Ok(Some(img)) => {
                if n >= skip && frames.len() < keep {
                    frames.push(img);
                }
                n += 1;
            }
            Ok(None) => break,
            Err(e) => {
                bad = Some(e);
                let _ = child.kill();
                break;
            }
        }
    }
    let status = child.wait();
    let _ = writer.join();
    let said = messages.join().unwrap_or_default();
    if let Some(e) = bad {
        return Err(format!("cannot read ffmpeg's output: {e}"));
    }
    if n == 0 {
        let why = match (&status, said.is_empty()) {
            (_, false) => said,
            (Ok(s), true) => format!("it exited with {s} and no message"),
            (Err(e), true) => e.to_string(),
        };
        return Err(format!(
            "ffmpeg decoded no frame of the {demuxer} data: {why}"
        ));
    }
    Ok((frames, n))
}

/// One binary PPM (`P6`, 8-bit) from ffmpeg's `ppm` encoder; `None` at the end of the stream.
fn read_ppm(r: &mut impl std::io::BufRead) -> Result<Option<RgbImage>, String> {
    // Header: "P6" whitespace width whitespace height whitespace maxval, then one whitespace byte.
    let mut fields: Vec<String> = Vec::with_capacity(4);
    let mut cur = String::new();
    let mut byte = [0u8; 1];
    while fields.len() < 4 {
        match r.read(&mut byte) {
            Ok(0) if fields.is_empty() && cur.is_empty() => return Ok(None),
            Ok(0) => return Err("a frame header is cut off".into()),
            Ok(_) => {}
            Err(e) => return Err(e.to_string()),
        }
        if byte[0].is_ascii_whitespace() {
            if !cur.is_empty() {
                fields.push(std::mem::take(&mut cur));
            }
        } else if cur.len() < 16 {
            cur.push(byte[0] as char);
        } else {
            return Err("a frame header field is too long".into());
        }
    }
    let num = |s: &str| {
        s.parse::<u32>()
            .map_err(|_| format!("bad frame header field {s:?}"))
    };
    if fields[0] != "P6" {
        return Err(format!("a frame is {:?}, not a binary PPM", fields[0]));
    }
    let (w, h, max) = (num(&fields[1])?, num(&fields[2])?, num(&fields[3])?);
    if w == 0 || h == 0 || w > super::decode::MAX_SIDE || h > super::decode::MAX_SIDE || max != 255
    {
        return Err(format!("a frame is {w}×{h} with maximum {max}"));
    }
    let mut px = vec![0u8; w as usize * h as usize * 3];
    r.read_exact(&mut px)
        .map_err(|e| format!("a {w}×{h} frame is cut off: {e}"))?;
    RgbImage::from_raw(w, h, px)
        .ok_or_else(|| "a frame has the wrong size".into())
        .map(Some)
}

impl Drop for Sequential {
    fn drop(&mut self) {
        // Killing a child that has already exited fails harmlessly; `wait` reaps it either way.
        kill_group(&mut self.child);
    }
}

/// A thread reading `frame_bytes`-byte frames from `stdout` into a channel of two (the decoder runs at most
/// two frames ahead of playback); it ends at the first read error or when the receiver is dropped.
fn read_frames(
    mut stdout: ChildStdout,
    frame_bytes: usize,
) -> std::io::Result<Receiver<std::io::Result<Vec<u8>>>> {
    let (tx, rx) = sync_channel(2);
    std::thread::Builder::new()
        .name("ffmpeg-frames".into())
        .spawn(move || {
            loop {
                let mut buf = vec![0u8; frame_bytes];
                let r = stdout.read_exact(&mut buf).map(|()| buf);
                let end = r.is_err();
                if tx.send(r).is_err() || end {
                    break;
                }
            }
        })?;
    Ok(rx)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probe_gives_rate_size_and_first_frame_time() {
        // ffprobe 5.1 on JIGSAWS Suturing_B001_capture1.avi (MPEG-4 with B-frames in AVI), first frames only.
        let jigsaws = r#"{ "frames": [ { "best_effort_timestamp_time": "0.033333" },
            { "best_effort_timestamp_time": "0.066667" } ], "programs": [],
            "streams": [ { "width": 640, "height": 480, "r_frame_rate": "30/1" } ],
            "format": { "start_time": "0.000000" } }"#;
        let i = parse_probe(jigsaws).unwrap();
        assert_eq!((i.fps, i.width, i.height), (30.0, 640, 480));
        assert!((i.first_s - 1.0 / 30.0).abs() < 1e-6, "{}", i.first_s);
        // Frame 0 without a time (decoded at a flush), frame 1 at 0.1 s with start 0.05: frame 0 at 0.0167 s.
        let late = r#"{ "frames": [ {}, { "best_effort_timestamp_time": "0.100000" } ],
            "streams": [ { "width": 64, "height": 48, "r_frame_rate": "30000/1001" } ],
            "format": { "start_time": "0.050000" } }"#;
        let i = parse_probe(late).unwrap();
        assert!((i.fps - 29.97).abs() < 0.01);
        assert!(
            (i.first_s - (0.1 - 1001.0 / 30000.0 - 0.05)).abs() < 1e-6,
            "{}",
            i.first_s
        );
        // No frame times at all: frame 0 at the start.
        let none = r#"{ "frames": [ {} ], "streams": [ { "width": 8, "height": 8, "r_frame_rate": "25" } ] }"#;
        assert_eq!(parse_probe(none).unwrap().first_s, 0.0);
        // Not a video stream: no rate, a zero rate or size, or not JSON.
        for bad in [
            r#"{ "streams": [ { "width": 8, "height": 8 } ] }"#,
            r#"{ "streams": [ { "width": 8, "height": 8, "r_frame_rate": "0/0" } ] }"#,
            r#"{ "streams": [ { "width": 0, "height": 8, "r_frame_rate": "30/1" } ] }"#,
            r#"{ "streams": [] }"#,
            "",
            "{",
        ] {
            assert_eq!(parse_probe(bad), None, "{bad}");
        }
    }

    #[test]
    fn ppm_frames_are_read_one_after_another() {
        let mut data = b"P6\n2 1\n255\n".to_vec();
        data.extend_from_slice(&[1, 2, 3, 4, 5, 6]);
        data.extend_from_slice(b"P6 1 1 255\n");
        data.extend_from_slice(&[7, 8, 9]);
        let mut r = std::io::Cursor::new(data);
        let a = read_ppm(&mut r).unwrap().unwrap();
        assert_eq!(
            (a.width(), a.height(), a.as_raw().as_slice()),
            (2, 1, &[1, 2, 3, 4, 5, 6][..])
        );
        let b = read_ppm(&mut r).unwrap().unwrap();
        assert_eq!(b.as_raw().as_slice(), &[7, 8, 9]);
        assert_eq!(read_ppm(&mut r).unwrap(), None);
        for bad in [
            &b"P5\n1 1\n255\n\0"[..],
            b"P6\n1 1\n65535\n",
            b"P6\n0 1\n255\n",
            b"P6\n1 1\n255\n\x01",
            b"P6 1",
        ] {
            assert!(read_ppm(&mut std::io::Cursor::new(bad)).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn early_frames_are_decoded_from_the_start_later_ones_sought() {
        let i = VideoInfo {
            fps: 30.0,
            width: 640,
            height: 480,
            first_s: 1.0 / 30.0,
        };
        // Frame k is at first_s + k/30; +¼ frame.
        assert_eq!(seek_time(&i, 0), None);
        assert_eq!(seek_time(&i, 28), None);
        let t = seek_time(&i, 29).unwrap();
        assert!((t - (1.0 + 29.25) / 30.0).abs() < 1e-12, "{t}");
        let t = seek_time(&i, 5639).unwrap();
        assert!((t - 5640.25 / 30.0).abs() < 1e-9, "{t}");
    }
}
