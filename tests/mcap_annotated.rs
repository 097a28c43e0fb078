//! Annotations inside MCAP (`surgemark export mcap`, `import mcap`, `load_session` of an annotated file).
//!
//! - The copy: every schema, channel, message (topic, log and publish time, sequence, payload bytes), attachment
//!   and metadata record of the input is in the output, for every MCAP fixture (independent writers) and every
//!   rosbag2 test bag; the output adds exactly the annotation's channels, messages, attachment and metadata.
//! - Independent reader: `tests/fixtures/mcap_annotated/python_summary.json` is what the Python `mcap` reader made
//!   of an export (`check_with_python_mcap.py`, which also checks the copy on its own); a fresh export of the same
//!   input read with the `mcap` crate gives the same summary.
//! - Files written by the Python `mcap` writer with an embedded annotation load it (attachment; topics only; a
//!   malformed attachment → a warning and the tracks from the topics).
//! - Round trips: export → `load_session` gives the annotation back and the same streams, with no annotation topic
//!   among them; `import mcap` writes it out through the store (no overwrite without `--force`, a backup with it).
//! - The TUI's loader uses an embedded annotation when no annotation file is next to the session.
//! - Errors name the file: existing output, output = input, no or several annotations, segments outside the
//!   session, overlaps, a damaged input.

use serde_json::{Value, json};
use sha2::{Digest, Sha256};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use surgemark::annotate::embedded::{self, EmbeddedSource};
use surgemark::annotate::store;
use surgemark::annotate::vocab::Vocabularies;
use surgemark::annotate::{Annotation, Segment, Track, TrackKind};
use surgemark::session::mcap::annotated::{Embed, export_annotated};
use surgemark::session::{Session, Stream, load_session};

use crate::exchange_support;
use exchange_support::{MS, T0, bin, seg, session_in};

fn fx(name: &str) -> PathBuf {
    exchange_support::fixture("mcap_annotated", name)
}

fn sha(b: &[u8]) -> String {
    hex::encode(Sha256::digest(b))
}

/// One message as read back: topic, log time, publish time, sequence, payload.
type Msg = (String, u64, u64, u32, Vec<u8>);

struct Read {
    messages: Vec<Msg>,
    /// id → (name, encoding, data)
    schemas: BTreeMap<u16, (String, String, Vec<u8>)>,
    /// id → (topic, schema id, encoding, metadata)
    channels: BTreeMap<u16, (String, u16, String, BTreeMap<String, String>)>,
    /// (name, media type, data)
    attachments: Vec<(String, String, Vec<u8>)>,
    metadata: Vec<(String, BTreeMap<String, String>)>,
}

/// Everything the `mcap` crate reads from a file, linearly.
fn read_all(path: &Path) -> Read {
    let bytes = std::fs::read(path).unwrap();
    let mut r = Read {
        messages: Vec::new(),
        schemas: BTreeMap::new(),
        channels: BTreeMap::new(),
        attachments: Vec::new(),
        metadata: Vec::new(),
    };
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        r.messages.push((
            m.channel.topic.clone(),
            m.log_time,
            m.publish_time,
            m.sequence,
            m.data.to_vec(),
        ));
    }
    let mut chunks = Vec::new();
    for rec in mcap::read::LinearReader::new(&bytes).unwrap() {
        match rec.unwrap() {
            mcap::records::Record::Attachment { header, data, .. } => {
                r.attachments
                    .push((header.name, header.media_type, data.to_vec()))
            }
            mcap::records::Record::Metadata(m) => r.metadata.push((m.name, m.metadata)),
            mcap::records::Record::Chunk { header, data } => chunks.push((header, data.to_vec())),
            other => schema_or_channel(&mut r, other),
        }
    }
    for (h, d) in chunks {
        for rec in mcap::read::ChunkReader::new(h, &d).unwrap() {
            schema_or_channel(&mut r, rec.unwrap());
        }
    }
    r
}

fn schema_or_channel(r: &mut Read, rec: mcap::records::Record<'_>) {
    match rec {
        mcap::records::Record::Schema { header, data } => {
            r.schemas
                .insert(header.id, (header.name, header.encoding, data.to_vec()));
        }
        mcap::records::Record::Channel(c) => {
            r.channels
                .insert(c.id, (c.topic, c.schema_id, c.message_encoding, c.metadata));
        }
        _ => {}
    }
}

