use clap::{Subcommand, ValueEnum};
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum AnnotationFormat {
    Jigsaws,
    Csv,
    Json,
    /// ELAN annotation document (EAF 3.0), all tracks as tiers.
    Eaf,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DataFormat {
    Csv,
}

#[derive(Debug, Subcommand)]
pub enum ExportCommand {
    /// Export an annotation file (JIGSAWS transcription of the surgeme track, CSV of all segments, JSON, or an
    /// ELAN .eaf document with one tier per track).
    Annotations {
        annotation: PathBuf,
        #[arg(long, value_enum)]
        format: AnnotationFormat,
        /// Write here instead of standard output.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Frame rate of the JIGSAWS transcription in Hz.
        #[arg(long, default_value_t = 30.0)]
        rate: f64,
        /// Track to write as a JIGSAWS transcription (default: the manual surgeme track).
        #[arg(long)]
        track: Option<String>,
        /// eaf: the session the annotation belongs to (its first timestamp is ELAN time 0). Default: the `.mcap`
        /// next to the annotation file with the session id of its name.
        #[arg(long)]
        session: Option<PathBuf>,
        /// eaf: the video to name in the header (default: `<session>.mp4`, `.mov`, `.avi`, ... or
        /// `<session>_capture1.avi` next to the session, when there is one).
        #[arg(long)]
        media: Option<PathBuf>,
    },
    /// Export channel values with their timestamps (ns) as CSV: wide (a column per channel, a file per time
    /// base, or one table resampled with --rate) or long (a row per value).
    Data {
        session: PathBuf,
        /// Glob over full channel names, e.g. '/PSM1/measured_cp/*'.
        #[arg(long)]
        channels: Option<String>,
        /// wide: one row per message time and a column per channel; long: topic,timestamp_ns,channel,value.
        #[arg(long, value_enum, default_value_t = super::export_data::Layout::Wide)]
        layout: super::export_data::Layout,
        /// Resample onto one time base at this rate (linear interpolation; wide layout).
        #[arg(long)]
        rate: Option<f64>,
        #[arg(long, value_enum, default_value_t = DataFormat::Csv)]
        format: DataFormat,
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Copy an MCAP recording unchanged and add its annotation inside the copy (attachment + a JSON topic per track).
    #[command(
        after_help = "Writes OUT: every schema, channel, message (payload bytes, log and publish time, sequence), \
attachment and metadata record of SESSION, in file order, with the annotation added as the attachment \
<session>.<annotator>.annotation.json (the annotation file's bytes), one channel per track on topic \
/surgemark/annotation/<annotator>/<track> (json messages {start, end, start_ns, end_ns, label, track, annotator}, \
one per segment at its start time, for Foxglove's State Transitions panel and any MCAP reader) and the metadata \
record surgemark.annotation.<annotator>. Chunking and compression follow SESSION's first chunk; indexes and \
summary are written anew. `surgemark open` and `info` show the annotation of OUT; `surgemark import mcap OUT` \
writes it out as an annotation file. Segments outside the session and overlaps are refused, naming the \
annotation file; OUT is replaced only with --force."
    )]
    Mcap {
        /// The recording (.mcap) to copy.
        session: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Whose annotation to add (default: the only annotation file next to SESSION).
        #[arg(long)]
        annotator: Option<String>,
        /// Replace an existing OUT.
        #[arg(long)]
        force: bool,
    },
    /// Export a dataset (a folder of sessions, or one session) as Label Studio time-series tasks.
    #[command(
        after_help = "Writes OUT/tasks.json (a task per session: data.csv, data.session_id, the annotation's \
manual tracks as `annotations`, its automatic tracks as `predictions`, regions of type timeserieslabels), \
OUT/config.xml (the labelling config: a TimeSeries `ts` over $csv with a Channel per column, TimeSeriesLabels \
`surgemes` with G1..G15, `force_states`, and one per other track) and OUT/<session id>.csv (column `time` in \
seconds from the session's first timestamp, a column per channel). Region times are seconds from the session's \
first timestamp too. Import Label Studio's JSON export back with `surgemark import labelstudio`."
    )]
    Labelstudio {
        /// A dataset folder (searched recursively for .mcap sessions) or one session file.
        dataset: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Glob over full channel names (comma-separated globs), e.g. '/PSM1/measured_cv/*'. Default: all.
        #[arg(long)]
        channels: Option<String>,
        /// Whose annotation goes into the tasks (default: the only annotation of each session).
        #[arg(long)]
        annotator: Option<String>,
        /// Resample each session onto one time base at this rate (needed when the channels have several).
        #[arg(long)]
        rate: Option<f64>,
        /// Prefix of the CSV URLs in the tasks, e.g. 'http://localhost:8081/' or
        /// '/data/local-files/?d=labelstudio/' (default: the bare file name).
        #[arg(long, default_value = "")]
        csv_url: String,
    },
}

pub fn run(c: ExportCommand) -> anyhow::Result<()> {
    match c {
        ExportCommand::Annotations {
            annotation,
            format,
            out,
            rate,
            track,
            session,
            media,
        } => super::export_annotations::run(
            &annotation,
            format,
            out.as_deref(),
            &super::export_annotations::Options {
                rate,
                track: track.as_deref(),
                session: session.as_deref(),
                media: media.as_deref(),
            },
        ),
        ExportCommand::Data {
            session,
            channels,
            layout,
            rate,
            format: DataFormat::Csv,
            out,
        } => super::export_data::run(&session, channels.as_deref(), layout, rate, out.as_deref()),
        ExportCommand::Mcap {
            session,
            out,
            annotator,
            force,
        } => {
            let e =
                super::mcap_annotation::export_mcap(&session, &out, annotator.as_deref(), force)?;
            for w in &e.warnings {
                eprintln!("warning: {w}");
            }
            print!("{}", super::mcap_annotation::export_report(&session, &e));
            Ok(())
        }
        ExportCommand::Labelstudio {
            dataset,
            out,
            channels,
            annotator,
            rate,
            csv_url,
        } => super::labelstudio::run_export(
            &dataset,
            &out,
            &super::labelstudio::ExportOptions {
                channels: channels.as_deref(),
                annotator: annotator.as_deref(),
                rate,
                csv_url: &csv_url,
            },
        ),
    }
}
