use crate::annotate::store::check_annotator;
use crate::annotate::vocab::Vocabularies;
use crate::keymap::Keymap;
use crate::tui::app::{App, Config};
use crate::tui::load::{FirstLookFn, LoadFn, discover};
use crate::tui::theme::Theme;
use anyhow::Context;
use clap::Args;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Debug, Args)]
pub struct OpenArgs {
    /// Session files or folders (default: the current folder).
    pub paths: Vec<PathBuf>,
    /// Keymap file, or a shipped keymap (`default`, `vim`). Default: the user keymap in the config folder
    /// (~/.config/surgemark/keymap.toml) if it exists, else the default keymap.
    #[arg(long)]
    pub keymap: Option<PathBuf>,
    /// Annotator name written into annotation files (default: $USER). Letters, digits, `-` and `_`.
    #[arg(long)]
    pub annotator: Option<String>,
    /// Reaction-time offset of playback marking in milliseconds: a mark lands this long before the key press.
    #[arg(long, default_value_t = 250)]
    pub reaction_ms: u32,
    /// Autosave waits this many milliseconds for further edits before writing the file (edits are in the
    /// fsync'd journal at once either way; Ctrl-s saves immediately).
    #[arg(long, default_value_t = 1000)]
    pub save_delay_ms: u64,
    /// Start with automatic retraining on: stale models are retrained at start, and a quick retrain runs
    /// after edits (debounced). The `toggle_auto_retrain` key (Ctrl-a) switches it.
    #[arg(long)]
    pub auto_retrain: bool,
    /// Spatial features of the GMR reproductions and the skill HMMs, comma-separated arm + group
    /// (as `surgemark train --gmr-features`).
    #[arg(long, value_name = "LIST", default_value = super::DEFAULT_GMR_FEATURES)]
    pub gmr_features: String,
    /// How the video pane draws camera frames: `auto` asks the terminal (kitty, sixel or iTerm2 graphics
    /// where it has them, Unicode half-blocks elsewhere, e.g. in tmux or over plain SSH); the others force one.
    #[arg(long, value_enum, default_value_t = crate::tui::video::Graphics::Auto)]
    pub graphics: crate::tui::video::Graphics,
}

/// The annotator name: `--annotator`, else `$USER`, else `annotator`.
pub fn annotator_name(arg: Option<String>) -> String {
    arg.or_else(|| std::env::var("USER").ok().filter(|u| !u.is_empty()))
        .unwrap_or_else(|| "annotator".to_string())
}

pub fn run(args: OpenArgs) -> anyhow::Result<()> {
    // Everything that can fail is checked before the terminal is taken over.
    let keymap = Keymap::resolve(args.keymap.as_deref()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let gmr_features = super::gmr_features(&args.gmr_features)?;
    let vocab = Vocabularies::load_default().context("loading the vocabularies")?;
    let annotator = annotator_name(args.annotator);
    check_annotator(&annotator)
        .with_context(|| format!("annotator name {annotator:?}: use --annotator NAME"))?;
    let paths = if args.paths.is_empty() {
        vec![std::env::current_dir().context("finding the current folder")?]
    } else {
        args.paths
    };
    let files = discover(&paths)?;
    let config = Config {
        annotator,
        reaction_ns: i64::from(args.reaction_ms) * 1_000_000,
        save_delay: std::time::Duration::from_millis(args.save_delay_ms),
        dataset: crate::session::dataset::find_dataset(&paths),
        // Where `create_dataset` writes a manifest: the folder given (or the first file's folder).
        folder: paths.first().map(|p| {
            if p.is_dir() {
                p.clone()
            } else {
                p.parent()
                    .filter(|d| !d.as_os_str().is_empty())
                    .unwrap_or(std::path::Path::new("."))
                    .to_path_buf()
            }
        }),
        auto_retrain: args.auto_retrain,
        gmr_features,
        graphics: args.graphics,
    };
    let app = App::new(keymap, Theme::from_env(), vocab, config, files);
    let loader: LoadFn = Arc::new(|path, progress| {
        crate::session::load::load_session_with_progress(path, progress).map_err(|e| e.to_string())
    });
    // Files smaller than this load whole in well under a second (a 10-minute 200 Hz dVRK recording, 213 MB,
    // loads in 0.7 s, docs/benchmarks.md; 64 MB is about 3 minutes of it).
    const FIRST_LOOK_FROM_BYTES: u64 = 64 << 20;
    let first_look: FirstLookFn = Arc::new(|path| {
        let big = std::fs::metadata(path).is_ok_and(|m| m.len() >= FIRST_LOOK_FROM_BYTES);
        if !big {
            return None;
        }
        crate::session::load_first(path, crate::session::load::FIRST_LOOK_NS)
            .ok()
            .flatten()
    });
    crate::tui::runtime::run(app, loader, Some(first_look))
}