/// Check that `out` holds every record of `input` and, besides, exactly the annotation `a` (attachment bytes
/// `file_bytes`).
fn assert_faithful_copy(input: &Path, out: &Path, a: &Annotation, file_bytes: &[u8]) {
    let i = read_all(input);
    let o = read_all(out);
    let what = format!("{} → {}", input.display(), out.display());
    for (id, s) in &i.schemas {
        assert_eq!(o.schemas.get(id), Some(s), "{what}: schema {id}");
    }
    for (id, c) in &i.channels {
        assert_eq!(o.channels.get(id), Some(c), "{what}: channel {id}");
    }
    let mut copied: Vec<Msg> = o
        .messages
        .iter()
        .filter(|m| !embedded::is_annotation_topic(&m.0))
        .cloned()
        .collect();
    let mut original = i.messages.clone();
    copied.sort();
    original.sort();
    assert_eq!(copied.len(), original.len(), "{what}: message count");
    assert!(copied == original, "{what}: the copied messages differ");
    for att in &i.attachments {
        assert!(o.attachments.contains(att), "{what}: attachment {}", att.0);
    }
    for m in &i.metadata {
        assert!(o.metadata.contains(m), "{what}: metadata {}", m.0);
    }
    // The additions.
    let added: Vec<_> = o
        .attachments
        .iter()
        .filter(|x| !i.attachments.contains(x))
        .collect();
    assert_eq!(added.len(), 1, "{what}: added attachments");
    assert_eq!(added[0].0, embedded::attachment_name(a));
    assert_eq!(added[0].1, "application/json");
    assert_eq!(added[0].2, file_bytes, "{what}: attachment bytes");
    let meta: Vec<_> = o
        .metadata
        .iter()
        .filter(|x| !i.metadata.contains(x))
        .collect();
    assert_eq!(meta.len(), 1);
    assert_eq!(meta[0].0, embedded::metadata_name(&a.annotator));
    assert_eq!(
        meta[0].1["recording_hash"],
        sha(&std::fs::read(input).unwrap())
    );
    let ann: Vec<&Msg> = o
        .messages
        .iter()
        .filter(|m| embedded::is_annotation_topic(&m.0))
        .collect();
    let n: usize = a.tracks.iter().map(|t| t.segments.len()).sum();
    assert_eq!(ann.len(), n, "{what}: one message per segment");
    for t in &a.tracks {
        let topic = embedded::topic(&a.annotator, &t.name);
        let mut got: Vec<&&Msg> = ann.iter().filter(|m| m.0 == topic).collect();
        got.sort_by_key(|m| m.1);
        assert_eq!(got.len(), t.segments.len(), "{what}: {topic}");
        for (m, s) in got.iter().zip(&t.segments) {
            assert_eq!(
                m.1, s.start_ns as u64,
                "{topic}: logged at the segment's start"
            );
            let v: Value = serde_json::from_slice(&m.4).unwrap();
            assert_eq!(v["start_ns"], json!(s.start_ns));
            assert_eq!(v["end_ns"], json!(s.end_ns));
            assert_eq!(v["label"], json!(s.label));
            assert_eq!(v["track"], json!(t.name));
            assert_eq!(v["annotator"], json!(a.annotator));
        }
    }
}

/// Streams equal, NaN included (bit for bit).
fn assert_same_streams(a: &[Stream], b: &[Stream], what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: streams");
    for (x, y) in a.iter().zip(b) {
        assert_eq!(
            (&x.topic, &x.schema, &x.timestamps),
            (&y.topic, &y.schema, &y.timestamps),
            "{what}"
        );
        assert_eq!(x.channels.len(), y.channels.len(), "{what}: {}", x.topic);
        for (c, d) in x.channels.iter().zip(&y.channels) {
            assert_eq!(c.name, d.name, "{what}: {}", x.topic);
            let bits = |v: &[f64]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
            assert!(
                bits(&c.values) == bits(&d.values),
                "{what}: {} {}",
                x.topic,
                c.name
            );
        }
    }
}

/// An annotation of `annotator` on `session` (at `path`) with a surgeme track inside its span, saved next to it.
fn annotate(path: &Path, session: &Session, annotator: &str) -> (Annotation, Vec<u8>) {
    let (lo, hi) = session.span().unwrap();
    let third = (hi - lo) / 3;
    let mut a = Annotation::new(&session.meta.id, &session.meta.content_hash, annotator);
    let mut t = Track::new("surgemes", TrackKind::Surgeme, "jigsaws");
    t.segments = vec![
        Segment::new(lo, lo + third, "G1"),
        Segment::new(lo + third, lo + 2 * third, "G2"),
    ];
    let mut f = Track::new("notes", TrackKind::Free, "");
    f.segments = vec![Segment::new(lo + third / 2, hi, "bleeding")];
    a.tracks = vec![t, f];
    let p = store::annotation_path(path, annotator);
    store::save(&p, &a, 1, 0, 0).unwrap();
    (a, std::fs::read(&p).unwrap())
}

