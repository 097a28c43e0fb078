//! `surgemark export data SESSION [--channels GLOB] [--layout wide|long] [--rate HZ] [--out F]`.
//!
//! Timestamps are integer ns on the session's clock and values full f64 precision (Rust's shortest round-trip
//! formatting: parsing the text gives back the identical f64; NaN is written `NaN`). Layouts:
//!
//! - wide (the default), one row per message time, one column per channel, headers `full name [unit]` where the
//!   unit is known (`session::units`):
//!   - without `--rate`, a table per time base: streams with identical timestamps share one; several tables go
//!     to several files (`--out F.csv` → `F.<topic>.csv`, or into `--out DIR/`);
//!   - with `--rate HZ`, one table on one time base (`session::resample`, linear interpolation, the span where
//!     all chosen channels have data);
//! - long (`--layout long`), one row per value in each stream's own time base:
//!   `topic,timestamp_ns,channel,value`, streams in session order, rows in time order, channels in stream order.
//!
//! `--channels` is a glob over full channel names (`topic/name`), e.g. `'/PSM1/measured_cp/*'` or
//! `'/PSM*/measured_cv/twist.linear.*'`; several globs may be given separated by commas.

use crate::session::resample::{Resampler, resample};
use crate::session::units::header;
use crate::session::{ChannelRef, Session, load_session};
use anyhow::{Context, bail};
use globset::{GlobBuilder, GlobSetBuilder};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Channels of `session` whose full names match `globs` (comma-separated); all channels without a glob.
pub fn select_channels(session: &Session, globs: Option<&str>) -> anyhow::Result<Vec<ChannelRef>> {
    let set = match globs {
        None => None,
        Some(g) => {
            let mut b = GlobSetBuilder::new();
            for pat in g.split(',').map(str::trim).filter(|p| !p.is_empty()) {
                // `*` must not stop at `/` for topic paths like /PSM1/jaw/measured_js.
                let glob = GlobBuilder::new(pat)
                    .literal_separator(false)
                    .build()
                    .with_context(|| format!("--channels: {pat:?} is not a valid glob"))?;
                b.add(glob);
            }
            Some(b.build().context("--channels: cannot build the glob set")?)
        }
    };
    let mut out = Vec::new();
    for (si, s) in session.streams.iter().enumerate() {
        for (ci, c) in s.channels.iter().enumerate() {
            if set.as_ref().is_none_or(|set| set.is_match(s.full_name(c))) {
                out.push(ChannelRef {
                    stream: si,
                    channel: ci,
                });
            }
        }
    }
    if out.is_empty() {
        let example = session
            .streams
            .first()
            .and_then(|s| s.channels.first().map(|c| s.full_name(c)))
            .unwrap_or_else(|| "/PSM1/measured_cp/pose.position.x".into());
        bail!(
            "no channel matches --channels {:?}; full channel names look like {example} (see `surgemark info`)",
            globs.unwrap_or("")
        );
    }
    Ok(out)
}

/// Write the raw long-format CSV of `channels`.
pub fn write_raw(
    w: &mut dyn Write,
    session: &Session,
    channels: &[ChannelRef],
) -> std::io::Result<()> {
    writeln!(w, "topic,timestamp_ns,channel,value")?;
    for (si, s) in session.streams.iter().enumerate() {
        let chans: Vec<usize> = channels
            .iter()
            .filter(|r| r.stream == si)
            .map(|r| r.channel)
            .collect();
        if chans.is_empty() {
            continue;
        }
        let topic = csv_field(&s.topic);
        let names: Vec<String> = chans
            .iter()
            .map(|&c| csv_field(&s.channels[c].name))
            .collect();
        for (i, t) in s.timestamps.iter().enumerate() {
            for (k, &c) in chans.iter().enumerate() {
                writeln!(w, "{topic},{t},{},{}", names[k], s.channels[c].values[i])?;
            }
        }
    }
    Ok(())
}

