//! Recorded sessions: the column-store model, loaders (MCAP, JIGSAWS), the simulator.

pub mod annotation_import;
pub mod channel_map;
pub mod dataset;
pub mod dataset_init;
pub mod decimate;
pub mod derive;
pub mod groups;
pub mod images;
pub mod jigsaws;
pub mod load;
pub mod mcap;
pub mod model;
pub mod resample;
pub mod rosbag;
pub mod timeline;
pub mod units;

pub use load::{LoadError, load_first, load_session, load_session_with_progress};
pub use model::*;