/// The summary `check_with_python_mcap.py` writes, computed with the `mcap` crate.
fn summary(path: &Path) -> Value {
    let bytes = std::fs::read(path).unwrap();
    let s = mcap::Summary::read(&bytes).unwrap().unwrap();
    let mut header = json!({});
    let mut attachments = Vec::new();
    let mut metadata = Vec::new();
    for rec in mcap::read::LinearReader::new(&bytes).unwrap() {
        match rec.unwrap() {
            mcap::records::Record::Header(h) => {
                header = json!({"profile": h.profile, "library": h.library})
            }
            mcap::records::Record::Attachment { header, data, .. } => attachments.push(json!({
                "name": header.name, "media_type": header.media_type, "log_time": header.log_time,
                "create_time": header.create_time, "size": data.len(), "sha256": sha(&data),
            })),
            mcap::records::Record::Metadata(m) => {
                let kv: BTreeMap<_, _> = m
                    .metadata
                    .into_iter()
                    .filter(|(k, _)| k != "generator")
                    .collect();
                metadata.push(json!({"name": m.name, "metadata": kv}));
            }
            _ => {}
        }
    }
    metadata.sort_by_key(|m| m["name"].as_str().unwrap_or("").to_string());
    let mut schemas: Vec<_> = s.schemas.values().collect();
    schemas.sort_by_key(|x| x.id);
    let mut channels: Vec<_> = s.channels.values().collect();
    channels.sort_by_key(|x| x.id);
    let mut lines: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut ann = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        lines
            .entry(m.channel.topic.clone())
            .or_default()
            .push(format!(
                "{} {} {} {}",
                m.log_time,
                m.publish_time,
                m.sequence,
                sha(&m.data)
            ));
        if embedded::is_annotation_topic(&m.channel.topic) {
            ann.push((
                m.channel.topic.clone(),
                m.log_time,
                m.sequence,
                json!({"topic": m.channel.topic, "log_time": m.log_time, "publish_time": m.publish_time,
                       "sequence": m.sequence, "data": serde_json::from_slice::<Value>(&m.data).unwrap()}),
            ));
        }
    }
    ann.sort_by(|a, b| (&a.0, a.1, a.2).cmp(&(&b.0, b.1, b.2)));
    let messages: serde_json::Map<String, Value> = lines
        .into_iter()
        .map(|(t, mut l)| {
            l.sort();
            (
                t,
                json!({"count": l.len(), "digest": sha(l.join("\n").as_bytes())}),
            )
        })
        .collect();
    let st = s.stats.unwrap();
    json!({
        "header": header,
        "schemas": schemas.iter().map(|x| json!({"id": x.id, "name": x.name, "encoding": x.encoding,
                                                  "sha256": sha(&x.data)})).collect::<Vec<_>>(),
        "channels": channels.iter().map(|c| json!({"id": c.id, "topic": c.topic,
            "schema_id": c.schema.as_ref().map_or(0, |x| x.id), "message_encoding": c.message_encoding,
            "metadata": c.metadata})).collect::<Vec<_>>(),
        "messages": messages,
        "annotation_messages": ann.into_iter().map(|x| x.3).collect::<Vec<_>>(),
        "attachments": attachments,
        "metadata": metadata,
        "statistics": {
            "message_count": st.message_count, "schema_count": st.schema_count,
            "channel_count": st.channel_count, "attachment_count": st.attachment_count,
            "metadata_count": st.metadata_count, "message_start_time": st.message_start_time,
            "message_end_time": st.message_end_time,
        },
    })
}

/// The input of the Python-checked export, copied with its annotation into `dir`.
fn python_checked_input(dir: &Path) -> PathBuf {
    let input = dir.join("rosbags_rosbag2_zstd.mcap");
    std::fs::copy(
        exchange_support::fixture("mcap", "rosbags_rosbag2_zstd.mcap"),
        &input,
    )
    .unwrap();
    std::fs::copy(
        fx("rosbags_rosbag2_zstd.jdoe.annotation.json"),
        dir.join("rosbags_rosbag2_zstd.jdoe.annotation.json"),
    )
    .unwrap();
    input
}

