//! MCAP: reading (ROS 2 CDR with ros2msg schemas, Foxglove-style JSON with jsonschema) and writing.
//!
//! - [`ros2msg`] parses the schema text, [`cdr`] compiles it into a flat decoding program, [`json`] flattens
//!   JSON messages, [`read`] walks the file (summary and chunk index when present, a linear scan otherwise),
//!   [`write`] writes sessions as ROS 2 MCAP, [`annotated`] copies a recording and adds an annotation to the copy.
//! - Loading a session from a path (hash, id, groups) is [`crate::session::load`].

pub mod annotated;
pub mod cdr;
pub mod guard;
pub mod json;
pub mod read;
pub mod ros2msg;
pub mod write;

pub use read::{ReadError, ReadOutput, Source, read_mcap, read_mcap_first};
pub use write::{Compression, WriteOptions, write_session};
