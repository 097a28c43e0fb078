//! A background frame player: requests for "frame k of stream s" go to one decoding thread, which
//! serves only the newest request (a request overtaken by a newer one is dropped — frames are
//! skipped rather than the display falling behind), keeps a few decoded frames and the open files,
//! turns the frame into what the caller draws (`render`, run on the thread: e.g. the TUI's terminal
//! graphics) and hands it back through `reply`. The caller never waits.

use super::fetch::{FrameSource, decode_frame};
use crate::session::images::{ImageSource, ImageStream};
use image::RgbImage;
use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender, channel};

/// Decoded frames kept (a few seconds of stepping back and forth).
pub const CACHE_FRAMES: usize = 12;

/// Without a request for this long (playback paused, the cursor still), the player stops its running video
/// readers: a paused pane keeps no `ffmpeg` process alive.
pub const IDLE_RELEASE: std::time::Duration = std::time::Duration::from_millis(1500);

/// "Show frame `index` of `stream` in an area of `size` (columns, rows)".
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRequest {
    pub session: usize,
    pub stream: Arc<ImageStream>,
    pub index: usize,
    /// The session's start (times in errors are from it).
    pub origin_ns: i64,
    pub size: (u16, u16),
}

/// The answer to a request.
#[derive(Debug)]
pub struct FrameReply<T> {
    pub session: usize,
    pub stream: String,
    pub index: usize,
    pub size: (u16, u16),
    /// Requests dropped (overtaken) since the previous reply.
    pub dropped: usize,
    pub result: Result<T, String>,
}

/// The handle: send requests; dropping it ends the thread.
#[derive(Debug, Clone)]
pub struct Player {
    tx: Sender<FrameRequest>,
}

impl Player {
    /// Start the thread. `render` turns a decoded frame into `T` for an area; `reply` delivers it.
    pub fn spawn<T: Send + 'static>(
        render: impl Fn(&RgbImage, (u16, u16)) -> Result<T, String> + Send + 'static,
        reply: impl Fn(FrameReply<T>) + Send + 'static,
    ) -> std::io::Result<Player> {
        let (tx, rx) = channel::<FrameRequest>();
        std::thread::Builder::new()
            .name("video".into())
            .spawn(move || serve(rx, render, reply))?;
        Ok(Player { tx })
    }

    /// Ask for a frame (never blocks). Returns false when the thread is gone.
    pub fn request(&self, r: FrameRequest) -> bool {
        self.tx.send(r).is_ok()
    }
}

type Key = (PathBuf, String, usize);

fn source_path(s: &ImageStream) -> PathBuf {
    match &s.source {
        ImageSource::Mcap { path, .. } | ImageSource::Video { path } => path.clone(),
    }
}

fn serve<T>(
    rx: Receiver<FrameRequest>,
    render: impl Fn(&RgbImage, (u16, u16)) -> Result<T, String>,
    reply: impl Fn(FrameReply<T>),
) {
    let mut sources: HashMap<PathBuf, FrameSource> = HashMap::new();
    let mut cache: VecDeque<(Key, Arc<RgbImage>)> = VecDeque::new();
    loop {
        let mut r = match rx.recv_timeout(IDLE_RELEASE) {
            Ok(r) => r,
            // Paused (no request for a while): no decoder process stays alive for it.
            Err(RecvTimeoutError::Timeout) => {
                sources.values_mut().for_each(FrameSource::release);
                continue;
            }
            Err(RecvTimeoutError::Disconnected) => break,
        };
        let mut dropped = 0;
        while let Ok(newer) = rx.try_recv() {
            r = newer;
            dropped += 1;
        }
        let path = source_path(&r.stream);
        let key = (path.clone(), r.stream.name.clone(), r.index);
        let decoded = match cache.iter().position(|(k, _)| *k == key) {
            Some(i) => {
                let hit = cache.remove(i).expect("found");
                let img = hit.1.clone();
                cache.push_back(hit);
                Ok(img)
            }
            None => {
                let src = sources
                    .entry(path.clone())
                    .or_insert_with(|| FrameSource::new(&path));
                decode_frame(&r.stream, r.index, src, r.origin_ns)
                    .map(Arc::new)
                    .inspect(|img| {
                        cache.push_back((key, img.clone()));
                        if cache.len() > CACHE_FRAMES {
                            cache.pop_front();
                        }
                    })
                    .map_err(|e| e.to_string())
            }
        };
        let result = decoded.and_then(|img| render(&img, r.size));
        reply(FrameReply {
            session: r.session,
            stream: r.stream.name.clone(),
            index: r.index,
            size: r.size,
            dropped,
            result,
        });
    }
}
