//! ELAN `.eaf`: import of files written by an independent writer (pympi-ling, `scripts/fixtures/make_eaf_fixtures.py`),
//! export → import round trips, the errors (malformed XML, overlap, time outside the session, ...) with file and
//! place, unknown labels as warnings, and the `import eaf` / `export annotations --format eaf` commands: no
//! overwrite without `--force`, a backup with it.

use assert_cmd::Command;
use std::path::{Path, PathBuf};
use surgemark::annotate::eaf::{self, EafError, EafWarning, ExportOptions, ImportOptions, Media};
use surgemark::annotate::store::{self, LoadCheck, OpenOptions, Workspace};
use surgemark::annotate::vocab::Vocabularies;
use surgemark::annotate::{Annotation, Edit, Segment, Track, TrackKind};
use surgemark::cli::import_eaf::session_span;
use surgemark::session::load_session;

use crate::exchange_support;
use exchange_support::{MS, SESSION_END_MS, T0, bin, seg, session_in};

fn fx(name: &str) -> PathBuf {
    exchange_support::fixture("eaf", name)
}

fn import_opts<'a>(v: &'a Vocabularies) -> ImportOptions<'a> {
    ImportOptions {
        origin_ns: T0,
        end_ns: T0 + SESSION_END_MS * MS,
        session_hash: None,
        vocabularies: Some(v),
    }
}

fn export_opts<'a>(v: &'a Vocabularies, media: Option<&'a Media>) -> ExportOptions<'a> {
    ExportOptions {
        origin_ns: T0,
        session_id: "trial",
        session_hash: "abc",
        annotator: "jdoe",
        media,
        vocabularies: v,
        date: Some("2026-12-20T00:00:00Z"),
    }
}

#[test]
fn session_span_is_first_timestamp_to_last_plus_one_sample() {
    let dir = tempfile::tempdir().unwrap();
    let (_, s) = session_in(dir.path(), "trial");
    assert_eq!(session_span(&s), Some((T0, T0 + SESSION_END_MS * MS)));
}

#[test]
fn pympi_valid_fixture_imports_tiers_as_tracks() {
    let v = Vocabularies::builtin();
    let got = eaf::read(&fx("valid.eaf"), &import_opts(&v)).unwrap();
    assert!(got.warnings.is_empty(), "{:?}", got.warnings);
    assert_eq!(got.tracks.len(), 3);

    let s = &got.tracks[0];
    assert_eq!(
        (s.name.as_str(), s.kind, s.vocabulary.as_str(), s.read_only),
        ("surgemes", TrackKind::Surgeme, "jigsaws", false)
    );
    assert_eq!(
        s.segments,
        vec![
            seg(0, 1500, "G1"),
            seg(1500, 4000, "G5"),
            seg(4000, 5200, "G8"),
            seg(6000, 9000, "G2"),
            seg(9000, 12500, "G3"),
        ]
    );
    let f = &got.tracks[1];
    assert_eq!(
        (f.name.as_str(), f.kind, f.vocabulary.as_str()),
        ("force_states", TrackKind::ForceState, "force_states")
    );
    assert_eq!(
        f.segments,
        vec![
            seg(0, 2000, "idle"),
            seg(2000, 7000, "interaction"),
            seg(7000, 8000, "free_motion"),
            seg(8000, 12000, "thread_traction"),
        ]
    );
    // Any other tier is a free track without a vocabulary.
    let n = &got.tracks[2];
    assert_eq!(
        (n.name.as_str(), n.kind, n.vocabulary.as_str()),
        ("notes", TrackKind::Free, "")
    );
    assert_eq!(n.segments, vec![seg(3000, 3500, "needle slipped")]);
    assert!(got.media.is_empty());
}

fn err_text(e: &EafError, path: &Path) -> String {
    e.to_string().replace(&path.display().to_string(), "FILE")
}

#[test]
fn pympi_overlap_fixture_is_refused_with_both_annotations() {
    let v = Vocabularies::builtin();
    let p = fx("overlap.eaf");
    let e = eaf::read(&p, &import_opts(&v)).unwrap_err();
    assert!(matches!(e, EafError::Overlap { .. }), "{e:?}");
    assert_eq!(
        err_text(&e, &p),
        "FILE:19:4: tier \"surgemes\", annotation a2 \"G1\" [0 ms = 0.000 s, 2000 ms = 2.000 s) overlaps \
         annotation a3 \"G2\" [1500 ms = 1.500 s, 3000 ms = 3.000 s) on line 19 (annotations of one tier must not \
         overlap; fix one of them in ELAN)"
    );
}

