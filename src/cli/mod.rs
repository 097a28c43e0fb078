//! Headless subcommands. `main.rs` parses the command line and calls [`run`].
//! Exit codes: 0 ok, 1 error, 2 usage (clap's own).

use clap::{Parser, Subcommand};

pub mod export;
pub mod export_annotations;
pub mod export_data;
pub mod import;
pub mod info;
pub mod keys;
pub mod learn;
pub mod open;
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
    /// Export annotations or channel data.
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
    /// Print the paper's Table I (DTW / no DTW × skill HMM × task) for a dataset.
    Table1(learn::Table1Args),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Info(a) => info::run(a),
        Command::Simulate(a) => simulate::run(a),
        Command::Import(c) => import::run(c),
        Command::Export(c) => export::run(c),
        Command::Open(a) => open::run(a),
        Command::Keys(a) => keys::run(a),
        Command::Train(a) => learn::train(a),
        Command::Segment(a) => learn::segment(a),
        Command::Evaluate(a) => learn::evaluate(a),
        Command::Table1(a) => learn::table1(a),
    }
}