#[test]
fn a_fresh_export_reads_as_the_python_mcap_reader_read_the_committed_one() {
    let python: Value =
        serde_json::from_str(&std::fs::read_to_string(fx("python_summary.json")).unwrap()).unwrap();
    assert_eq!(
        summary(&fx("exported.annotated.mcap")),
        python,
        "the committed export"
    );
    let dir = tempfile::tempdir().unwrap();
    let input = python_checked_input(dir.path());
    let out = dir.path().join("again.annotated.mcap");
    bin()
        .args(["export", "mcap"])
        .arg(&input)
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    let fresh = summary(&out);
    assert_eq!(fresh, python, "a fresh export");
    // What the Python side checked for itself, checked here too.
    let a = store::load(
        &dir.path().join("rosbags_rosbag2_zstd.jdoe.annotation.json"),
        &store::LoadCheck::default(),
    )
    .unwrap()
    .annotation;
    let bytes = std::fs::read(fx("rosbags_rosbag2_zstd.jdoe.annotation.json")).unwrap();
    assert_faithful_copy(&input, &out, &a, &bytes);
    assert_eq!(python["statistics"]["message_count"], json!(360 + 4));
}

#[test]
fn export_then_load_gives_the_annotation_and_the_same_streams() {
    let dir = tempfile::tempdir().unwrap();
    let (path, original) = session_in(dir.path(), "trial");
    let (a, bytes) = annotate(&path, &original, "jdoe");
    let out = dir.path().join("trial.annotated.mcap");
    let out_s = bin()
        .args(["export", "mcap"])
        .arg(&path)
        .arg("--out")
        .arg(&out)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let text = String::from_utf8_lossy(&out_s);
    assert!(
        text.contains("2001 messages on 1 channels")
            && text.contains("2 annotation topic(s) with 3"),
        "{text}"
    );
    assert_faithful_copy(&path, &out, &a, &bytes);

    let back = load_session(&out).unwrap();
    assert!(back.meta.warnings.is_empty(), "{:?}", back.meta.warnings);
    assert_same_streams(
        &back.streams,
        &original.streams,
        "no annotation topic among the streams",
    );
    assert_eq!(back.embedded_annotations.len(), 1);
    let e = &back.embedded_annotations[0];
    assert_eq!(e.annotation, a);
    assert_eq!(
        e.source,
        EmbeddedSource::Attachment("trial.jdoe.annotation.json".into())
    );
    assert_eq!(
        e.recording_hash.as_deref(),
        Some(original.meta.content_hash.as_str())
    );
    assert_ne!(back.meta.content_hash, original.meta.content_hash);
}

#[test]
fn every_fixture_and_rosbag2_bag_is_copied_record_for_record() {
    let mut inputs: Vec<PathBuf> = std::fs::read_dir(exchange_support::fixture("mcap", ""))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    let mut todo = vec![exchange_support::fixture("rosbag2", "")];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                todo.push(p);
            } else if p.extension().is_some_and(|x| x == "mcap") {
                inputs.push(p);
            }
        }
    }
    inputs.sort();
    assert!(inputs.len() > 25, "{}", inputs.len());
    let dir = tempfile::tempdir().unwrap();
    for (k, input) in inputs.iter().enumerate() {
        // Any span will do for the copy; a real one where the session loads.
        let loaded = load_session(input).ok();
        let mut a = Annotation::new("s", "h", "jdoe");
        let (lo, hi) = loaded
            .as_ref()
            .and_then(|s| s.span())
            .unwrap_or((1_000, 2_000));
        let mut t = Track::new("surgemes", TrackKind::Surgeme, "jigsaws");
        t.segments = vec![Segment::new(lo, hi, "G1")];
        a.tracks = vec![t];
        let bytes = store::to_json(&a, 1, 0).into_bytes();
        let out = dir.path().join(format!("{k}.mcap"));
        let report = export_annotated(
            input,
            &out,
            &Embed {
                annotation: &a,
                file_bytes: &bytes,
                file: Path::new("s.jdoe.annotation.json"),
                converted_from: None,
            },
            false,
        )
        .unwrap_or_else(|e| panic!("{}: {e}", input.display()));
        assert!(
            report.skipped.is_empty(),
            "{}: {:?}",
            input.display(),
            report.skipped
        );
        assert_faithful_copy(input, &out, &a, &bytes);
        if let Some(s) = loaded {
            let back = load_session(&out).unwrap();
            assert_same_streams(&back.streams, &s.streams, &input.display().to_string());
            assert_eq!(back.embedded_annotations.len(), 1, "{}", input.display());
            assert_eq!(back.embedded_annotations[0].annotation, a);
        }
    }
}

