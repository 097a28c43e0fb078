//! The video pane's state and its part of `App::update`: which stream is shown, which frame the
//! cursor wants, and the frames the player thread (`video::player`) sends back. The frame arrives
//! already turned into terminal graphics for the pane's size (`PaneImage`), so drawing it is cheap
//! and the UI thread never decodes.

use crate::session::images::{ImageSource, ImageStream};
use crate::tui::app::{App, Effect, PickerPurpose, Popup};
use crate::tui::picker::{PickItem, Picker};
use crate::video::player::{FrameReply, FrameRequest};
use ratatui::layout::Rect;
use std::sync::Arc;

/// How the pane draws images: detected from the terminal, or forced (`open --graphics`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Graphics {
    /// Ask the terminal (kitty, sixel or iTerm2 graphics where it has them, half-blocks elsewhere).
    #[default]
    Auto,
    /// Unicode half-blocks (any terminal with colours; tmux, plain SSH).
    Halfblocks,
    Sixel,
    Kitty,
    Iterm2,
}

/// A frame ready to draw: ratatui-image's protocol data for one pane size.
pub struct PaneImage(pub ratatui_image::protocol::Protocol);

impl std::fmt::Debug for PaneImage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("PaneImage")
    }
}

/// What a request is for: session, stream, frame, pane size.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameKey {
    pub session: usize,
    pub stream: String,
    pub index: usize,
    pub size: (u16, u16),
}

/// The pane.
#[derive(Debug, Default)]
pub struct VideoState {
    pub open: bool,
    /// The chosen stream (index into the session's image streams; kept across sessions, clamped).
    pub stream: usize,
    /// The last frame asked of the player.
    pub requested: Option<FrameKey>,
    /// The frame on screen and what it is.
    pub shown: Option<(FrameKey, PaneImage)>,
    /// Why the requested frame cannot be shown.
    pub error: Option<String>,
    /// Frames drawn and requests the player dropped (overtaken by newer ones) since the pane opened.
    pub frames: u64,
    pub dropped: u64,
}

/// The pane and the rest of the annotate area: beside the plots (right) when the area is wide for
/// its height, else above them. Terminal cells are about twice as tall as wide, so a 4:3 frame of
/// `r` rows is about `8r/3` columns wide.
pub fn split(main: Rect) -> (Rect, Rect) {
    let wide = main.width >= 100 && main.width as u32 * 10 >= main.height as u32 * 28;
    if wide {
        let w = (main.width * 2 / 5).min((main.height as u32 * 8 / 3) as u16 + 2);
        let rest = Rect::new(main.x, main.y, main.width - w, main.height);
        (
            Rect::new(main.x + main.width - w, main.y, w, main.height),
            rest,
        )
    } else {
        let h = (main.height * 2 / 5)
            .max(6)
            .min(main.height.saturating_sub(8));
        let rest = Rect::new(main.x, main.y + h, main.width, main.height - h);
        (Rect::new(main.x, main.y, main.width, h), rest)
    }
}

/// Inside the pane's border and title.
pub fn inner(pane: Rect) -> Rect {
    Rect::new(
        pane.x + 1,
        pane.y + 1,
        pane.width.saturating_sub(2),
        pane.height.saturating_sub(2),
    )
}

impl App {
    /// The annotate area (between the title and the status lines) at the current size.
    pub fn main_area(&self) -> Rect {
        let (w, h) = self.size;
        Rect::new(0, 1, w, h.saturating_sub(3))
    }

    /// Whether the video pane takes part of the screen now.
    pub fn video_shown(&self) -> bool {
        self.video.open && self.doc().is_some_and(|d| !d.images.is_empty())
    }

    /// The stream the pane shows, if any.
    pub fn video_stream(&self) -> Option<&Arc<ImageStream>> {
        let d = self.doc()?;
        d.images
            .get(self.video.stream.min(d.images.len().saturating_sub(1)))
    }