#[test]
fn pympi_unknown_label_fixture_imports_with_a_warning_naming_tier_time_and_label() {
    let v = Vocabularies::builtin();
    let p = fx("unknown_label.eaf");
    let got = eaf::read(&p, &import_opts(&v)).unwrap();
    assert_eq!(
        got.tracks[0].segments,
        vec![seg(0, 1000, "G1"), seg(1000, 2000, "G99")]
    );
    assert_eq!(got.warnings.len(), 1, "{:?}", got.warnings);
    assert!(
        matches!(&got.warnings[0], EafWarning::UnknownLabel { place, vocabulary, .. }
        if place.label == "G99" && place.start_ms == 1000 && vocabulary == "jigsaws")
    );
    assert_eq!(
        got.warnings[0]
            .to_string()
            .replace(&p.display().to_string(), "FILE"),
        "FILE:19:4: tier \"surgemes\", annotation a3 \"G99\" [1000 ms = 1.000 s, 2000 ms = 2.000 s): label \"G99\" \
         is not in vocabulary \"jigsaws\" (imported as it is)"
    );
}

#[test]
fn pympi_beyond_session_fixture_is_refused_naming_the_time() {
    let v = Vocabularies::builtin();
    let p = fx("beyond_session.eaf");
    let e = eaf::read(&p, &import_opts(&v)).unwrap_err();
    assert_eq!(
        err_text(&e, &p),
        "FILE:19:4: tier \"surgemes\", annotation a3 \"G2\" [19000 ms = 19.000 s, 25000 ms = 25.000 s) lies outside \
         the session, which runs from 0 ms to 20010 ms = 20.010 s (0 = the session's first timestamp); the file \
         belongs to another recording or its times are shifted"
    );
    // The same file fits a session that is long enough.
    let long = ImportOptions {
        end_ns: T0 + 25_000 * MS,
        ..import_opts(&v)
    };
    assert_eq!(eaf::read(&p, &long).unwrap().tracks[0].segments.len(), 2);
}

#[test]
fn malformed_xml_names_file_line_and_column() {
    let v = Vocabularies::builtin();
    let p = fx("malformed.eaf");
    let e = eaf::read(&p, &import_opts(&v)).unwrap_err();
    let t = err_text(&e, &p);
    assert!(
        matches!(e, EafError::Xml { pos, .. } if pos.line == 54),
        "{t}"
    );
    assert!(t.starts_with("FILE:54:"), "{t}");
    assert!(
        t.contains("not well-formed XML") && t.contains("TEIR"),
        "{t}"
    );

    // Cut off in the middle of a tag.
    let cut = "<?xml version=\"1.0\"?>\n<ANNOTATION_DOCUMENT>\n  <HEADER TIME_UNITS=\"milliseconds\"/>\n  <TIME_ORD";
    let e = eaf::parse(cut, Path::new("cut.eaf"), &import_opts(&v)).unwrap_err();
    assert!(
        matches!(e, EafError::Xml { pos, .. } if pos.line == 4),
        "{e}"
    );
    assert!(e.to_string().starts_with("cut.eaf:4:"), "{e}");

    // Not UTF-8: the line of the first bad byte.
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("latin1.eaf");
    std::fs::write(
        &bad,
        b"<?xml version=\"1.0\"?>\n<ANNOTATION_DOCUMENT>\n\xe9</ANNOTATION_DOCUMENT>",
    )
    .unwrap();
    let e = eaf::read(&bad, &import_opts(&v)).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}:3:1: not well-formed XML: not UTF-8 text (ELAN writes UTF-8)",
            bad.display()
        )
    );
    // A missing file names it.
    let missing = dir.path().join("nope.eaf");
    let e = eaf::read(&missing, &import_opts(&v)).unwrap_err();
    assert!(
        e.to_string()
            .starts_with(&format!("cannot read {}: ", missing.display())),
        "{e}"
    );
}

/// An ELAN document with one tier whose annotations are given as XML.
fn doc(slots: &str, tier: &str) -> String {
    format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<ANNOTATION_DOCUMENT AUTHOR=\"\" DATE=\"2026-01-01T00:00:00Z\" \
         FORMAT=\"3.0\" VERSION=\"3.0\">\n<HEADER TIME_UNITS=\"milliseconds\"/>\n<TIME_ORDER>\n{slots}</TIME_ORDER>\n\
         {tier}\n</ANNOTATION_DOCUMENT>\n"
    )
}