#[test]
fn a_rosbag2_bag_exported_with_the_cli_reloads_with_its_tracks() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("talker.mcap");
    std::fs::copy(
        exchange_support::fixture(
            "rosbag2",
            "rosbag2_py/test/resources/mcap/talker/talker.mcap",
        ),
        &input,
    )
    .unwrap();
    let original = load_session(&input).unwrap();
    let (a, bytes) = annotate(&input, &original, "jdoe");
    let out = dir.path().join("talker.annotated.mcap");
    bin()
        .args(["export", "mcap"])
        .arg(&input)
        .args(["--annotator", "jdoe", "--out"])
        .arg(&out)
        .assert()
        .success();
    assert_faithful_copy(&input, &out, &a, &bytes);
    let back = load_session(&out).unwrap();
    assert_same_streams(&back.streams, &original.streams, "talker");
    assert_eq!(back.embedded_annotations[0].annotation.tracks, a.tracks);
    // `info` lists it.
    let info = bin().arg("info").arg(&out).assert().success();
    let text = String::from_utf8_lossy(&info.get_output().stdout).into_owned();
    assert!(
        text.contains("embedded attachment talker.jdoe.annotation.json (jdoe): surgemes (2 segments), notes (1 segments)"),
        "{text}"
    );
}

fn python_tracks() -> Vec<Track> {
    let ms = |x: i64| T0 + x * MS;
    let mut s = Track::new("surgemes", TrackKind::Surgeme, "jigsaws");
    s.segments = vec![
        Segment::new(ms(100), ms(600), "G1"),
        Segment::new(ms(600), ms(1200), "G2"),
        Segment::new(ms(1500), ms(1900), "G3"),
    ];
    let mut n = Track::new("notes", TrackKind::Free, "");
    n.segments = vec![Segment::new(ms(300), ms(400), "needle drop")];
    vec![s, n]
}

#[test]
fn a_file_from_the_python_writer_loads_its_attachment() {
    let s = load_session(&fx("python_written.mcap")).unwrap();
    assert!(s.meta.warnings.is_empty(), "{:?}", s.meta.warnings);
    assert_eq!(s.streams.len(), 1, "the annotation topics are not streams");
    assert_eq!(s.streams[0].topic, "/PSM1/measured_cv");
    assert_eq!(s.embedded_annotations.len(), 1);
    let e = &s.embedded_annotations[0];
    assert_eq!(
        e.source,
        EmbeddedSource::Attachment("python_written.bob.annotation.json".into())
    );
    assert_eq!(e.annotation.annotator, "bob");
    assert_eq!(e.annotation.tracks, python_tracks());
}

#[test]
fn a_file_with_only_topics_is_rebuilt_and_a_bad_message_is_a_warning() {
    let s = load_session(&fx("python_topics_only.mcap")).unwrap();
    let e = &s.embedded_annotations[0];
    assert_eq!(e.source, EmbeddedSource::Topics);
    assert_eq!(e.annotation.annotator, "carol");
    assert_eq!(e.annotation.session_id, "python_topics_only");
    assert_eq!(e.annotation.tracks, python_tracks());
    assert_eq!(s.meta.warnings.len(), 1, "{:?}", s.meta.warnings);
    let w = &s.meta.warnings[0];
    assert!(
        w.contains("python_topics_only.mcap: topic /surgemark/annotation/carol/surgemes: message at log time 1700000001950000000 ns"),
        "{w}"
    );
}

#[test]
fn a_malformed_attachment_is_a_warning_naming_it_and_the_topics_are_used() {
    let s = load_session(&fx("python_bad_attachment.mcap")).unwrap();
    assert_eq!(s.meta.warnings.len(), 1, "{:?}", s.meta.warnings);
    let w = &s.meta.warnings[0];
    assert!(
        w.contains(
            "python_bad_attachment.mcap[attachment python_bad_attachment.dave.annotation.json]:"
        ) && w.contains("not a valid annotation file")
            && w.contains("the attachment was ignored"),
        "{w}"
    );
    let e = &s.embedded_annotations[0];
    assert_eq!(e.source, EmbeddedSource::Topics);
    assert_eq!(e.annotation.tracks, python_tracks());
}

