//! Fetching a frame's bytes: from the memory-mapped MCAP file (decompressing the chunk it sits in,
//! the last chunk kept for the next frame), from memory, or from a video file through `ffmpeg`: a frame just
//! after the last one served (playback) is read on from a running `ffmpeg` ([`ffmpeg::Sequential`]), any other
//! frame is sought ([`ffmpeg::frame`]).

use super::annexb::{self, Codec};
use super::decode::{self, ImageError, Picture};
use super::ffmpeg;
use crate::session::images::{FrameLoc, ImageKind, ImageSource, ImageStream, MessageEncoding};
use image::RgbImage;
use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// A frame that cannot be shown, with the stream, frame and time it is about.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("image stream {stream}, frame {index} at {time_s:.3} s: {message}")]
pub struct FrameError {
    pub stream: String,
    pub index: usize,
    /// Seconds from the session's start.
    pub time_s: f64,
    pub message: String,
}

/// A video frame at most this many frames after the last one served is read on from the running `ffmpeg`
/// (decoding and discarding the frames between) instead of sought: on a 640×480 JIGSAWS video a seek costs
/// 0.31 s and reading on under 10 ms a frame (benches/video.rs), so 15 frames read and dropped cost less than
/// one seek.
pub const READ_AHEAD_FRAMES: u64 = 15;

/// Compressed-video frames (`foxglove.CompressedVideo`) decoded after the one asked for, kept for playback:
/// one ffmpeg run serves a second of 30 Hz video.
pub const VIDEO_AHEAD_FRAMES: usize = 30;

/// How far back a compressed-video frame's keyframe is looked for (a minute at 30 Hz; encoders put one every
/// few seconds).
pub const MAX_KEYFRAME_DISTANCE: usize = 1800;

/// At most this many bytes of decoded compressed-video frames are kept (at least the frame asked for).
const VIDEO_CACHE_BYTES: usize = 64 << 20;

/// Decoded frames `first..first + frames.len()` of a compressed-video stream.
struct VideoRun {
    stream: String,
    first: usize,
    frames: Vec<RgbImage>,
}

/// Reads frame bytes of the streams of one file.
pub struct FrameSource {
    path: PathBuf,
    map: Option<memmap2::Mmap>,
    /// The file's length and modification time when it was mapped: a file replaced or rewritten since
    /// is not read through the old map (a truncated mapped file would fault) nor with the old frame index.
    mapped_stamp: Option<(u64, Option<std::time::SystemTime>)>,
    /// The last decompressed chunk: its file offset and records.
    chunk: Option<(u64, Arc<Vec<u8>>)>,
    /// The last video frame served: file and frame.
    last_video: Option<(PathBuf, u64)>,
    /// The running reader of playback, if any.
    sequential: Option<ffmpeg::Sequential>,
    /// The last compressed-video frames decoded.
    video_run: Option<VideoRun>,
    /// How many ffmpeg runs decoded compressed video.
    video_decodes: u64,
}

impl std::fmt::Debug for FrameSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameSource")
            .field("path", &self.path)
            .finish()
    }
}

impl FrameSource {
    /// A source for `path` (mapped at the first fetch that needs the file).
    pub fn new(path: &Path) -> FrameSource {
        FrameSource {
            path: path.to_path_buf(),
            map: None,
            mapped_stamp: None,
            chunk: None,
            last_video: None,
            sequential: None,
            video_run: None,
            video_decodes: 0,
        }
    }

    /// How many times ffmpeg was run to decode compressed-video frames (playback should need one run per
    /// [`VIDEO_AHEAD_FRAMES`] frames).
    pub fn video_decodes(&self) -> u64 {
        self.video_decodes
    }

