//! Headless subcommands. `main.rs` parses the command line and calls [`run`].
//! Exit codes: 0 ok, 1 error, 2 usage (clap's own).

use crate::core::progress::Progress;
use crate::pipeline::features::{GroupList, parse_groups};
use crate::pipeline::generative::{GenTrial, GenerativeModel};
use crate::train::retrain::{self, Report, TrainItem};
use crate::train::table1::{Coverage, fit_both_over, template_for};
use anyhow::Context;
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::ops::ControlFlow;
use std::path::Path;

pub mod dataset;
pub mod export;
pub mod export_annotations;
pub mod export_data;
pub mod import;
pub mod import_eaf;
pub mod info;
pub mod keys;
pub mod labelstudio;
pub mod learn;
pub mod mcap_annotation;
pub mod open;
pub mod plot;
pub mod shard;
pub mod simulate;
pub mod table1;
mod table1_gesture;

#[derive(Debug, Parser)]
#[command(
    name = "surgemark",
    version,
    about = "Annotate, review and learn from robotic-surgery recordings (MCAP / ROS 2, JIGSAWS)"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print streams, channels, rates, durations, message counts and annotations of sessions.
    Info(info::InfoArgs),
    /// Write simulated sessions (MCAP + ground-truth annotations). Simulated data, never real.
    Simulate(simulate::SimulateArgs),
    /// Import recordings from another layout.
    #[command(subcommand)]
    Import(import::ImportCommand),
    /// Make a dataset of a folder of recordings (manifest.json), or check one.
    #[command(subcommand)]
    Dataset(dataset::DatasetCommand),
    /// Export annotations, channel data, Label Studio tasks, or a recording with its annotation inside (MCAP).
    #[command(subcommand)]
    Export(export::ExportCommand),
    /// Open sessions in the annotation TUI (files or folders; default: the current folder).
    Open(open::OpenArgs),
    /// Print the active key bindings.
    Keys(keys::KeysArgs),
    /// Train the models (surgeme GMR, skill HMMs, force states, segmentation) on a dataset.
    Train(learn::TrainArgs),
    /// Segment sessions automatically with trained models.
    Segment(learn::SegmentArgs),
    /// Evaluate automatic labels against the manual annotation.
    Evaluate(learn::EvaluateArgs),
    /// Draw a session's channels with its manual and automatic tracks (and a GMR band) to SVG or PNG.
    Plot(plot::PlotArgs),
    /// Print the paper's Table I (DTW / no DTW × skill HMM × task) for a dataset.
    Table1(table1::Table1Args),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Info(a) => info::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Import(c) => import::run(c),
        Command::Dataset(c) => dataset::run(c),
        Command::Export(c) => export::run(c),
        Command::Open(a) => open::run(a),
        Command::Keys(a) => keys::run(a),
        Command::Train(a) => learn::train(a),
        Command::Segment(a) => learn::segment(a),
        Command::Evaluate(a) => learn::evaluate(a),
        Command::Plot(a) => plot::run(a),
        Command::Table1(a) => table1::run(a),
    }
}

/// The default of `--gmr-features` (`features::gmr_groups`).
pub const DEFAULT_GMR_FEATURES: &str = "PSM1 position,PSM2 position,PSM1 jaw,PSM2 jaw";

/// `--gmr-features` parsed, with the option named in the error.
fn gmr_features(s: &str) -> anyhow::Result<GroupList> {
    parse_groups(s).map_err(|e| anyhow::anyhow!("--gmr-features: {e}"))
}

/// Load a dataset folder or a JIGSAWS task folder, with a progress bar; skipped trials go to stderr.
fn load_items(path: &Path, task: Option<&str>) -> anyhow::Result<Vec<TrainItem>> {
    let bar = progress_bar(0, "loading");
    let loaded = crate::session::dataset::load_dataset(path, task, &mut |i, n| {
        bar.set_length(n as u64);
        bar.set_position(i as u64);
        ControlFlow::Continue(())
    })
    .map(retrain::LoadedItems::from)
    .with_context(|| {
        format!(
            "no sessions loaded from {}{}",
            path.display(),
            task.map(|t| format!(" for task {t}")).unwrap_or_default()
        )
    })?;
    bar.finish_and_clear();
    for n in &loaded.notes {
        eprintln!("{n}");
    }
    Ok(loaded.items)
}

/// A stderr progress bar: `{msg} [====>   ] pos/len elapsed`.
fn progress_bar(n: u64, what: &str) -> ProgressBar {
    let b = ProgressBar::new(n);
    if let Ok(s) = ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed}") {
        b.set_style(s.progress_chars("=> "));
    }
    b.set_message(what.to_string());
    b
}

/// A library job's progress (`retrain::Report`) on a stderr progress bar.
struct BarReport<'a>(&'a ProgressBar);

impl Report for BarReport<'_> {
    fn stage(&mut self, stage: &str) -> ControlFlow<()> {
        self.0.set_message(stage.to_string());
        ControlFlow::Continue(())
    }
    fn part(&mut self, i: usize, n: usize) -> ControlFlow<()> {
        self.0.set_length(n as u64);
        self.0.set_position(i.saturating_sub(1) as u64);
        ControlFlow::Continue(())
    }
    fn fit(&mut self, _: Progress) -> ControlFlow<()> {
        ControlFlow::Continue(())
    }
}

/// Both generative models of a task (`train::table1::fit_both_over`), with a progress bar over
/// their surgemes.
fn fit_both(
    task: &str,
    trials: &[GenTrial],
    coverage: Coverage,
) -> anyhow::Result<(GenerativeModel, GenerativeModel)> {
    let n = template_for(task, coverage != Coverage::Template)?.len()
        + if coverage == Coverage::Whole { 2 } else { 0 };
    let bar = progress_bar(2 * n as u64, &format!("{task} gmr"));
    let r = fit_both_over(task, trials, coverage, &mut |p| {
        if p.phase == "surgeme" {
            bar.inc(1);
        }
        ControlFlow::Continue(())
    })?;
    bar.finish_and_clear();
    Ok(r)
}