#[test]
fn structural_errors_name_the_place() {
    let v = Vocabularies::builtin();
    let o = import_opts(&v);
    let p = Path::new("x.eaf");
    let slots = "<TIME_SLOT TIME_SLOT_ID=\"ts1\" TIME_VALUE=\"0\"/>\n<TIME_SLOT TIME_SLOT_ID=\"ts2\"/>\n\
                 <TIME_SLOT TIME_SLOT_ID=\"ts3\" TIME_VALUE=\"500\"/>\n";
    let ann = |id: &str, r1: &str, r2: &str, v: &str| {
        format!(
            "<ANNOTATION><ALIGNABLE_ANNOTATION ANNOTATION_ID=\"{id}\" TIME_SLOT_REF1=\"{r1}\" TIME_SLOT_REF2=\"{r2}\">\
             <ANNOTATION_VALUE>{v}</ANNOTATION_VALUE></ALIGNABLE_ANNOTATION></ANNOTATION>"
        )
    };
    let tier = |body: String| format!("<TIER TIER_ID=\"surgemes\">\n{body}\n</TIER>");

    // Line 9 is the tier's first annotation line: 3 header lines, TIME_ORDER + 3 slots + its end, the tier tag.
    let e = eaf::parse(&doc(slots, &tier(ann("a1", "ts1", "ts2", "G1"))), p, &o).unwrap_err();
    assert_eq!(
        e.to_string(),
        "x.eaf:10:13: tier \"surgemes\": annotation a1 refers to time slot \"ts2\", which has no time value (an \
         unaligned slot): align the annotation in ELAN first"
    );
    let e = eaf::parse(&doc(slots, &tier(ann("a1", "ts1", "ts9", "G1"))), p, &o).unwrap_err();
    assert_eq!(
        e.to_string(),
        "x.eaf:10:13: tier \"surgemes\": annotation a1 refers to time slot \"ts9\", which TIME_ORDER does not define"
    );
    let e = eaf::parse(&doc(slots, &tier(ann("a1", "ts3", "ts1", "G1"))), p, &o).unwrap_err();
    assert_eq!(
        e.to_string(),
        "x.eaf:10:13: tier \"surgemes\", annotation a1 \"G1\" [500 ms = 0.500 s, 0 ms = 0.000 s) does not end after \
         it starts (surgemark segments need a positive duration)"
    );
    let e = eaf::parse(&doc(slots, &tier(ann("a1", "ts1", "ts3", " "))), p, &o).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("x.eaf:10:13: tier \"surgemes\", annotation a1 \"\" [0 ms")
            && e.to_string().contains("has an empty label"),
        "{e}"
    );
    let two = format!(
        "{}\n<TIER TIER_ID=\"surgemes\"/>",
        tier(ann("a1", "ts1", "ts3", "G1"))
    );
    let e = eaf::parse(&doc(slots, &two), p, &o).unwrap_err();
    assert_eq!(
        e.to_string(),
        "x.eaf:12:1: two tiers are named \"surgemes\" (the first on line 9); rename one"
    );
    let bad_value = "<TIME_SLOT TIME_SLOT_ID=\"ts1\" TIME_VALUE=\"1.5e3\"/>\n";
    let e = eaf::parse(&doc(bad_value, "<TIER TIER_ID=\"t\"/>"), p, &o).unwrap_err();
    assert_eq!(
        e.to_string(),
        "x.eaf:5:1: time slot ts1: TIME_VALUE \"1.5e3\" is not a whole number of milliseconds"
    );
    let e = eaf::parse("<?xml version=\"1.0\"?>\n<TextGrid/>", p, &o).unwrap_err();
    assert_eq!(
        e.to_string(),
        "x.eaf:2:1: not an ELAN annotation document: the root element is <TextGrid>, expected <ANNOTATION_DOCUMENT>"
    );
    let frames = doc("", "").replace("milliseconds", "PAL-frames");
    let e = eaf::parse(&frames, p, &o).unwrap_err();
    assert!(
        e.to_string()
            .starts_with("x.eaf:3:1: TIME_UNITS is \"PAL-frames\""),
        "{e}"
    );
    // A negative time is outside the session too.
    let neg = "<TIME_SLOT TIME_SLOT_ID=\"ts1\" TIME_VALUE=\"-40\"/>\n<TIME_SLOT TIME_SLOT_ID=\"ts3\" TIME_VALUE=\"500\"/>\n";
    let e = eaf::parse(&doc(neg, &tier(ann("a1", "ts1", "ts3", "G1"))), p, &o).unwrap_err();
    assert!(
        matches!(e, EafError::OutsideSession { ref place, .. } if place.start_ms == -40),
        "{e}"
    );
    // Huge values do not overflow: they are outside the session.
    let huge = format!(
        "<TIME_SLOT TIME_SLOT_ID=\"ts1\" TIME_VALUE=\"0\"/>\n<TIME_SLOT TIME_SLOT_ID=\"ts3\" TIME_VALUE=\"{}\"/>\n",
        i64::MAX
    );
    let e = eaf::parse(&doc(&huge, &tier(ann("a1", "ts1", "ts3", "G1"))), p, &o).unwrap_err();
    assert!(matches!(e, EafError::OutsideSession { .. }), "{e}");
}

