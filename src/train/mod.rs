//! Training jobs: background workers with progress and cancel, the model cache and persisted models.
//! Adapts `pipeline` (and through it `core`) to the UI. See src/lib.rs for the layering.

pub mod assist;
pub mod desk;
pub mod evaluate;
pub mod job;
pub mod retrain;
pub mod shard;
pub mod store;
pub mod table1;

pub use job::{
    JobBoard, JobContext, JobError, JobEvent, JobHandle, JobId, JobOptions, JobOutcome,
    JobProgress, spawn_job,
};
pub use store::{Fingerprint, Fingerprinter, ModelCache, ModelFile, load_model, save_model};