    pub(crate) fn toggle_video(&mut self) {
        self.video.open = !self.video.open;
        self.video.requested = None;
        if !self.video.open {
            self.video.shown = None;
            self.video.error = None;
            return;
        }
        self.video.frames = 0;
        self.video.dropped = 0;
        let n = self.doc().map_or(0, |d| d.images.len());
        if n == 0 {
            self.info(
                "this session has no image stream or video: the pane stays empty (V closes it)",
            );
        } else if let Some(s) = self.video_stream() {
            let name = s.name.clone();
            self.info(format!(
                "video: {name} ({} of {n}; C picks the camera)",
                self.video.stream.min(n - 1) + 1
            ));
        }
    }

    pub(crate) fn next_video_stream(&mut self) {
        let n = self.doc().map_or(0, |d| d.images.len());
        if n == 0 {
            self.error("this session has no image stream or video");
            return;
        }
        self.show_video_stream((self.video.stream.min(n - 1) + 1) % n);
    }

    /// Show image stream `i` of the session in the (opened) pane.
    pub(crate) fn show_video_stream(&mut self, i: usize) {
        let n = self.doc().map_or(0, |d| d.images.len());
        if i >= n {
            return;
        }
        self.video.stream = i;
        self.video.open = true;
        self.video.requested = None;
        let name = self
            .video_stream()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        self.info(format!("video: {name} ({} of {n})", i + 1));
    }

    /// The picker of image streams (cameras): name, then frames, rate and message type or video file.
    pub(crate) fn open_video_picker(&mut self) {
        let Some(d) = self.doc() else { return };
        if d.images.is_empty() {
            self.error("this session has no image stream or video");
            return;
        }
        let items = d
            .images
            .iter()
            .map(|s| {
                let what = match &s.source {
                    ImageSource::Mcap { .. } => s.schema.clone(),
                    ImageSource::Video { path } => format!(
                        "video {}",
                        path.file_name().map_or_else(
                            || path.display().to_string(),
                            |f| f.to_string_lossy().into_owned()
                        )
                    ),
                };
                PickItem::new(
                    s.name.clone(),
                    format!("{} frames · {:.1} Hz · {what}", s.frames.len(), s.rate_hz()),
                )
            })
            .collect();
        let mut picker = Picker::new("cameras (Enter shows it in the video pane)", items, false);
        picker.select_item(self.video.stream);
        self.popup = Some(Popup::Picker {
            picker: Box::new(picker),
            purpose: PickerPurpose::VideoStreams,
        });
    }

    /// After every update: ask the player for the frame at the cursor when it is not the one asked
    /// for last (a new cursor position, stream, session or pane size).
    pub(crate) fn want_frame(&mut self, fx: &mut Vec<Effect>) {
        if !self.video_shown() {
            return;
        }
        let Some(session) = self.current else { return };
        let (pane, _) = split(self.main_area());
        let area = inner(pane);
        if area.width < 4 || area.height < 2 {
            return;
        }
        let Some(d) = self.doc() else { return };
        let Some(stream) = self.video_stream().cloned() else {
            return;
        };
        let Some(index) = stream.nearest(d.view.cursor) else {
            return;
        };
        let key = FrameKey {
            session,
            stream: stream.name.clone(),
            index,
            size: (area.width, area.height),
        };
        if self.video.requested.as_ref() == Some(&key) {
            return;
        }
        let origin_ns = d.start;
        self.video.requested = Some(key);
        fx.push(Effect::RequestFrame(FrameRequest {
            session,
            stream,
            index,
            origin_ns,
            size: (area.width, area.height),
        }));
    }