    /// The codec and Annex B data of frame `i` of a compressed-video stream.
    fn video_unit(
        &mut self,
        stream: &ImageStream,
        i: usize,
        kind: ImageKind,
        encoding: MessageEncoding,
    ) -> Result<(Codec, Vec<u8>), String> {
        let loc = &stream.frames[i].loc;
        let msg = self.message(loc)?;
        let p = decode::parse(&msg, kind, encoding).map_err(|e| e.to_string())?;
        let Picture::Video { format, data } = p else {
            return Err("not a video frame".into());
        };
        let codec = Codec::of_format(&format).ok_or_else(|| {
            format!("unknown video format {format:?} (h264 or h265; vp9 and av1 are not read)")
        })?;
        if !annexb::has_nal_units(&data) {
            return Err(format!(
                "the {format} data has no NAL unit start code (not an Annex B byte stream)"
            ));
        }
        Ok((codec, data.into_owned()))
    }

    /// Frame `k` of a compressed-video stream (H.264 / H.265, `foxglove.CompressedVideo`): the access units
    /// from the last keyframe carrying its parameter sets (see [`annexb::starts_run`]) through frame `k` and
    /// up to [`VIDEO_AHEAD_FRAMES`] after it are decoded by one ffmpeg run, and the frames from `k` on kept, so
    /// playback mostly reads from memory.
    pub fn compressed_video(
        &mut self,
        stream: &ImageStream,
        k: usize,
        kind: ImageKind,
        encoding: MessageEncoding,
    ) -> Result<RgbImage, String> {
        if let Some(r) = &self.video_run
            && r.stream == stream.name
            && k >= r.first
            && k < r.first + r.frames.len()
        {
            return Ok(r.frames[k - r.first].clone());
        }
        let (codec, target) = self.video_unit(stream, k, kind, encoding)?;
        let mut units = vec![target];
        let mut start = k;
        while !units.last().is_some_and(|u| annexb::starts_run(codec, u)) {
            if start == 0 {
                return Err(format!(
                    "no keyframe with its parameter sets at or before frame {k} (the recording starts inside a \
                     group of pictures): frames before the stream's first keyframe cannot be decoded"
                ));
            }
            if k - start >= MAX_KEYFRAME_DISTANCE {
                return Err(format!(
                    "no keyframe with its parameter sets in the {MAX_KEYFRAME_DISTANCE} frames before frame {k}"
                ));
            }
            start -= 1;
            let (c, u) = self
                .video_unit(stream, start, kind, encoding)
                .map_err(|e| {
                    format!("frame {start}, on the way back to frame {k}'s keyframe: {e}")
                })?;
            if c != codec {
                return Err(format!(
                    "the stream changes codec between frames {start} and {}",
                    start + 1
                ));
            }
            units.push(u);
        }
        units.reverse();
        let through_k = units.len();
        let end = (k + VIDEO_AHEAD_FRAMES).min(stream.frames.len() - 1);
        for i in k + 1..=end {
            match self.video_unit(stream, i, kind, encoding) {
                Ok((c, u)) if c == codec => units.push(u),
                _ => break,
            }
        }
        let runs = &mut self.video_decodes;
        let mut decode = |units: &[Vec<u8>]| {
            let fed = units.len();
            *runs += 1;
            let (frames, n) =
                ffmpeg::decode_stream(codec.demuxer(), units.concat(), k - start, fed)?;
            if n != fed {
                return Err(format!(
                    "ffmpeg decoded {n} pictures from the {fed} frames {start}–{} (one of them cannot be decoded)",
                    start + fed - 1
                ));
            }
            Ok(frames)
        };
        // A frame after `k` that does not decode must not cost frame `k`: then only the run through `k`.
        let mut frames = match decode(&units) {
            Ok(f) => f,
            Err(_) if units.len() > through_k => decode(&units[..through_k])?,
            Err(e) => return Err(e),
        };
        let Some(first) = frames.first() else {
            return Err(format!("ffmpeg gave no frame {k}"));
        };
        let img = first.clone();
        frames.truncate((VIDEO_CACHE_BYTES / img.as_raw().len().max(1)).max(1));
        self.video_run = Some(VideoRun {
            stream: stream.name.clone(),
            first: k,
            frames,
        });
        Ok(img)
    }

