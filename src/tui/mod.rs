//! The annotation TUI (`surgemark open`), in the Elm architecture.
//!
//! - [`app`]: the model and `App::update(&mut self, Event) -> Vec<Effect>`, the only place state changes;
//!   [`actions`] and [`mark`] hold the editing, template and playback logic it dispatches to.
//! - [`view`]: widgets that borrow the model and draw it (plots from min/max decimation, tracks, status, help,
//!   pickers, the session list); colours come from [`theme`] only.
//! - [`runtime`]: terminal setup and restore, the event loop, the input, tick, loader and saver threads.
//! - [`escape`]: Escape followed by a key's escape sequence in one read, reassembled for the input thread.
//!
//! Extension points for the pipeline (automatic results, GMR, review):
//! - `Doc::read_only_tracks`: automatic result tracks (`Track { read_only: true }`), drawn under the manual ones.
//! - `Doc::overlays`: `Overlay { name, channel, t_ns, mean, band1_lo/hi, band2_lo/hi }`, drawn on every plot
//!   that shows `channel` (bands dim, mean bold).
//! - `App::jobs`: `JobStatus { name, fraction, detail }`, shown at the right of the status bar.
//! - `Panel`: add a `Review` variant for the agreement panel; `Effect::StartJob` / `CancelJob` and matching
//!   `Event`s for job progress and results go beside the existing ones, carried out by `runtime`.

pub mod actions;
pub mod app;
pub mod assist;
pub mod escape;
pub mod load;
pub mod mark;
pub mod ml;
pub mod picker;
pub mod runtime;
pub mod theme;
pub mod video;
pub mod view;

pub use app::{App, Config, Effect, Event};
