//! The papers' pipelines composed from `core`: surgeme GMR (paper 000), skill HMMs (paper 000 §III-D),
//! force states (paper 001), automatic segmentation and agreement review. See src/lib.rs for the layering.

pub mod assist;
pub mod features;
pub mod force_states;
pub mod generative;
pub mod gesture_skill;
pub mod labels;
pub mod novelty;
pub mod protocol;
pub mod review;
pub mod segmentation;
pub mod skill;
pub mod template_align;
