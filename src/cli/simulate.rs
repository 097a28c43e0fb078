//! `surgemark simulate`: write a simulated dataset (MCAP + ground-truth annotations + manifest).

use crate::session::mcap::write::WriteOptions;
use crate::simulate::protocol::{self, write_dataset};
use anyhow::Context;
use clap::{Args, ValueEnum};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Protocol {
    /// The papers' protocol sets: per task 5 expert training trials and 5 evaluation trials of each skill
    /// level, 30 force training sessions and 2 test sessions, with a manifest.
    Paper,
    /// The small set committed under sample_sessions/.
    Sample,
}

#[derive(Debug, Args)]
#[command(
    after_help = "Every file written is simulated data: the manifest says \"simulated\": true and the \
ground truth is written by the annotator \"simulator\". The same seed gives the same files."
)]
pub struct SimulateArgs {
    /// Seed of the random generators: the same seed gives the same dataset.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, value_enum, default_value_t = Protocol::Sample)]
    pub protocol: Protocol,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
}

pub fn run(args: SimulateArgs) -> anyhow::Result<()> {
    let protocol = match args.protocol {
        Protocol::Paper => protocol::Protocol::Paper,
        Protocol::Sample => protocol::Protocol::Sample,
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let t = Instant::now();
    // Without per-chunk message indexes (optional in MCAP, unused by surgemark's reader) the files are half the
    // size; chunk indexes and the summary are still written, so every reader can seek by time.
    let opts = WriteOptions {
        message_indexes: false,
        ..WriteOptions::default()
    };
    let manifest = write_dataset(protocol, args.seed, &args.out, opts)?;
    let mut per_task: std::collections::BTreeMap<&str, usize> = Default::default();
    for e in &manifest.sessions {
        *per_task.entry(e.task.as_str()).or_default() += 1;
    }
    let tasks: Vec<String> = per_task.iter().map(|(t, n)| format!("{n} {t}")).collect();
    println!(
        "wrote {} simulated sessions ({}) with ground truth and {} to {} in {:.1} s (protocol {}, seed {})",
        manifest.sessions.len(),
        tasks.join(", "),
        crate::session::dataset::MANIFEST_FILE,
        args.out.display(),
        t.elapsed().as_secs_f64(),
        protocol.name(),
        args.seed
    );
    Ok(())
}
