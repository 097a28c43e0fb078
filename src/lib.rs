//! surgemark: keyboard-driven annotation, review and learning for robotic-surgery recordings.
//!
//! Dependencies point one way: `tui → train → pipeline → core`, `tui → annotate, session, keymap`;
//! `figure` (plots to SVG / PNG) sits beside `cli`, over `train`, `pipeline`, `annotate` and `session`; the TUI
//! takes only its palette.
//! `core` is pure numerics (no UI, no file I/O). `simulate` produces sessions (beside the readers in `session`).

pub mod annotate;
pub mod cli;
pub mod core;
pub mod figure;
#[doc(hidden)]
pub mod fuzzing;
pub mod keymap;
pub mod lines;
pub mod pipeline;
pub mod session;
pub mod simulate;
pub mod train;
pub mod tui;
pub mod video;