/// Write the resampled wide-format CSV.
pub fn write_resampled(
    w: &mut dyn Write,
    session: &Session,
    channels: &[ChannelRef],
    rate_hz: f64,
) -> anyhow::Result<()> {
    let r = resample(session, channels, &Resampler::new(rate_hz))?;
    let cols: Vec<&[f64]> = r.columns.iter().map(Vec::as_slice).collect();
    write_columns(
        w,
        "timestamp_ns",
        &unit_headers(session, channels),
        &r.timestamps,
        &cols,
        &|t| t.to_string(),
    )?;
    Ok(())
}

/// Column headers of `channels`: full names with ` [unit]` where the unit is known.
pub fn unit_headers(session: &Session, channels: &[ChannelRef]) -> Vec<String> {
    channels
        .iter()
        .map(|c| {
            let st = &session.streams[c.stream];
            header(st, &st.channels[c.channel].name)
        })
        .collect()
}

/// Write a wide table: a time column (`time_header`, each time written by `time`) and a column per entry of
/// `cols` under `headers` (quoted where CSV needs it), a row per entry of `times`; values in Rust's shortest
/// round-trip formatting. The writer under `export data --layout wide` and the Label Studio task CSVs.
pub fn write_columns(
    w: &mut dyn Write,
    time_header: &str,
    headers: &[String],
    times: &[i64],
    cols: &[&[f64]],
    time: &dyn Fn(i64) -> String,
) -> std::io::Result<()> {
    let mut head = csv_field(time_header);
    for h in headers {
        head.push(',');
        head.push_str(&csv_field(h));
    }
    writeln!(w, "{head}")?;
    let mut line = String::new();
    for (i, &t) in times.iter().enumerate() {
        line.clear();
        use std::fmt::Write as _;
        line.push_str(&time(t));
        for c in cols {
            let _ = write!(line, ",{}", c.get(i).copied().unwrap_or(f64::NAN));
        }
        writeln!(w, "{line}")?;
    }
    Ok(())
}

/// The wide tables of `channels` without resampling: streams with identical timestamps share a table, in
/// session order; each table lists its channels as (stream, channel).
pub fn wide_tables(session: &Session, channels: &[ChannelRef]) -> Vec<Vec<ChannelRef>> {
    let mut tables: Vec<Vec<ChannelRef>> = Vec::new();
    for c in channels {
        let ts = &session.streams[c.stream].timestamps;
        match tables
            .iter_mut()
            .find(|t| session.streams[t[0].stream].timestamps == *ts)
        {
            Some(t) => t.push(*c),
            None => tables.push(vec![*c]),
        }
    }
    tables
}

/// The values of each channel of `table`, as [`write_columns`] takes them.
pub fn table_columns<'a>(session: &'a Session, table: &[ChannelRef]) -> Vec<&'a [f64]> {
    table
        .iter()
        .map(|c| {
            session.streams[c.stream].channels[c.channel]
                .values
                .as_slice()
        })
        .collect()
}

/// Write one wide table: `timestamp_ns` and a column per channel, a row per message time of its streams.
pub fn write_wide(
    w: &mut dyn Write,
    session: &Session,
    table: &[ChannelRef],
) -> std::io::Result<()> {
    let times: &[i64] = table
        .first()
        .map_or(&[], |c| session.streams[c.stream].timestamps.as_slice());
    write_columns(
        w,
        "timestamp_ns",
        &unit_headers(session, table),
        times,
        &table_columns(session, table),
        &|t| t.to_string(),
    )
}

/// A file-name tag for a table: its first topic without slashes (`/PSM1/measured_cp` → `PSM1_measured_cp`).
fn topic_tag(topic: &str) -> String {
    let tag: String = topic
        .trim_matches('/')
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if tag.is_empty() { "stream".into() } else { tag }
}