#[test]
fn import_mcap_writes_the_annotation_file_and_needs_force_to_replace_it() {
    let dir = tempfile::tempdir().unwrap();
    let (path, original) = session_in(dir.path(), "trial");
    let (a, _) = annotate(&path, &original, "jdoe");
    let out = dir.path().join("shared.mcap");
    bin()
        .args(["export", "mcap"])
        .arg(&path)
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    // Into the annotated copy itself (default), bound to its own hash.
    let o = bin().args(["import", "mcap"]).arg(&out).assert().success();
    let text = String::from_utf8_lossy(&o.get_output().stdout).into_owned();
    assert!(text.contains("imported 2 track(s), 3 segment(s)"), "{text}");
    let written = dir.path().join("shared.jdoe.annotation.json");
    let shared = load_session(&out).unwrap();
    let l = store::load(&written, &store::LoadCheck::default()).unwrap();
    assert_eq!(l.annotation.tracks, a.tracks);
    assert_eq!(l.annotation.session_hash, shared.meta.content_hash);
    // Again: refused, nothing changed.
    let before = std::fs::read(&written).unwrap();
    let e = bin().args(["import", "mcap"]).arg(&out).assert().failure();
    let err = String::from_utf8_lossy(&e.get_output().stderr).into_owned();
    assert!(
        err.contains("already exists") && err.contains("--force"),
        "{err}"
    );
    assert_eq!(std::fs::read(&written).unwrap(), before);
    // With --force: replaced, the old one kept.
    bin()
        .args(["import", "mcap", "--force"])
        .arg(&out)
        .assert()
        .success();
    assert!(!store::backups(&written).is_empty());

    // Into the original recording: its annotation file exists, so --force; the hash is the original's.
    std::fs::remove_file(store::annotation_path(&path, "jdoe")).unwrap();
    bin()
        .args(["import", "mcap"])
        .arg(&out)
        .arg("--session")
        .arg(&path)
        .assert()
        .success();
    let l = store::load(
        &store::annotation_path(&path, "jdoe"),
        &store::LoadCheck::default(),
    )
    .unwrap();
    assert_eq!(l.annotation.tracks, a.tracks);
    assert_eq!(l.annotation.session_hash, original.meta.content_hash);
}

#[test]
fn import_mcap_refuses_segments_outside_the_session_and_files_without_annotation() {
    let dir = tempfile::tempdir().unwrap();
    // The Python-written file's annotation lies at T0 + 0.1 s … 1.9 s; the exchange session is 20 s from T0, so
    // it fits; a session that starts later does not.
    let (late, _) = {
        let d = dir.path().join("late");
        std::fs::create_dir(&d).unwrap();
        let mut s = Session::default();
        let mut st = surgemark::session::Stream::new("/PSM1/measured_cv", "");
        st.timestamps = (0..100).map(|i| T0 + 1_000 * MS + i * 10 * MS).collect();
        st.channels = vec![surgemark::session::Channel {
            name: "twist.linear.x".into(),
            values: vec![0.0; 100],
        }];
        s.streams.push(st);
        let p = d.join("late.mcap");
        surgemark::session::mcap::write_session(&s, &p, Default::default()).unwrap();
        (p, ())
    };
    let e = bin()
        .args(["import", "mcap"])
        .arg(fx("python_written.mcap"))
        .arg("--session")
        .arg(&late)
        .assert()
        .failure();
    let err = String::from_utf8_lossy(&e.get_output().stderr).into_owned();
    assert!(
        err.contains("python_written.mcap: attachment python_written.bob.annotation.json: track \"surgemes\": segment 0")
            && err.contains("lies outside the session"),
        "{err}"
    );
    assert!(!store::annotation_path(&late, "bob").exists());

    let e = bin().args(["import", "mcap"]).arg(&late).assert().failure();
    let err = String::from_utf8_lossy(&e.get_output().stderr).into_owned();
    assert!(err.contains("late.mcap: no embedded annotation"), "{err}");
}

