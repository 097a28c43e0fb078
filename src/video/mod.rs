//! Endoscope images: decoding the frames of a session's image streams (`session::images`) — MCAP
//! image messages (jpeg / png / raw pixels) and video files through `ffmpeg` — and a background
//! player that decodes the frame nearest a time without ever blocking its caller. No UI here: the
//! TUI's video pane and `surgemark export frame` both use it.

pub mod annexb;
pub mod decode;
pub mod fetch;
pub mod ffmpeg;
pub mod player;

pub use decode::{ImageError, Picture};
pub use fetch::{FrameError, FrameSource, decode_frame, frame_size};

/// The time the session's times count from: its first sample, or without data streams its first frame.
pub fn origin_ns(s: &crate::session::Session) -> i64 {
    s.span()
        .map(|r| r.0)
        .or_else(|| {
            s.images
                .iter()
                .filter_map(|i| i.frames.first())
                .map(|f| f.time_ns)
                .min()
        })
        .unwrap_or(0)
}