/// Where each of several wide tables goes: `DIR/<tag>.csv` for a directory, else `<stem>.<tag>.csv` beside `out`.
fn table_paths(out: &Path, tags: &[String]) -> Vec<PathBuf> {
    let dir = out.is_dir() || out.as_os_str().to_string_lossy().ends_with('/');
    let mut used = std::collections::BTreeMap::<String, usize>::new();
    tags.iter()
        .map(|t| {
            let n = used.entry(t.clone()).or_insert(0);
            *n += 1;
            let tag = if *n > 1 {
                format!("{t}_{n}")
            } else {
                t.clone()
            };
            if dir {
                out.join(format!("{tag}.csv"))
            } else {
                let stem = out
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "data".into());
                let ext = out
                    .extension()
                    .map(|e| e.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "csv".into());
                out.with_file_name(format!("{stem}.{tag}.{ext}"))
            }
        })
        .collect()
}

pub fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The CSV layout of `export data`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Layout {
    /// One row per message time, one column per channel (the default).
    Wide,
    /// One row per value: `topic,timestamp_ns,channel,value`.
    Long,
}

pub fn run(
    session: &Path,
    channels: Option<&str>,
    layout: Layout,
    rate: Option<f64>,
    out: Option<&Path>,
) -> anyhow::Result<()> {
    if let Some(r) = rate
        && !(r.is_finite() && r > 0.0)
    {
        bail!("--rate {r}: give a positive rate in Hz, e.g. --rate 30");
    }
    if layout == Layout::Long && rate.is_some() {
        bail!(
            "--layout long writes each stream's own samples; to resample onto one time base use --layout wide --rate HZ"
        );
    }
    let s = load_session(session)?;
    let refs = select_channels(&s, channels)?;
    if layout == Layout::Wide && rate.is_none() {
        let tables = wide_tables(&s, &refs);
        if tables.len() > 1 {
            let Some(out) = out else {
                let topics: Vec<&str> = tables
                    .iter()
                    .map(|t| s.streams[t[0].stream].topic.as_str())
                    .collect();
                bail!(
                    "the chosen channels have {} different time bases (first streams: {}): give --out F.csv to \
                     write one file per time base, --rate HZ to resample onto one, --layout long for one long \
                     table, or --channels to choose streams of one time base",
                    tables.len(),
                    topics.join(", ")
                );
            };
            let tags: Vec<String> = tables
                .iter()
                .map(|t| topic_tag(&s.streams[t[0].stream].topic))
                .collect();
            for (table, path) in tables.iter().zip(table_paths(out, &tags)) {
                write_to(Some(&path), |w| {
                    write_wide(w, &s, table).map_err(anyhow::Error::from)
                })?;
                eprintln!("wrote {}", path.display());
            }
            return Ok(());
        }
    }
    write_to(out, |w| match (layout, rate) {
        (Layout::Long, _) => write_raw(w, &s, &refs).map_err(anyhow::Error::from),
        (Layout::Wide, Some(r)) => write_resampled(w, &s, &refs, r),
        (Layout::Wide, None) => write_wide(w, &s, &refs).map_err(anyhow::Error::from),
    })
}

/// Run `write` on a buffered sink: the file `out` or standard output.
fn write_to(
    out: Option<&Path>,
    write: impl FnOnce(&mut dyn Write) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let mut sink: Box<dyn Write> = match out {
        Some(p) => Box::new(
            std::fs::File::create(p).with_context(|| format!("cannot create {}", p.display()))?,
        ),
        None => Box::new(std::io::stdout().lock()),
    };
    let mut w = BufWriter::with_capacity(1 << 20, &mut sink);
    let result = write(&mut w).and_then(|_| w.flush().map_err(anyhow::Error::from));
    match result {
        // A closed pipe (`| head`) is not an error of ours.
        Err(e)
            if e.downcast_ref::<std::io::Error>()
                .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe) =>
        {
            Ok(())
        }
        Err(e) => Err(e.context(match out {
            Some(p) => format!("cannot write {}", p.display()),
            None => "cannot write to standard output".to_string(),
        })),
        Ok(()) => Ok(()),
    }
}
