//! `surgemark plot` and `surgemark evaluate --plot` end to end: the SVG parsed for its panels, ribbons (labels
//! and fill colours), time range and mismatch strips; the PNG decoded for its size; bad arguments refused with
//! messages that name the file and what to change.

use assert_cmd::Command;
use std::path::{Path, PathBuf};
use surgemark::annotate::store::{LoadCheck, annotation_path, load, save};
use surgemark::annotate::vocab::Vocabularies;
use surgemark::annotate::{Annotation, Segment, Track, TrackKind};
use surgemark::figure::palette;
use surgemark::figure::spec::layout;

const SAMPLE: &str = "sample_sessions/suturing/suturing_E1_001";

/// A copy of a sample session and its ground truth in a temporary folder, with an automatic track that
/// is the manual one with every boundary 1 s late.
fn session_with_auto(dir: &Path) -> (PathBuf, Track) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mcap = dir.join("suturing_E1_001.mcap");
    std::fs::copy(root.join(format!("{SAMPLE}.mcap")), &mcap).expect("copy mcap");
    let truth = dir.join("suturing_E1_001.simulator.annotation.json");
    std::fs::copy(
        root.join(format!("{SAMPLE}.simulator.annotation.json")),
        &truth,
    )
    .expect("copy annotation");
    let manual = load(
        &truth,
        &LoadCheck {
            session_hash: None,
            vocabularies: None,
        },
    )
    .expect("ground truth")
    .annotation;
    let m = manual.track("surgemes").expect("surgemes").clone();
    let mut auto = Track::new("surgemes (auto)", TrackKind::Surgeme, "jigsaws");
    auto.read_only = true;
    let n = m.segments.len();
    for (i, s) in m.segments.iter().enumerate() {
        let shift = |t: i64, last: bool| if last { t } else { t + 1_000_000_000 };
        let start = if i == 0 {
            s.start_ns
        } else {
            shift(s.start_ns, false)
        };
        auto.segments
            .push(Segment::new(start, shift(s.end_ns, i + 1 == n), &s.label));
    }
    let mut a = Annotation::new(&manual.session_id, &manual.session_hash, "auto");
    a.tracks.push(auto);
    save(&annotation_path(&mcap, "auto"), &a, 1, 0, 0).expect("save auto");
    (mcap, m)
}

fn plot(args: &[&str]) -> std::process::Output {
    Command::cargo_bin("surgemark")
        .expect("binary")
        .arg("plot")
        .args(args)
        .output()
        .expect("run")
}

/// (x, y, text) of every text element.
fn texts(doc: &roxmltree::Document) -> Vec<(f64, f64, String)> {
    doc.descendants()
        .filter(|n| n.has_tag_name("text"))
        .map(|n| {
            let f = |a: &str| {
                n.attribute(a)
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(f64::NAN)
            };
            (f("x"), f("y"), n.text().unwrap_or("").trim().to_string())
        })
        .collect()
}

/// (x, y, width, height, fill) of every filled rectangle.
fn rects(doc: &roxmltree::Document) -> Vec<(f64, f64, f64, f64, String)> {
    doc.descendants()
        .filter(|n| n.has_tag_name("rect"))
        .map(|n| {
            let f = |a: &str| {
                n.attribute(a)
                    .and_then(|v| v.parse().ok())
                    .unwrap_or(f64::NAN)
            };
            (
                f("x"),
                f("y"),
                f("width"),
                f("height"),
                n.attribute("fill").unwrap_or("").to_string(),
            )
        })
        .collect()
}

/// The segment rectangles of the ribbon whose name is drawn at height `cy`: full-height rectangles with a
/// label colour.
fn ribbon_rects(
    rs: &[(f64, f64, f64, f64, String)],
    cy: f64,
    fills: &[String],
) -> Vec<(f64, f64, String)> {
    rs.iter()
        .filter(|r| {
            (r.3 - layout::RIBBON as f64).abs() < 0.5
                && r.1 < cy
                && cy < r.1 + r.3
                && fills.contains(&r.4)
        })
        .map(|r| (r.0, r.0 + r.2, r.4.clone()))
        .collect()
}