#[test]
fn reference_tiers_take_their_parents_times() {
    let v = Vocabularies::builtin();
    let slots = "<TIME_SLOT TIME_SLOT_ID=\"ts1\" TIME_VALUE=\"100\"/>\n<TIME_SLOT TIME_SLOT_ID=\"ts2\" TIME_VALUE=\"900\"/>\n";
    let tiers = "<TIER TIER_ID=\"surgemes\"><ANNOTATION><ALIGNABLE_ANNOTATION ANNOTATION_ID=\"a1\" \
                 TIME_SLOT_REF1=\"ts1\" TIME_SLOT_REF2=\"ts2\"><ANNOTATION_VALUE>G2</ANNOTATION_VALUE>\
                 </ALIGNABLE_ANNOTATION></ANNOTATION></TIER>\n<TIER TIER_ID=\"comment\" PARENT_REF=\"surgemes\">\
                 <ANNOTATION><REF_ANNOTATION ANNOTATION_ID=\"a2\" ANNOTATION_REF=\"a1\"><ANNOTATION_VALUE>slow\
                 </ANNOTATION_VALUE></REF_ANNOTATION></ANNOTATION></TIER>";
    let got = eaf::parse(&doc(slots, tiers), Path::new("r.eaf"), &import_opts(&v)).unwrap();
    assert_eq!(got.tracks[1].name, "comment");
    assert_eq!(got.tracks[1].kind, TrackKind::Free);
    assert_eq!(got.tracks[1].segments, vec![seg(100, 900, "slow")]);
}

/// Every kind of track surgemark has, on whole milliseconds.
fn rich_annotation() -> Annotation {
    let mut a = Annotation::new("trial", "", "jdoe");
    a.tracks = store::default_tracks();
    a.tracks[0].segments = vec![
        seg(0, 1500, "G1"),
        seg(1500, 4000, "G5"),
        seg(4200, 9000, "G2"),
    ];
    a.tracks[1].segments = vec![seg(0, 2000, "idle"), seg(2000, 5000, "interaction")];
    let mut psm2 = Track::new("force_states PSM2", TrackKind::ForceState, "force_states");
    psm2.segments = vec![seg(10, 20, "free_motion")];
    a.tracks.push(psm2);
    let mut auto = Track::new("surgemes (auto)", TrackKind::Surgeme, "jigsaws");
    auto.read_only = true;
    auto.segments = vec![seg(0, 1400, "G1"), seg(1400, 20_000, "G5")];
    a.tracks.push(auto);
    let mut auto_f = Track::new(
        "force_states PSM1 (auto)",
        TrackKind::ForceState,
        "force_states",
    );
    auto_f.read_only = true;
    auto_f.segments = vec![seg(0, 1, "idle")];
    a.tracks.push(auto_f);
    let mut notes = Track::new("notes & <remarks>", TrackKind::Free, "");
    notes.segments = vec![seg(
        3000,
        3500,
        "needle \"slipped\" <again> & 'then' ünïcode",
    )];
    a.tracks.push(notes);
    let mut phases = Track::new("phases", TrackKind::Free, "my_phases");
    phases.segments = vec![seg(0, 5000, "prep"), seg(5000, 20_010, "closure")];
    a.tracks.push(phases);
    a.tracks.push(Track::new("empty", TrackKind::Free, ""));
    a
}

#[test]
fn export_then_import_gives_identical_tracks() {
    let v = Vocabularies::builtin();
    let a = rich_annotation();
    let text = eaf::to_eaf(&a.tracks, &export_opts(&v, None)).unwrap();
    let got = eaf::parse(&text, Path::new("rt.eaf"), &import_opts(&v)).unwrap();
    assert_eq!(got.tracks, a.tracks);
    // The one warning: "my_phases" is not a vocabulary surgemark defines (the export built its CV from the labels).
    assert_eq!(got.warnings.len(), 1, "{:?}", got.warnings);
    assert!(
        matches!(&got.warnings[0], EafWarning::UnknownVocabulary { tier, vocabulary, .. }
        if tier == "phases" && vocabulary == "my_phases")
    );
    assert_eq!(
        got.properties
            .iter()
            .find(|(k, _)| k == eaf::PROP_ORIGIN_NS)
            .map(|(_, v)| v.as_str()),
        Some("1700000000000000000")
    );
}