    /// A frame (or why not) from the player.
    pub(crate) fn on_frame(&mut self, r: FrameReply<PaneImage>) {
        self.video.dropped += r.dropped as u64;
        let key = FrameKey {
            session: r.session,
            stream: r.stream,
            index: r.index,
            size: r.size,
        };
        if self.current != Some(key.session) {
            return;
        }
        match r.result {
            Ok(img) => {
                self.video.frames += 1;
                self.video.error = None;
                self.video.shown = Some((key, img));
            }
            Err(e) => self.video.error = Some(e),
        }
        self.dirty = true;
    }
}

/// The image protocol picker for `g`: asks the terminal for its graphics support and font size (must run
/// before the input thread reads stdin), or forces a protocol. Half-blocks when the terminal does not answer.
pub fn picker(g: Graphics) -> ratatui_image::picker::Picker {
    use ratatui_image::picker::{Picker, ProtocolType};
    // tmux never answers the graphics query (nor passes it on by default): asking would only make
    // the start wait the query's timeout (2 s) and swallow the keys typed meanwhile.
    if g == Graphics::Halfblocks || (g == Graphics::Auto && std::env::var_os("TMUX").is_some()) {
        return Picker::halfblocks();
    }
    let mut p = Picker::from_query_stdio().unwrap_or_else(|_| Picker::halfblocks());
    let forced = match g {
        Graphics::Sixel => Some(ProtocolType::Sixel),
        Graphics::Kitty => Some(ProtocolType::Kitty),
        Graphics::Iterm2 => Some(ProtocolType::Iterm2),
        Graphics::Auto | Graphics::Halfblocks => None,
    };
    if let Some(t) = forced {
        p.set_protocol_type(t);
    }
    p
}

/// A decoded frame as terminal graphics scaled to fit `size` (columns, rows), keeping its aspect; run on the
/// player thread. The frame is first shrunk by area averaging (`imageops::thumbnail`) to the pane's pixel size —
/// one pixel per column and two per row for half-blocks, the font's cell size for the graphics protocols — so
/// the protocol encodes an image of the size it draws (scaling a 640×480 frame to ratatui-image's nominal 10×20
/// pixel cells and back down took 30 ms of the 36 ms a frame cost; docs/benchmarks.md).
pub fn render(
    picker: &ratatui_image::picker::Picker,
    img: &image::RgbImage,
    size: (u16, u16),
) -> Result<PaneImage, String> {
    use ratatui_image::picker::ProtocolType;
    use ratatui_image::protocol::{Protocol, halfblocks::Halfblocks};
    let halfblocks = picker.protocol_type() == ProtocolType::Halfblocks;
    let font = picker.font_size();
    let (cw, ch) = if halfblocks {
        (1.0, 2.0)
    } else {
        (f64::from(font.width.max(1)), f64::from(font.height.max(1)))
    };
    let (max_w, max_h) = (f64::from(size.0) * cw, f64::from(size.1) * ch);
    let (iw, ih) = (
        f64::from(img.width().max(1)),
        f64::from(img.height().max(1)),
    );
    let scale = (max_w / iw).min(max_h / ih);
    let w = ((iw * scale).floor() as u32).max(1);
    let h = ((ih * scale).floor() as u32).max(1);
    let fitted = if scale < 1.0 {
        image::imageops::thumbnail(img, w, h)
    } else {
        image::imageops::resize(img, w, h, image::imageops::FilterType::Triangle)
    };
    let err = |e: ratatui_image::errors::Errors| format!("the frame cannot be drawn: {e}");
    if halfblocks {
        let cells = ratatui::layout::Size::new(
            w.min(u32::from(size.0)) as u16,
            h.div_ceil(2).min(u32::from(size.1)) as u16,
        );
        return Halfblocks::new(image::DynamicImage::ImageRgb8(fitted), cells)
            .map(|h| PaneImage(Protocol::Halfblocks(h)))
            .map_err(err);
    }
    picker
        .new_protocol(
            image::DynamicImage::ImageRgb8(fitted),
            ratatui::layout::Size::new(size.0, size.1),
            ratatui_image::Resize::Fit(None),
        )
        .map(PaneImage)
        .map_err(err)
}