#[test]
fn svg_has_panels_ribbons_in_tui_colours_and_the_time_range() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mcap, manual) = session_with_auto(dir.path());
    let out = dir.path().join("fig.svg");
    let o = plot(&[
        mcap.to_str().expect("utf8"),
        "--out",
        out.to_str().expect("utf8"),
        "--from",
        "5",
        "--to",
        "30",
        "--width",
        "1200",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("no --model: no GMR band"), "{err}");
    let text = std::fs::read_to_string(&out).expect("svg");
    let doc = roxmltree::Document::parse(&text).expect("valid SVG");
    let ts = texts(&doc);
    let has = |s: &str| ts.iter().filter(|t| t.2 == s).count();
    // The TUI's three default plots, each captioned once.
    for title in ["PSM1 position", "PSM2 position", "PSM1 linear velocity"] {
        assert_eq!(has(title), 1, "{title}: {ts:?}");
    }
    assert_eq!(has("surgemes · simulator"), 1);
    assert_eq!(has("surgemes (auto)"), 1);
    assert_eq!(
        has("≠ manual"),
        1,
        "a mismatch strip under the automatic track"
    );

    // Every manual segment overlapping 5–30 s is a rectangle in its vocabulary colour, clipped to the plot
    // area; the first starts at the area's left edge (5 s falls inside a segment).
    let v = Vocabularies::builtin();
    let jig = v.vocabulary("jigsaws").expect("jigsaws");
    let fills: Vec<String> = (0..20)
        .map(|i| palette::label_style(Some(i)).fill.hex())
        .collect();
    let session = surgemark::session::load_session(&mcap).expect("session");
    let t0 = session.time_range().expect("range").0;
    let s = |t: i64| (t - t0) as f64 * 1e-9;
    let inside: Vec<&Segment> = manual
        .segments
        .iter()
        .filter(|g| s(g.end_ns) > 5.0 && s(g.start_ns) < 30.0)
        .collect();
    assert!(inside.len() >= 3 && inside.len() < manual.segments.len());
    let cy = ts
        .iter()
        .find(|t| t.2 == "surgemes · simulator")
        .map(|t| t.1)
        .expect("name");
    let got = ribbon_rects(&rects(&doc), cy, &fills);
    assert_eq!(got.len(), inside.len(), "{got:?}");
    let (x0, x1) = (layout::LEFT as f64, 1200.0 - layout::RIGHT as f64);
    for ((a, b, fill), seg) in got.iter().zip(&inside) {
        let i = jig.index_of(&seg.label).expect("jigsaws label");
        assert_eq!(
            *fill,
            palette::label_style(Some(i)).fill.hex(),
            "{}",
            seg.label
        );
        assert!(
            *a >= x0 - 0.5 && *b <= x1 + 0.5,
            "{a}–{b} outside {x0}–{x1}"
        );
    }
    assert!((got[0].0 - x0).abs() < 0.5, "{got:?}");
    assert!((got[got.len() - 1].1 - x1).abs() < 0.5, "{got:?}");
    // The labels written inside (those wide enough), and the time ticks within 5–30 s.
    for seg in &inside {
        if s(seg.end_ns).min(30.0) - s(seg.start_ns).max(5.0) > 2.0 {
            assert!(has(&seg.label) >= 1, "{} not written", seg.label);
        }
    }
    let bottom = ts
        .iter()
        .find(|t| t.2 == "time (s) from the session start")
        .map(|t| t.1)
        .expect("axis title");
    let ticks: Vec<f64> = ts
        .iter()
        .filter(|t| t.1 < bottom && t.1 > bottom - 30.0)
        .filter_map(|t| t.2.parse().ok())
        .collect();
    assert!(ticks.len() >= 5, "{ticks:?}");
    assert!(ticks.iter().all(|t| (5.0..=30.0).contains(t)), "{ticks:?}");
    // The 1 s lag of the automatic track shows as vermillion mismatches.
    let strip = rects(&doc)
        .into_iter()
        .filter(|r| r.4 == palette::DISAGREEMENT.hex() && (r.3 - layout::STRIP as f64).abs() < 0.5)
        .count();
    assert!(strip >= 3, "{strip} mismatch rectangles");

    // The whole session: every segment.
    let all = dir.path().join("all.svg");
    let o = plot(&[
        mcap.to_str().expect("utf8"),
        "--out",
        all.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&all).expect("svg");
    let doc = roxmltree::Document::parse(&text).expect("valid SVG");
    let cy = texts(&doc)
        .iter()
        .find(|t| t.2 == "surgemes · simulator")
        .map(|t| t.1)
        .expect("name");
    assert_eq!(
        ribbon_rects(&rects(&doc), cy, &fills).len(),
        manual.segments.len()
    );

    // --channels: one panel per field, a glob that matches nothing named with channels that exist.
    let ch = dir.path().join("ch.svg");
    let o = plot(&[
        mcap.to_str().expect("utf8"),
        "--out",
        ch.to_str().expect("utf8"),
        "--channels",
        "/PSM1/measured_cp/pose.position.*,/PSM2/measured_cp/pose.position.x",
        "--annotator",
        "simulator",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = std::fs::read_to_string(&ch).expect("svg");
    let doc = roxmltree::Document::parse(&text).expect("valid SVG");
    let ts = texts(&doc);
    assert!(ts.iter().any(|t| t.2 == "PSM1 position"), "{ts:?}");
    assert!(
        ts.iter().any(|t| t.2 == "/PSM2/measured_cp/pose.position"),
        "{ts:?}"
    );
    assert!(!ts.iter().any(|t| t.2 == "PSM1 linear velocity"));
}

#[test]
fn png_is_written_with_the_asked_size() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mcap, _) = session_with_auto(dir.path());
    let out = dir.path().join("fig.png");
    let o = plot(&[
        mcap.to_str().expect("utf8"),
        "--out",
        out.to_str().expect("utf8"),
        "--width",
        "900",
        "--height",
        "700",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&out).expect("png");
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(&bytes[12..16], b"IHDR");
    let w = u32::from_be_bytes(bytes[16..20].try_into().expect("4 bytes"));
    let h = u32::from_be_bytes(bytes[20..24].try_into().expect("4 bytes"));
    assert_eq!((w, h), (900, 700));
    let decoder = png::Decoder::new(std::io::Cursor::new(&bytes));
    let mut reader = decoder.read_info().expect("png header");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("png data");
    assert_eq!((info.width, info.height), (900, 700));
    // Not a blank page: the label colours are in it (G1 orange, an Okabe-Ito colour).
    let orange = palette::OKABE_ITO[0].rgb;
    let px = buf[..info.buffer_size()]
        .chunks(3)
        .filter(|p| (p[0], p[1], p[2]) == (orange.0, orange.1, orange.2))
        .count();
    assert!(px > 500, "{px} orange pixels");
}

#[test]
fn bad_arguments_are_refused_with_what_to_change() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (mcap, _) = session_with_auto(dir.path());
    let m = mcap.to_str().expect("utf8");
    let fig = dir.path().join("f.svg");
    let f = fig.to_str().expect("utf8");
    let cases: Vec<(Vec<&str>, &[&str])> = vec![
        (
            vec![m, "--out", f, "--from", "30", "--to", "5"],
            &["--from 30", "before --to 5"],
        ),
        (
            vec![m, "--out", f, "--to", "9999"],
            &["--to 9999", "past the session's end"],
        ),
        (
            vec![m, "--out", f, "--from=-1"],
            &["--from -1", "before the session's start"],
        ),
        (vec![m, "--out", "f.jpg"], &["f.jpg", "jpg", ".svg or .png"]),
        (
            vec![m, "--out", f, "--channels", "/PSM9/*"],
            &["\"/PSM9/*\"", "matches no channel", "/PSM1/"],
        ),
        (
            vec![m, "--out", f, "--channels", "[x"],
            &["[x", "not a valid glob"],
        ),
        (
            vec![m, "--out", f, "--annotator", "jdoe"],
            &["--annotator jdoe", "simulator"],
        ),
        (vec![m, "--out", f, "--width", "50"], &["50", "200"]),
        (vec!["missing.mcap", "--out", f], &["missing.mcap"]),
    ];
    for (args, wants) in cases {
        let o = plot(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
        for w in wants {
            assert!(err.contains(w), "{args:?}: {w:?} not in {err}");
        }
        assert!(!fig.exists(), "{args:?} wrote a figure");
    }
    // A model file of another kind.
    let model = dir.path().join("suturing-segmentation.json");
    std::fs::write(
        &model,
        r#"{"format":"surgemark-model","version":VERSION,"kind":"segmentation","model":{}}"#
            .replace(
                "VERSION",
                &surgemark::train::store::MODEL_FORMAT_VERSION.to_string(),
            ),
    )
    .expect("write");
    let o = plot(&[m, "--out", f, "--model", model.to_str().expect("utf8")]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("suturing-segmentation.json") && err.contains("surgeme_gmr"),
        "{err}"
    );
    // A broken annotation beside the session names its file and place.
    std::fs::write(
        dir.path().join("suturing_E1_001.jdoe.annotation.json"),
        "{\"format\": \"surgemark-annotation\",\n \"version\": 1, oops}",
    )
    .expect("write");
    let o = plot(&[m, "--out", f]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("suturing_E1_001.jdoe.annotation.json:2:"),
        "{err}"
    );
}

/// `evaluate --plot`: per evaluation session a ribbon figure (manual, each method with its mismatches), per
/// method a confusion matrix with G labels and rows that sum to 100 %.
#[test]
fn evaluate_writes_ribbons_and_confusion_matrices() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ds = dir.path().join("ds");
    Command::cargo_bin("surgemark")
        .expect("binary")
        .args(["simulate", "--protocol", "sample", "--seed", "2", "--out"])
        .arg(&ds)
        .assert()
        .success();
    let figs = dir.path().join("figs");
    let o = Command::cargo_bin("surgemark")
        .expect("binary")
        .args([
            "evaluate",
            "--task",
            "suturing",
            "--segmenters",
            "quick",
            "--plot",
        ])
        .arg(&figs)
        .arg(&ds)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut names: Vec<String> = std::fs::read_dir(&figs)
        .expect("figures")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let ribbons: Vec<&String> = names
        .iter()
        .filter(|n| n.ends_with("-ribbons.svg"))
        .collect();
    // The sample split evaluates the intermediate and the novice trial.
    assert_eq!(ribbons.len(), 2, "{names:?}");
    assert!(
        names.contains(&"suturing-grammar_hmm-confusion.svg".to_string()),
        "{names:?}"
    );
    assert!(
        names.contains(&"suturing-dtw-gmr-transfer-confusion.svg".to_string()),
        "{names:?}"
    );

    let text = std::fs::read_to_string(figs.join(ribbons[0])).expect("svg");
    let doc = roxmltree::Document::parse(&text).expect("valid SVG");
    let ts = texts(&doc);
    for row in ["manual", "grammar_hmm", "dtw-gmr-transfer"] {
        assert_eq!(ts.iter().filter(|t| t.2 == row).count(), 1, "{row}: {ts:?}");
    }
    assert_eq!(ts.iter().filter(|t| t.2 == "≠ manual").count(), 2);
    assert!(
        ts.iter().any(|t| t.2.starts_with('G')),
        "labels inside segments"
    );

    let text =
        std::fs::read_to_string(figs.join("suturing-grammar_hmm-confusion.svg")).expect("svg");
    let doc = roxmltree::Document::parse(&text).expect("valid SVG");
    let ts = texts(&doc);
    assert!(ts.iter().any(|t| t.2 == "G1"), "{ts:?}");
    // Percentages per row (same y) sum to about 100 (each rounded).
    let mut rows: std::collections::BTreeMap<i64, f64> = Default::default();
    let mut n_cells = 0;
    for t in &ts {
        if let Some(p) = t.2.strip_suffix('%').and_then(|p| p.parse::<f64>().ok()) {
            *rows.entry(t.1.round() as i64).or_default() += p;
            n_cells += 1;
        }
    }
    assert!(n_cells >= 5 && !rows.is_empty(), "{ts:?}");
    for (y, sum) in rows {
        assert!((sum - 100.0).abs() <= 6.0, "row at {y}: {sum}");
    }
}

/// The GMR band from a model `surgemark train` wrote: on the simulated sample set, train the suturing models,
/// then plot a suturing session with `--model`: the band's legend entry and its ±1σ / ±2σ fills are drawn (and
/// are not without the model).
#[test]
fn a_trained_gmr_model_draws_its_band() {
    let dir = tempfile::tempdir().expect("tempdir");
    let ds = dir.path().join("ds");
    Command::cargo_bin("surgemark")
        .expect("binary")
        .args(["simulate", "--protocol", "sample", "--seed", "2", "--out"])
        .arg(&ds)
        .assert()
        .success();
    Command::cargo_bin("surgemark")
        .expect("binary")
        .args(["train", "--task", "suturing", "--segmenter", "quick"])
        .arg(&ds)
        .assert()
        .success();
    let model = ds.join(".surgemark/models/suturing-surgeme_gmr.json");
    assert!(model.exists(), "train wrote {}", model.display());
    let session = std::fs::read_dir(ds.join("suturing"))
        .expect("suturing sessions")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .min()
        .expect("a suturing session");
    let draw = |with_model: bool| {
        let out = dir.path().join(format!("p{with_model}.svg"));
        let mut args: Vec<String> = vec![
            session.display().to_string(),
            "--out".into(),
            out.display().to_string(),
        ];
        if with_model {
            args.extend(["--model".into(), model.display().to_string()]);
        }
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = plot(&refs);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        (
            std::fs::read_to_string(&out).expect("svg").to_uppercase(),
            String::from_utf8_lossy(&o.stderr).into_owned(),
        )
    };
    let (with, err) = draw(true);
    assert!(!err.contains("no GMR band"), "{err}");
    assert!(with.contains("GMR MEAN"), "the band's legend entry");
    assert!(
        with.contains("#C4C4C4") && with.contains("#E6E6E6"),
        "the ±1σ and ±2σ fills"
    );
    let (without, _) = draw(false);
    assert!(!without.contains("GMR MEAN") && !without.contains("#C4C4C4"));
}