#[test]
fn export_writes_eaf_3_with_vocabularies_and_media_only_when_given() {
    let v = Vocabularies::builtin();
    let a = rich_annotation();
    let text = eaf::to_eaf(&a.tracks, &export_opts(&v, None)).unwrap();
    assert!(text.starts_with(
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n<ANNOTATION_DOCUMENT AUTHOR=\"jdoe\" \
        DATE=\"2026-12-20T00:00:00Z\" FORMAT=\"3.0\" VERSION=\"3.0\""
    ));
    assert!(
        text.contains("<HEADER MEDIA_FILE=\"\" TIME_UNITS=\"milliseconds\">\n        <PROPERTY")
    );
    assert!(!text.contains("MEDIA_DESCRIPTOR"));
    // Two slots per annotation (12 annotations), in time order.
    assert_eq!(text.matches("<TIME_SLOT ").count(), 24);
    assert!(text.contains("<TIME_SLOT TIME_SLOT_ID=\"ts1\" TIME_VALUE=\"0\"/>"));
    assert!(text.contains("<TIME_SLOT TIME_SLOT_ID=\"ts24\" TIME_VALUE=\"20010\"/>"));
    // One tier per track; automatic tracks recognisable by name and annotator.
    for t in [
        "<TIER ANNOTATOR=\"jdoe\" LINGUISTIC_TYPE_REF=\"surgeme/jigsaws\" TIER_ID=\"surgemes\">",
        "<TIER ANNOTATOR=\"jdoe\" LINGUISTIC_TYPE_REF=\"force_state/force_states\" TIER_ID=\"force_states\">",
        "<TIER ANNOTATOR=\"surgemark (automatic)\" LINGUISTIC_TYPE_REF=\"surgeme/jigsaws\" TIER_ID=\"surgemes (auto)\">",
        "<TIER ANNOTATOR=\"jdoe\" LINGUISTIC_TYPE_REF=\"free\" TIER_ID=\"notes &amp; &lt;remarks&gt;\">",
        "<TIER ANNOTATOR=\"jdoe\" LINGUISTIC_TYPE_REF=\"free\" TIER_ID=\"empty\"/>",
    ] {
        assert!(text.contains(t), "{t}");
    }
    assert_eq!(text.matches("<TIER ").count(), 8);
    assert!(text.contains(
        "<LINGUISTIC_TYPE GRAPHIC_REFERENCES=\"false\" LINGUISTIC_TYPE_ID=\"surgeme/jigsaws\" TIME_ALIGNABLE=\"true\" \
         CONTROLLED_VOCABULARY_REF=\"jigsaws\"/>"
    ));
    assert!(
        text.contains(
            "<LANGUAGE LANG_DEF=\"http://cdb.iso.org/lg/CDB-00138502-001\" LANG_ID=\"eng\""
        )
    );
    assert!(text.contains("<CONTROLLED_VOCABULARY CV_ID=\"jigsaws\">"));
    assert!(text.contains(
        "<CV_ENTRY_ML CVE_ID=\"cve-jigsaws-G15\">\n            <CVE_VALUE DESCRIPTION=\"Pulling suture with both \
         hands\" LANG_REF=\"eng\">G15</CVE_VALUE>"
    ));
    assert!(text.contains(
        "<CVE_VALUE DESCRIPTION=\"free motion\" LANG_REF=\"eng\">free_motion</CVE_VALUE>"
    ));
    let jig = &text[text.find("CV_ID=\"jigsaws\"").unwrap()..];
    let jig = &jig[..jig.find("</CONTROLLED_VOCABULARY>").unwrap()];
    assert_eq!(jig.matches("<CV_ENTRY_ML").count(), 15);
    // Annotations in the vocabulary refer to its entries.
    assert!(text.contains("ANNOTATION_ID=\"a1\" CVE_REF=\"cve-jigsaws-G1\" TIME_SLOT_REF1=\"ts"));

    let m = Media {
        path: PathBuf::from("/data/trial 1.mp4"),
        relative: Some("./trial 1.mp4".into()),
    };
    let text = eaf::to_eaf(&a.tracks, &export_opts(&v, Some(&m))).unwrap();
    assert!(text.contains(
        "<MEDIA_DESCRIPTOR MEDIA_URL=\"file:///data/trial%201.mp4\" MIME_TYPE=\"video/mp4\" \
         RELATIVE_MEDIA_URL=\"./trial 1.mp4\"/>"
    ));
}

