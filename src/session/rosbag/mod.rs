//! ROS 1 bags (format 2.0, what `rosbag record` and the dVRK's ROS 1 stack write).
//!
//! - [`record`] is the record layer: records, header fields, opcodes.
//! - [`read`] walks a bag (its index, or a scan of its chunks when the index is missing) and decodes the messages
//!   with the schema machinery of the MCAP reader ([`crate::session::mcap::ros2msg`],
//!   [`crate::session::mcap::cdr`] in its ROS 1 mode) into the same streams.
//! - Loading a session from a `.bag` path is [`crate::session::load`].
//!
//! The record layer is the project's own rather than the `rosbag` crate (0.6.3): that crate maps the file itself
//! (so it cannot read a byte slice, which the fuzz target and tests need), takes its chunk and index ranges from
//! the bag header unchecked (`data[start_pos..index_pos]`: a bag whose recorder crashed, `index_pos` 0, or a
//! bag cut off before its index makes it panic on the slice instead of being reindexed), reports no byte
//! offsets in its errors, and decodes no message data. The layer is ~200 lines; decompression uses the `bzip2`
//! and `lz4` crates the `rosbag` crate would use too.

pub mod read;
pub mod record;

pub use read::{BagError, read_bag};
