//! Annotations: segments, tracks, vocabularies and templates, editing with undo, the atomic store and journal.
//!
//! - [`model`]: `Segment`, `Track`, `Annotation`.
//! - [`vocab`]: vocabularies (JIGSAWS G1…G15, force states) and task templates.
//! - [`edit`]: the [`Edit`] operations, kept exclusive (a new segment splits or trims what it overlaps).
//! - [`history`]: undo / redo.
//! - [`store`]: annotation files (`docs/annotation-format.md`), atomic saves, backups, and the [`Workspace`]
//!   (annotation + history + journal) the TUI edits through.
//! - [`journal`]: the append-only edit journal that restores edits after a crash.
//! - [`jigsaws`]: JIGSAWS transcriptions (frame-exact import and export); [`segments_csv`]: CSV of segments;
//!   [`eaf`]: ELAN `.eaf` files (export and import of tiers); [`labelstudio`]: Label Studio time-series tasks
//!   (export) and Label Studio's JSON export (import).
//! - [`embedded`]: annotations inside MCAP files (attachment, one JSON topic per track, metadata record).

pub mod eaf;
pub mod edit;
pub mod embedded;
pub mod history;
pub mod jigsaws;
pub mod journal;
pub mod labelstudio;
pub mod model;
pub mod segments_csv;
pub mod store;
pub mod vocab;

pub use edit::{Edit, EditError, Neighbour};
pub use history::History;
pub use model::*;
pub use store::{Workspace, WorkspaceError};