#[test]
fn export_rounds_to_milliseconds_and_refuses_what_ms_cannot_hold() {
    let v = Vocabularies::builtin();
    let mut t = Track::new("surgemes", TrackKind::Surgeme, "jigsaws");
    t.segments = vec![
        Segment::new(T0 + 33_333_333, T0 + 66_666_667, "G1"),
        Segment::new(T0 + 66_666_667, T0 + 100_500_000, "G2"),
    ];
    let text = eaf::to_eaf(std::slice::from_ref(&t), &export_opts(&v, None)).unwrap();
    let got = eaf::parse(&text, Path::new("r.eaf"), &import_opts(&v)).unwrap();
    assert_eq!(
        got.tracks[0].segments,
        vec![seg(33, 67, "G1"), seg(67, 101, "G2")]
    );

    t.segments = vec![Segment::new(T0 + 1_000_000, T0 + 1_400_000, "G1")];
    let e = eaf::to_eaf(std::slice::from_ref(&t), &export_opts(&v, None)).unwrap_err();
    assert!(
        matches!(e, EafError::SubMillisecond { index: 0, .. }),
        "{e}"
    );
    t.segments = vec![Segment::new(T0 - 2 * MS, T0 + 5 * MS, "G1")];
    let e = eaf::to_eaf(std::slice::from_ref(&t), &export_opts(&v, None)).unwrap_err();
    assert_eq!(
        e.to_string(),
        "track \"surgemes\": segment 0 \"G1\" starts at 1699999999998000000 ns, 2 ms = 0.002 s before the session's \
         first timestamp; ELAN times cannot be negative"
    );
    t.segments = vec![Segment::new(T0, T0 + 5 * MS, "bell\u{7}")];
    let e = eaf::to_eaf(std::slice::from_ref(&t), &export_opts(&v, None)).unwrap_err();
    assert!(matches!(e, EafError::NotXmlText { .. }), "{e}");
}

