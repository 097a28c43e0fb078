//! The integration tests, as one test binary (`autotests = false` and one `[[test]]` in Cargo.toml): each
//! `tests/<name>.rs` is the module `<name>` here, so the library and its dependencies are linked once, not once
//! per file, and the tests of all files run in parallel. One file's tests: `cargo test --test all <name>::`.
//! A new file's tests run only once its `mod <name>;` is added below (Cargo no longer finds test files itself).
//!
//! The tests share one process: none may set an environment variable, change the current directory, or share a
//! fixed file name, port or tmux socket with another test. A test that needs the process to itself (an
//! environment variable read by the library, the allocation limit of the fuzz replay) runs in a child process of
//! this binary (`own_process`).

// Shared by several files.
mod exchange_support;
mod own_process;
mod seg_support;
mod sim_items;
mod tui_support;

mod annotate_crash;
mod annotate_eaf;
mod annotate_edit_props;
mod annotate_jigsaws;
mod annotate_labelstudio;
mod annotate_store;
mod channel_map;
mod cli_info_export;
mod core_a_concat;
mod core_a_dtw;
mod core_a_gmm;
mod core_a_gmr;
mod core_a_kmeans;
mod core_b_hmm;
mod core_b_labelled_hmm;
mod core_b_metrics;
mod core_b_spectral;
mod core_linear_skill;
mod dataset_manifest;
mod degenerate_data;
mod fuzz_corpus_replay;
mod import_crash;
mod jigsaws_import;
mod jigsaws_video;
mod keymap_load;
mod mcap_annotated;
mod mcap_bad_input;
mod mcap_first_look;
mod mcap_images;
mod mcap_interop;
mod mcap_rosbag2;
mod mcap_roundtrip;
mod mcap_time_sanity;
mod mcap_video;
mod model_groups;
mod pipeline_cli;
mod pipeline_force_states;
mod pipeline_generative;
mod pipeline_gesture_skill;
mod pipeline_jobs;
mod pipeline_numerics;
mod pipeline_segmentation;
mod pipeline_skill;
mod plot_figures;
mod rosbag_read;
mod sim_calibration;
mod sim_camera;
mod sim_determinism;
mod sim_physics;
mod sim_protocol;
mod sim_roundtrip;
mod train_retrain;
mod tui_app;
mod tui_dataset;
mod tui_models;
mod tui_snapshots;
mod tui_tmux;
mod tui_video;
mod video_fake_ffmpeg;