    /// Frame `k` of the video at `path`: read on from the running reader when `k` is just after the last
    /// frame served ([`READ_AHEAD_FRAMES`]), else sought. A reader that fails is dropped (its child killed)
    /// and the frame sought instead, so an error is the seek's.
    pub fn video_frame(&mut self, path: &Path, k: u64) -> Result<RgbImage, String> {
        // Frames `from..=from + READ_AHEAD_FRAMES` of `path` count as "just after" `from`.
        let near = |p: &Path, from: u64| p == path && k >= from && k - from <= READ_AHEAD_FRAMES;
        let playing = self
            .last_video
            .as_ref()
            .is_some_and(|(p, last)| k > *last && near(p, *last));
        if playing {
            let reusable = self
                .sequential
                .as_ref()
                .is_some_and(|s| near(s.path(), s.position()));
            if !reusable {
                self.sequential = None;
                self.sequential = ffmpeg::Sequential::open(path, k).ok();
            }
            if let Some(s) = &mut self.sequential {
                let skip = k - s.position();
                match s.skip(skip).and_then(|()| s.next_frame()) {
                    Ok(img) => {
                        self.last_video = Some((path.to_path_buf(), k));
                        return Ok(img);
                    }
                    // A hung decoder was stopped: say so now rather than wait for a seek that may hang too.
                    Err(e) if e.contains("stopped it") => {
                        self.sequential = None;
                        self.last_video = None;
                        return Err(e);
                    }
                    Err(_) => self.sequential = None,
                }
            }
        } else {
            self.sequential = None;
        }
        let got = ffmpeg::frame(path, k);
        self.last_video = got.is_ok().then(|| (path.to_path_buf(), k));
        got
    }

    /// Stop the running playback reader (its `ffmpeg` is killed): playback paused. The next frame is sought, or
    /// starts a new reader.
    pub fn release(&mut self) {
        self.sequential = None;
    }

    /// The frame the running playback reader gives next, `None` when none runs (the last video frame was
    /// sought, or there was none).
    pub fn reader_position(&self) -> Option<u64> {
        self.sequential.as_ref().map(|s| s.position())
    }

    fn bytes(&mut self) -> Result<&[u8], String> {
        let now = std::fs::metadata(&self.path)
            .map(|m| (m.len(), m.modified().ok()))
            .map_err(|e| {
                format!(
                    "cannot read {} (deleted or moved since it was opened?): {e}",
                    self.path.display()
                )
            })?;
        if let Some(was) = self.mapped_stamp
            && was != now
        {
            self.map = None;
            self.chunk = None;
            return Err(format!(
                "{} changed on disk since it was opened (replaced or rewritten): reopen the session to show its frames",
                self.path.display()
            ));
        }
        if self.map.is_none() {
            let f = std::fs::File::open(&self.path)
                .map_err(|e| format!("cannot open {}: {e}", self.path.display()))?;
            // SAFETY: read-only map of a recording that is not modified while it is shown (as in
            // `session::load`).
            let m = unsafe { memmap2::Mmap::map(&f) }
                .map_err(|e| format!("cannot map {}: {e}", self.path.display()))?;
            self.map = Some(m);
            self.mapped_stamp = Some(now);
        }
        Ok(self.map.as_deref().unwrap_or(&[]))
    }