fn run_ok(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn run_err(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap();
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    String::from_utf8(out.stderr).unwrap()
}

#[test]
fn cli_import_of_pympi_fixtures() {
    let dir = tempfile::tempdir().unwrap();
    let (session, _) = session_in(dir.path(), "trial");
    let out = run_ok(
        bin()
            .args(["import", "eaf"])
            .arg(fx("valid.eaf"))
            .arg("--session")
            .arg(&session)
            .args(["--annotator", "elan"]),
    );
    let ap = dir.path().join("trial.elan.annotation.json");
    assert!(
        out.starts_with(&format!(
            "imported 3 tier(s), 10 segment(s) from {} into {}\n",
            fx("valid.eaf").display(),
            ap.display()
        )),
        "{out}"
    );
    assert!(
        out.contains(
            "  \"surgemes\": 5 segment(s), surgeme track, vocabulary jigsaws\n  \"force_states\": 4 segment(s), \
             force-state track, vocabulary force_states\n  \"notes\": 1 segment(s), free track\n"
        ),
        "{out}"
    );
    let l = store::load(&ap, &LoadCheck::default()).unwrap();
    let lib = eaf::read(&fx("valid.eaf"), &import_opts(&Vocabularies::builtin())).unwrap();
    assert_eq!(l.annotation.tracks, lib.tracks);
    assert_eq!(l.annotation.annotator, "elan");
    assert_eq!(l.annotation.session_id, "trial");
    assert_eq!(
        l.annotation.session_hash,
        load_session(&session).unwrap().meta.content_hash
    );
    assert_eq!(l.annotation.tracks[0].segments[4], seg(9000, 12500, "G3"));

    // Unknown labels: imported, with the warning on stderr.
    let out = bin()
        .args(["import", "eaf"])
        .arg(fx("unknown_label.eaf"))
        .arg("--session")
        .arg(&session)
        .args(["--annotator", "other"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert!(
        stderr.contains(&format!(
            "warning: {}:19:4: tier \"surgemes\", annotation a3 \"G99\" [1000 ms = 1.000 s, 2000 ms = 2.000 s): label \
             \"G99\" is not in vocabulary \"jigsaws\"",
            fx("unknown_label.eaf").display()
        )),
        "{stderr}"
    );

    // Refused files: exit 1, the message names file and place, and nothing is written.
    for (name, expect) in [
        (
            "overlap.eaf",
            ":19:4: tier \"surgemes\", annotation a2 \"G1\"",
        ),
        (
            "beyond_session.eaf",
            ":19:4: tier \"surgemes\", annotation a3 \"G2\" [19000 ms",
        ),
        ("malformed.eaf", ":54:"),
    ] {
        let err = run_err(
            bin()
                .args(["import", "eaf"])
                .arg(fx(name))
                .arg("--session")
                .arg(&session)
                .args(["--annotator", "refused"]),
        );
        assert!(
            err.contains(&format!("{}{expect}", fx(name).display())),
            "{name}: {err}"
        );
    }
    assert!(!dir.path().join("trial.refused.annotation.json").exists());
}

#[test]
fn cli_export_then_import_round_trips_and_never_overwrites_without_force() {
    let dir = tempfile::tempdir().unwrap();
    let (session, loaded) = session_in(dir.path(), "trial");
    let mut a = rich_annotation();
    a.session_hash = loaded.meta.content_hash.clone();
    let src = store::annotation_path(&session, "jdoe");
    store::save(&src, &a, 1, 0, 0).unwrap();
    std::fs::write(dir.path().join("trial.mp4"), b"").unwrap();

    // Export: the session is found next to the annotation, the video next to the session.
    let eaf_path = dir.path().join("trial.eaf");
    run_ok(
        bin()
            .args(["export", "annotations"])
            .arg(&src)
            .args(["--format", "eaf", "--out"])
            .arg(&eaf_path),
    );
    let text = std::fs::read_to_string(&eaf_path).unwrap();
    let video = std::fs::canonicalize(dir.path().join("trial.mp4")).unwrap();
    assert!(
        text.contains(&format!(
            "<MEDIA_DESCRIPTOR MEDIA_URL=\"{}\" MIME_TYPE=\"video/mp4\" RELATIVE_MEDIA_URL=\"./trial.mp4\"/>",
            eaf::file_url(&video)
        )),
        "{text}"
    );
    assert!(text.contains(&format!(
        "<PROPERTY NAME=\"surgemark.session_hash\">{}</PROPERTY>",
        loaded.meta.content_hash
    )));

    // Import into another annotator: identical tracks.
    let import = |force: bool| {
        let mut c = bin();
        c.args(["import", "eaf"])
            .arg(&eaf_path)
            .arg("--session")
            .arg(&session)
            .args(["--annotator", "back"]);
        if force {
            c.arg("--force");
        }
        c
    };
    run_ok(&mut import(false));
    let dst = store::annotation_path(&session, "back");
    let first = std::fs::read(&dst).unwrap();
    let l = store::load(&dst, &LoadCheck::default()).unwrap();
    assert_eq!(l.annotation.tracks, a.tracks);

    // Again without --force: refused, file untouched.
    let err = run_err(&mut import(false));
    assert!(
        err.contains(&format!("{} already exists (8 track(s))", dst.display()))
            && err.contains("--force"),
        "{err}"
    );
    assert_eq!(std::fs::read(&dst).unwrap(), first);
    assert!(store::backups(&dst).is_empty());

    // With --force, from a file with fewer tiers: replaced, the old one kept as a backup, and said where.
    let small = dir.path().join("small.eaf");
    std::fs::copy(fx("valid.eaf"), &small).unwrap();
    let out = run_ok(
        bin()
            .args(["import", "eaf"])
            .arg(&small)
            .arg("--session")
            .arg(&session)
            .args(["--annotator", "back", "--force"]),
    );
    let backups = store::backups(&dst);
    assert_eq!(backups.len(), 1, "{backups:?}");
    let (g, bpath) = &backups[0];
    assert_eq!(*g, l.generation);
    assert_eq!(
        *bpath,
        dir.path()
            .join(".backups")
            .join(format!("trial.back.annotation.json.~{g}~"))
    );
    assert!(
        out.contains(&format!(
            "the replaced annotation is kept as {}",
            bpath.display()
        )),
        "{out}"
    );
    assert_eq!(std::fs::read(bpath).unwrap(), first);
    let now = store::load(&dst, &LoadCheck::default()).unwrap();
    assert_eq!(now.annotation.tracks.len(), 3);
    assert_eq!(now.annotation.tracks[2].name, "notes");
    assert_eq!(now.generation, l.generation + 1);
}

#[test]
fn force_keeps_unsaved_journal_edits_in_the_backup() {
    let dir = tempfile::tempdir().unwrap();
    let (session, loaded) = session_in(dir.path(), "trial");
    // An annotation with an edit that is only in the journal (the editor died before saving).
    {
        let (mut ws, _) = Workspace::open(
            &session,
            "jdoe",
            &OpenOptions {
                session_hash: loaded.meta.content_hash.clone(),
                ..OpenOptions::default()
            },
        )
        .unwrap();
        ws.apply(Edit::Insert {
            track: "surgemes".into(),
            segment: seg(100, 200, "G4"),
        })
        .unwrap();
        assert!(ws.is_dirty());
    }
    let ap = store::annotation_path(&session, "jdoe");
    assert!(!ap.exists() && store::journal_path(&ap).exists());

    let cmd = |force: bool| {
        let mut c = bin();
        c.args(["import", "eaf"])
            .arg(fx("valid.eaf"))
            .arg("--session")
            .arg(&session)
            .args(["--annotator", "jdoe"]);
        if force {
            c.arg("--force");
        }
        c
    };
    let err = run_err(&mut cmd(false));
    assert!(
        err.contains("1 unsaved edit(s) restored from its journal"),
        "{err}"
    );
    assert!(!ap.exists() && store::journal_path(&ap).exists());

    run_ok(&mut cmd(true));
    let backups = store::backups(&ap);
    assert_eq!(backups.len(), 1, "{backups:?}");
    let old = store::load(&backups[0].1, &LoadCheck::default()).unwrap();
    assert_eq!(old.annotation.tracks[0].segments, vec![seg(100, 200, "G4")]);
    let now = store::load(&ap, &LoadCheck::default()).unwrap();
    assert_eq!(now.annotation.tracks[0].segments.len(), 5);
    assert!(!store::journal_path(&ap).exists());
}

#[test]
fn cli_export_eaf_needs_a_session() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("lonely.jdoe.annotation.json");
    store::save(&p, &rich_annotation(), 1, 0, 0).unwrap();
    let err = run_err(
        bin()
            .args(["export", "annotations"])
            .arg(&p)
            .args(["--format", "eaf"]),
    );
    assert!(
        err.contains(&format!(
            "{}: no session trial.mcap or .bag next to it",
            p.display()
        )) && err.contains("--session"),
        "{err}"
    );
    // With --session it works, and with no video there is no MEDIA_DESCRIPTOR.
    let (session, _) = session_in(dir.path(), "elsewhere");
    let out = run_ok(
        bin()
            .args(["export", "annotations"])
            .arg(&p)
            .args(["--format", "eaf", "--session"])
            .arg(&session),
    );
    assert!(out.contains("TIER_ID=\"surgemes (auto)\"") && !out.contains("MEDIA_DESCRIPTOR"));
}

#[test]
fn import_into_an_annotation_open_in_an_editor_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (session, _) = session_in(dir.path(), "trial");
    let (_ws, _) = Workspace::open(&session, "jdoe", &OpenOptions::default()).unwrap();
    let err = run_err(
        bin()
            .args(["import", "eaf"])
            .arg(fx("valid.eaf"))
            .arg("--session")
            .arg(&session)
            .args(["--annotator", "jdoe", "--force"]),
    );
    let ap = store::annotation_path(&session, "jdoe");
    assert!(
        err.contains(&format!(
            "{} is open in another surgemark process",
            ap.display()
        )),
        "{err}"
    );
    assert!(!ap.exists());
}

#[test]
fn no_input_panics_truncated_or_corrupted_files_are_errors_or_imports() {
    let v = Vocabularies::builtin();
    let o = import_opts(&v);
    let text = std::fs::read_to_string(fx("valid.eaf")).unwrap();
    let p = Path::new("v.eaf");
    // Every cut before the end of the closing root tag is an error; cutting trailing whitespace is not.
    let complete = text.trim_end().len();
    for i in (0..text.len()).filter(|i| text.is_char_boundary(*i)) {
        assert_eq!(
            eaf::parse(&text[..i], p, &o).is_err(),
            i < complete,
            "cut at {i}"
        );
    }
    let mut ok = 0;
    for (i, _) in text.char_indices().step_by(3) {
        for c in ["<", "\"", ">", "&", "9", "-"] {
            let mut t = text.clone();
            t.replace_range(i..i + t[i..].chars().next().unwrap().len_utf8(), c);
            if eaf::parse(&t, p, &o).is_ok() {
                ok += 1;
            }
        }
    }
    // Some edits only change a label or a time within the session.
    assert!(ok > 0);
    // A DTD (never in ELAN files) is refused with its place rather than expanded.
    let dtd = "<?xml version=\"1.0\"?>\n<!DOCTYPE a [<!ENTITY x \"y\">]>\n<ANNOTATION_DOCUMENT/>";
    let e = eaf::parse(dtd, p, &o).unwrap_err();
    assert_eq!(
        e.to_string(),
        "v.eaf:2:1: not well-formed XML: XML with DTD detected (ELAN files have no DTD; surgemark does not read one)"
    );
}
