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
    /// Write the camera frame nearest a time as PNG (for figures, and to check video/kinematics sync).
    #[command(
        after_help = "TIME is seconds from the session's first sample (as the TUI's cursor shows it). The frame \
nearest to it is decoded (jpeg, png or raw pixels from the MCAP, or a JIGSAWS video through ffmpeg) and written \
as an RGB PNG; the frame's own time is printed."
    )]
    Frame {
        session: PathBuf,
        /// Seconds from the session's first sample.
        #[arg(long, allow_hyphen_values = true)]
        time: f64,
        #[arg(long)]
        out: PathBuf,
        /// Which image stream (topic or camera name; default: the first).
        #[arg(long)]
        stream: Option<String>,
    },
    /// Export a dataset (a folder of sessions, or one session) as Label Studio time-series tasks.
    #[command(
        after_help = "Writes OUT/tasks.json (a task per session: data.csv, data.session_id, the annotation's \
manual tracks as `annotations`, its automatic tracks as `predictions`, regions of type timeserieslabels), \
OUT/config.xml (the labelling config: a TimeSeries `ts` over $csv with a Channel per column, with its unit and \
number format, TimeSeriesLabels `surgemes` with G1..G15, `force_states`, and one per other track) and \
OUT/<session id>.csv (column `time` in seconds from the session's first timestamp, a column per channel). The \
channels are those every session has (Label Studio's time-series view stays blank for a task whose CSV lacks a \
config channel); --split-by-channels writes one such project per distinct channel set into OUT/channels-<k>/. \
Region times are seconds from the session's first timestamp too. Import Label Studio's JSON export (the Export \
button's JSON, a snapshot's JSON, or JSON-MIN) back with `surgemark import labelstudio`."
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
        /// One project per distinct channel set (OUT/channels-<k>/, each with its config, tasks and CSVs)
        /// instead of one project of the channels every session has.
        #[arg(long)]
        split_by_channels: bool,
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
        ExportCommand::Frame {
            session,
            time,
            out,
            stream,
        } => {
            let f = export_frame(&session, time, stream.as_deref(), &out)?;
            println!(
                "{}: frame {} of {} at {:.3} s ({}×{}) → {}",
                session.display(),
                f.index,
                f.stream,
                f.time_s,
                f.width,
                f.height,
                out.display()
            );
            Ok(())
        }
        ExportCommand::Labelstudio {
            dataset,
            out,
            channels,
            annotator,
            rate,
            csv_url,
            split_by_channels,
        } => super::labelstudio::run_export(
            &dataset,
            &out,
            &super::labelstudio::ExportOptions {
                channels: channels.as_deref(),
                annotator: annotator.as_deref(),
                rate,
                csv_url: &csv_url,
                split_by_channels,
            },
        ),
    }
}

/// What `export frame` wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportedFrame {
    pub stream: String,
    pub index: usize,
    /// The frame's time, seconds from the session's start.
    pub time_s: f64,
    pub width: u32,
    pub height: u32,
}

/// Write the frame of `stream` (default: the first image stream) nearest `time_s` (seconds from the
/// session's start) to `out` as PNG.
pub fn export_frame(
    session: &std::path::Path,
    time_s: f64,
    stream: Option<&str>,
    out: &std::path::Path,
) -> anyhow::Result<ExportedFrame> {
    use anyhow::{Context, bail};
    if !time_s.is_finite() {
        bail!("--time must be a number of seconds, not {time_s}");
    }
    let s = crate::session::load_session(session)?;
    let origin = crate::video::origin_ns(&s);
    if s.images.is_empty() {
        bail!(
            "{}: the session has no image stream (sensor_msgs/msg/CompressedImage, sensor_msgs/msg/Image, foxglove.CompressedImage, foxglove.RawImage; or a JIGSAWS video)",
            session.display()
        );
    }
    let im = match stream {
        None => &s.images[0],
        Some(name) => s.images.iter().find(|i| i.name == name).ok_or_else(|| {
            let names: Vec<&str> = s.images.iter().map(|i| i.name.as_str()).collect();
            anyhow::anyhow!(
                "{}: no image stream {name:?} (it has {})",
                session.display(),
                names.join(", ")
            )
        })?,
    };
    let t = origin.saturating_add((time_s * 1e9).round() as i64);
    let Some(index) = im.nearest(t) else {
        bail!(
            "{}: image stream {} has no frames",
            session.display(),
            im.name
        );
    };
    let mut src = crate::video::FrameSource::new(match &im.source {
        crate::session::images::ImageSource::Mcap { path, .. }
        | crate::session::images::ImageSource::Video { path } => path,
    });
    let img = crate::video::decode_frame(im, index, &mut src, origin)
        .with_context(|| format!("{}", session.display()))?;
    img.save_with_format(out, image::ImageFormat::Png)
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(ExportedFrame {
        stream: im.name.clone(),
        index,
        time_s: (im.frames[index].time_ns - origin) as f64 * 1e-9,
        width: img.width(),
        height: img.height(),
    })
}
