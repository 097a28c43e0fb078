//! Video files (JIGSAWS `video/<Trial>_capture1.avi`) through an external `ffmpeg` / `ffprobe`
//! process: an optional run-time dependency. Without it the video pane says how to install it and
//! everything else works.

use image::RgbImage;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;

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

/// Whether `ffmpeg` runs.
pub fn available() -> bool {
    Command::new(program("ffmpeg"))
        .arg("-version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Frame rate and size of a video file's first video stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VideoInfo {
    pub fps: f64,
    pub width: u32,
    pub height: u32,
}

static INFO: Mutex<Option<HashMap<PathBuf, VideoInfo>>> = Mutex::new(None);

/// `ffprobe` of the file (cached per path).
pub fn info(path: &Path) -> Result<VideoInfo, String> {
    if let Some(i) = INFO
        .lock()
        .ok()
        .and_then(|m| m.as_ref()?.get(path).copied())
    {
        return Ok(i);
    }
    if !path.is_file() {
        return Err(format!("the video file {} is missing", path.display()));
    }
    let out = Command::new(program("ffprobe"))
        .args(["-v", "error", "-select_streams", "v:0", "-show_entries"])
        .arg("stream=r_frame_rate,width,height")
        .args(["-of", "csv=p=0"])
        .arg(path)
        .output()
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => INSTALL_HINT.to_string(),
            _ => format!("ffprobe cannot run: {e}"),
        })?;
    if !out.status.success() {
        return Err(format!(
            "ffprobe cannot read {}: {}",
            path.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let parts: Vec<&str> = text.trim().split(',').collect();
    let parse = || -> Option<VideoInfo> {
        let (w, h, r) = (parts.first()?, parts.get(1)?, parts.get(2)?);
        let fps = match r.split_once('/') {
            Some((a, b)) => a.parse::<f64>().ok()? / b.parse::<f64>().ok()?,
            None => r.parse().ok()?,
        };
        (fps.is_finite() && fps > 0.0).then_some(VideoInfo {
            fps,
            width: w.parse().ok()?,
            height: h.parse().ok()?,
        })
    };
    let i = parse().ok_or_else(|| {
        format!(
            "{}: no video stream with a frame rate and size (ffprobe said {:?})",
            path.display(),
            text.trim()
        )
    })?;
    if let Ok(mut m) = INFO.lock() {
        m.get_or_insert_with(HashMap::new)
            .insert(path.to_path_buf(), i);
    }
    Ok(i)
}

/// Frame `k` (from 0) of the video, as RGB.
pub fn frame(path: &Path, k: u64) -> Result<RgbImage, String> {
    let i = info(path)?;
    // Seeking to the frame's time (input seeking is frame-accurate when decoding); +¼ frame so
    // rounding never lands on the previous frame.
    let t = (k as f64 + 0.25) / i.fps;
    let out = Command::new(program("ffmpeg"))
        .args(["-v", "error", "-ss", &format!("{t:.6}"), "-i"])
        .arg(path)
        .args(["-frames:v", "1", "-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .stdin(Stdio::null())
        .output()
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => INSTALL_HINT.to_string(),
            _ => format!("ffmpeg cannot run: {e}"),
        })?;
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