    /// The serialised message of a frame.
    pub fn message(&mut self, loc: &FrameLoc) -> Result<Cow<'_, [u8]>, String> {
        match loc {
            FrameLoc::Inline(b) => Ok(Cow::Owned(b.to_vec())),
            FrameLoc::File { offset, len } => {
                let b = self.bytes()?;
                let (a, e) = (*offset as usize, *offset as usize + *len as usize);
                b.get(a..e).map(Cow::Borrowed).ok_or_else(|| {
                    format!(
                        "the message at byte {a} is beyond the end of the file ({} bytes)",
                        b.len()
                    )
                })
            }
            FrameLoc::Chunk { chunk, offset, len } => {
                let records = match &self.chunk {
                    Some((at, r)) if at == chunk => r.clone(),
                    _ => {
                        let r = Arc::new(crate::session::mcap::read::chunk_records(
                            self.bytes()?,
                            *chunk as usize,
                        )?);
                        self.chunk = Some((*chunk, r.clone()));
                        r
                    }
                };
                let (a, e) = (*offset as usize, *offset as usize + *len as usize);
                records.get(a..e).map(|s| Cow::Owned(s.to_vec())).ok_or_else(|| {
                    format!("the message at byte {a} of the chunk at byte {chunk} is beyond the chunk's end")
                })
            }
            FrameLoc::VideoFrame(_) => Err("not a message: a video frame".into()),
        }
    }
}

/// Decode frame `index` of `stream` to RGB. `origin_ns` is the session's start (for the time in errors).
pub fn decode_frame(
    stream: &ImageStream,
    index: usize,
    src: &mut FrameSource,
    origin_ns: i64,
) -> Result<RgbImage, FrameError> {
    let err = |message: String| FrameError {
        stream: stream.name.clone(),
        index,
        time_s: stream
            .frames
            .get(index)
            .map_or(0.0, |f| (f.time_ns - origin_ns) as f64 * 1e-9),
        message,
    };
    let frame = stream
        .frames
        .get(index)
        .ok_or_else(|| err(format!("the stream has {} frames", stream.frames.len())))?;
    match &stream.source {
        ImageSource::Mcap { kind, encoding, .. } if kind.is_video() => src
            .compressed_video(stream, index, *kind, *encoding)
            .map_err(err),
        ImageSource::Mcap { kind, encoding, .. } => {
            let data = src.message(&frame.loc).map_err(err)?;
            let p = decode::parse(&data, *kind, *encoding)
                .map_err(|e: ImageError| err(e.to_string()))?;
            decode::to_rgb(&p).map_err(|e| err(e.to_string()))
        }
        ImageSource::Video { path } => {
            let FrameLoc::VideoFrame(k) = frame.loc else {
                return Err(err("a video stream's frame is not a video frame".into()));
            };
            src.video_frame(path, k).map_err(err)
        }
    }
}

/// The frame size of `stream` without decoding a frame where the container says it: a video file's AVI header
/// (other containers: `ffprobe`), the header of the first JPEG / PNG message, a raw image's fields. Compressed
/// video (H.264 / H.265 messages) decodes its first frame. `surgemark info` reports this.
pub fn frame_size(
    stream: &ImageStream,
    src: &mut FrameSource,
    origin_ns: i64,
) -> Result<(u32, u32), FrameError> {
    let Some(first) = stream.frames.first() else {
        return Err(FrameError {
            stream: stream.name.clone(),
            index: 0,
            time_s: 0.0,
            message: "no frames".into(),
        });
    };
    let err = |message: String| FrameError {
        stream: stream.name.clone(),
        index: 0,
        time_s: (first.time_ns - origin_ns) as f64 * 1e-9,
        message,
    };
    match &stream.source {
        ImageSource::Video { path } => match crate::session::jigsaws::avi_frame_size(path) {
            Some(size) => Ok(size),
            None => ffmpeg::info(path).map(|i| (i.width, i.height)).map_err(err),
        },
        ImageSource::Mcap { kind, .. } if kind.is_video() => {
            decode_frame(stream, 0, src, origin_ns).map(|img| (img.width(), img.height()))
        }
        ImageSource::Mcap { kind, encoding, .. } => {
            let data = src.message(&first.loc).map_err(err)?;
            let p = decode::parse(&data, *kind, *encoding).map_err(|e| err(e.to_string()))?;
            decode::dimensions(&p).map_err(|e| err(e.to_string()))
        }
    }
}