#[test]
fn export_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let (path, s) = session_in(dir.path(), "trial");
    let run = |args: &[&str]| {
        let o = bin()
            .args(["export", "mcap"])
            .arg(&path)
            .args(args)
            .assert()
            .failure();
        String::from_utf8_lossy(&o.get_output().stderr).into_owned()
    };
    let out = dir.path().join("out.mcap");
    let out_s = out.to_str().unwrap();
    // No annotation yet.
    let err = run(&["--out", out_s]);
    assert!(
        err.contains("trial.mcap: no annotation next to it"),
        "{err}"
    );
    assert!(!out.exists());
    // Two annotations: choose one.
    annotate(&path, &s, "jdoe");
    annotate(&path, &s, "ann");
    let err = run(&["--out", out_s]);
    assert!(
        err.contains("2 annotations (ann, jdoe); choose one with --annotator"),
        "{err}"
    );
    let err = run(&["--out", out_s, "--annotator", "zed"]);
    assert!(
        err.contains("no annotation of \"zed\"") && err.contains("trial.zed.annotation.json"),
        "{err}"
    );
    // The output may not be the input.
    let err = run(&[
        "--out",
        path.to_str().unwrap(),
        "--annotator",
        "jdoe",
        "--force",
    ]);
    assert!(err.contains("would replace the recording"), "{err}");
    // An existing output needs --force.
    std::fs::write(&out, b"keep me").unwrap();
    let err = run(&["--out", out_s, "--annotator", "jdoe"]);
    assert!(
        err.contains("out.mcap already exists") && err.contains("--force"),
        "{err}"
    );
    assert_eq!(std::fs::read(&out).unwrap(), b"keep me");
    bin()
        .args(["export", "mcap"])
        .arg(&path)
        .args(["--out", out_s, "--annotator", "jdoe", "--force"])
        .assert()
        .success();
    assert_eq!(load_session(&out).unwrap().embedded_annotations.len(), 1);

    // A segment outside the session.
    let mut a = Annotation::new("trial", &s.meta.content_hash, "late");
    let mut t = Track::new("surgemes", TrackKind::Surgeme, "jigsaws");
    t.segments = vec![seg(0, 1_000, "G1"), seg(19_000, 25_000, "G2")];
    a.tracks = vec![t];
    store::save(&store::annotation_path(&path, "late"), &a, 1, 0, 0).unwrap();
    let err = run(&[
        "--out",
        dir.path().join("x.mcap").to_str().unwrap(),
        "--annotator",
        "late",
    ]);
    assert!(
        err.contains("trial.late.annotation.json: track \"surgemes\": segment 1 (\"G2\"")
            && err.contains("lies outside the session"),
        "{err}"
    );
    assert!(!dir.path().join("x.mcap").exists());
    // Overlapping segments (written by hand: the store never writes them).
    let text = store::to_json(&a, 1, 0).replace(
        &format!("\"start_ns\": {}", T0 + 19_000 * MS),
        &format!("\"start_ns\": {}", T0 + 500 * MS),
    );
    std::fs::write(store::annotation_path(&path, "late"), text).unwrap();
    let err = run(&[
        "--out",
        dir.path().join("x.mcap").to_str().unwrap(),
        "--annotator",
        "late",
    ]);
    assert!(
        err.contains("trial.late.annotation.json: track \"surgemes\"") && err.contains("overlaps"),
        "{err}"
    );
}

#[test]
fn a_damaged_input_is_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let (path, s) = session_in(dir.path(), "trial");
    annotate(&path, &s, "jdoe");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() * 2 / 3]).unwrap();
    // Loading keeps what it can; a copy could not be faithful.
    let o = bin()
        .args(["export", "mcap"])
        .arg(&path)
        .args(["--out", dir.path().join("x.mcap").to_str().unwrap()])
        .assert()
        .failure();
    let err = String::from_utf8_lossy(&o.get_output().stderr).into_owned();
    assert!(
        err.contains("trial.mcap: record") && err.contains("cannot be read"),
        "{err}"
    );
    assert!(!dir.path().join("x.mcap").exists());
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn exporting_an_annotated_file_again_replaces_the_same_annotator_and_keeps_others() {
    let dir = tempfile::tempdir().unwrap();
    let (path, s) = session_in(dir.path(), "trial");
    let (a, _) = annotate(&path, &s, "jdoe");
    let first = dir.path().join("first.mcap");
    export_annotated(
        &path,
        &first,
        &Embed {
            annotation: &a,
            file_bytes: store::to_json(&a, 1, 0).as_bytes(),
            file: Path::new("a"),
            converted_from: None,
        },
        false,
    )
    .unwrap();
    // Another annotator's annotation added to the annotated copy.
    let hash = |p: &Path| load_session(p).unwrap().meta.content_hash;
    let mut b = a.clone();
    b.annotator = "ann".into();
    b.session_hash = hash(&first);
    b.tracks.truncate(1);
    let second = dir.path().join("second.mcap");
    export_annotated(
        &first,
        &second,
        &Embed {
            annotation: &b,
            file_bytes: store::to_json(&b, 1, 0).as_bytes(),
            file: Path::new("b"),
            converted_from: None,
        },
        false,
    )
    .unwrap();
    let back = load_session(&second).unwrap();
    let mut who: Vec<_> = back
        .embedded_annotations
        .iter()
        .map(|e| e.annotation.annotator.as_str())
        .collect();
    who.sort();
    assert_eq!(who, ["ann", "jdoe"]);
    // jdoe's again, changed: replaced, not doubled.
    let mut a2 = a.clone();
    a2.tracks[0].segments.pop();
    a2.session_hash = hash(&second);
    let third = dir.path().join("third.mcap");
    let r = export_annotated(
        &second,
        &third,
        &Embed {
            annotation: &a2,
            file_bytes: store::to_json(&a2, 2, 0).as_bytes(),
            file: Path::new("a2"),
            converted_from: None,
        },
        false,
    )
    .unwrap();
    assert_eq!(r.replaced.len(), 4, "{:?}", r.replaced); // 2 channels, the attachment, the metadata record
    let back = load_session(&third).unwrap();
    // Each metadata record names the recording its annotation was exported from (ann's: `first`).
    assert!(back.meta.warnings.is_empty(), "{:?}", back.meta.warnings);
    assert_eq!(back.embedded_annotations.len(), 2);
    let j = back
        .embedded_annotations
        .iter()
        .find(|e| e.annotation.annotator == "jdoe")
        .unwrap();
    assert_eq!(j.annotation.tracks, a2.tracks);
    let o = read_all(&third);
    assert_eq!(
        o.attachments.len(),
        2,
        "one attachment per annotator: {:?}",
        o.attachments.iter().map(|x| &x.0).collect::<Vec<_>>()
    );
    assert_same_streams(&back.streams, &s.streams, "third");
}

#[test]
fn the_tui_loader_shows_an_embedded_annotation_and_saves_next_to_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let (path, s) = session_in(dir.path(), "trial");
    let (a, _) = annotate(&path, &s, "jdoe");
    let out = dir.path().join("shared.mcap");
    bin()
        .args(["export", "mcap"])
        .arg(&path)
        .arg("--out")
        .arg(&out)
        .assert()
        .success();
    let vocab = Vocabularies::builtin();
    let load: surgemark::tui::load::LoadFn =
        Arc::new(|p: &Path, _: &mut dyn FnMut(f64)| load_session(p).map_err(|e| e.to_string()));
    // The annotator of the embedded annotation edits it; it is saved next to the file, the MCAP is untouched.
    let mcap_before = std::fs::read(&out).unwrap();
    let mut opened = surgemark::tui::load::open(&out, "jdoe", &vocab, &load, &mut |_| {}).unwrap();
    assert_eq!(opened.annotation.tracks, a.tracks);
    assert!(
        opened.notes.iter().any(|n| n.contains("embedded")),
        "{:?}",
        opened.notes
    );
    let ws = opened.workspace.as_mut().unwrap();
    ws.apply(surgemark::annotate::Edit::RemoveTrack {
        track: "notes".into(),
    })
    .unwrap();
    ws.save().unwrap();
    drop(opened);
    assert_eq!(std::fs::read(&out).unwrap(), mcap_before);
    let saved = store::load(
        &dir.path().join("shared.jdoe.annotation.json"),
        &store::LoadCheck::default(),
    )
    .unwrap();
    assert_eq!(saved.annotation.tracks, a.tracks[..1]);
    // Now the file next to the session wins.
    let opened = surgemark::tui::load::open(&out, "jdoe", &vocab, &load, &mut |_| {}).unwrap();
    assert_eq!(opened.annotation.tracks.len(), 1);
    drop(opened);
    // Someone else sees the embedded annotation's tracks read-only, and their own default tracks.
    let opened = surgemark::tui::load::open(&out, "ann", &vocab, &load, &mut |_| {}).unwrap();
    let names: Vec<_> = opened
        .read_only_tracks
        .iter()
        .map(|t| t.name.as_str())
        .collect();
    // jdoe's file next to the session now holds one track; the embedded one is shadowed by it.
    assert_eq!(names, ["jdoe:surgemes"]);
    assert!(opened.read_only_tracks.iter().all(|t| t.read_only));
    drop(opened);
    std::fs::remove_file(dir.path().join("shared.jdoe.annotation.json")).unwrap();
    let opened = surgemark::tui::load::open(&out, "ann", &vocab, &load, &mut |_| {}).unwrap();
    let names: Vec<_> = opened
        .read_only_tracks
        .iter()
        .map(|t| t.name.as_str())
        .collect();
    assert_eq!(names, ["jdoe:surgemes", "jdoe:notes"]);
}
