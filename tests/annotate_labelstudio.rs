//! Label Studio: import of exports written by an independent writer (`scripts/fixtures/make_labelstudio_fixtures.py`),
//! the labelling config and task CSVs of `export labelstudio`, export → import round trips, the errors (malformed
//! JSON, overlap, time outside the session, ...) with file and place, unknown labels as warnings, and the
//! `import labelstudio` command: no overwrite without `--force`, a backup with it, nothing written when a task is
//! refused.

use assert_cmd::Command;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use surgemark::annotate::labelstudio::{self as ls, Clock, LsError, TaskOptions};
use surgemark::annotate::store::{self, LoadCheck};
use surgemark::annotate::vocab::Vocabularies;
use surgemark::annotate::{Annotation, Segment, Track, TrackKind};
use surgemark::session::mcap::write::{WriteOptions, write_session};
use surgemark::session::{Channel, Session, Stream};

use crate::exchange_support;
use exchange_support::{MS, SESSION_END_MS, T0, bin, ms, seg, session_in, value};

fn fx(name: &str) -> PathBuf {
    exchange_support::fixture("labelstudio", name)
}

fn clock() -> Clock {
    Clock {
        origin_ns: T0,
        end_ns: T0 + SESSION_END_MS * MS,
    }
}

/// Import the only task of a fixture onto the test session's clock.
fn import_fixture(name: &str) -> Result<(Vec<Track>, Vec<String>), LsError> {
    let v = Vocabularies::builtin();
    let p = fx(name);
    let tasks = ls::read(&p)?;
    assert_eq!(tasks.len(), 1);
    let mut warnings = tasks[0].warnings.clone();
    let tracks = ls::tracks_of(&tasks[0], &p, clock(), Some(&v), &mut warnings)?;
    Ok((tracks, warnings))
}

fn err_text(e: &LsError, path: &Path) -> String {
    e.to_string().replace(&path.display().to_string(), "FILE")
}

#[test]
fn valid_fixture_imports_controls_as_tracks() {
    let tasks = ls::read(&fx("valid.json")).unwrap();
    assert_eq!(
        (
            tasks[0].index,
            tasks[0].id,
            tasks[0].session_id.as_str(),
            tasks[0].session_hash.as_deref()
        ),
        (1, Some(41), "trial", None)
    );
    let (tracks, warnings) = import_fixture("valid.json").unwrap();
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!(tracks.len(), 3);
    let s = &tracks[0];
    assert_eq!(
        (s.name.as_str(), s.kind, s.vocabulary.as_str(), s.read_only),
        ("surgemes", TrackKind::Surgeme, "jigsaws", false)
    );
    // Sorted by time although the annotator drew G2 before G8.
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
    let f = &tracks[1];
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
    let n = &tracks[2];
    assert_eq!(
        (n.name.as_str(), n.kind, n.vocabulary.as_str(), n.read_only),
        ("notes", TrackKind::Free, "", false)
    );
    assert_eq!(n.segments, vec![seg(3000, 3500, "needle slipped")]);
}

#[test]
fn overlap_fixture_is_refused_with_both_regions_and_times() {
    let p = fx("overlap.json");
    let e = import_fixture("overlap.json").unwrap_err();
    assert!(matches!(e, LsError::Overlap { .. }), "{e:?}");
    assert_eq!(
        err_text(&e, &p),
        "FILE: task 1 (id 42, session trial), annotation 1 (id 1042), result 1 (id \"Ov1aaaaaaa\"): \"surgemes\" \
         region \"G1\" [0 s, 2 s) overlaps task 1 (id 42, session trial), annotation 1 (id 1042), result 2 (id \
         \"Ov2bbbbbbb\"): \"surgemes\" region \"G2\" [1.5 s, 3 s) (regions of one control must not overlap; fix one \
         of them in Label Studio)"
    );
}

#[test]
fn unknown_label_fixture_imports_with_a_warning_naming_place_time_and_label() {
    let p = fx("unknown_label.json");
    let (tracks, warnings) = import_fixture("unknown_label.json").unwrap();
    assert_eq!(
        tracks[0].segments,
        vec![seg(0, 1000, "G1"), seg(1000, 2000, "G99")]
    );
    assert!(tracks[1].segments.is_empty());
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert_eq!(
        warnings[0].replace(&p.display().to_string(), "FILE"),
        "FILE: task 1 (id 43, session trial), annotation 1 (id 1043), result 2 (id \"Un2bbbbbbb\"): \"surgemes\" \
         region \"G99\" [1 s, 2 s): label \"G99\" is not in vocabulary \"jigsaws\" (imported as it is)"
    );
}

#[test]
fn beyond_session_fixture_is_refused_naming_the_time() {
    let p = fx("beyond_session.json");
    let e = import_fixture("beyond_session.json").unwrap_err();
    assert!(matches!(e, LsError::OutsideSession { .. }), "{e:?}");
    assert_eq!(
        err_text(&e, &p),
        "FILE: task 1 (id 44, session trial), annotation 1 (id 1044), result 2 (id \"Be2bbbbbbb\"): \"surgemes\" \
         region \"G2\" [19 s, 25 s) lies outside the session, which runs from 0 s to 20.010 s (0 = the session's \
         first timestamp); the task belongs to another recording or its times are shifted"
    );
    // The same file fits a session that is long enough.
    let v = Vocabularies::builtin();
    let tasks = ls::read(&p).unwrap();
    let long = Clock {
        origin_ns: T0,
        end_ns: T0 + 25_000 * MS,
    };
    let t = ls::tracks_of(&tasks[0], &p, long, Some(&v), &mut Vec::new()).unwrap();
    assert_eq!(
        t[0].segments,
        vec![seg(0, 1000, "G1"), seg(19_000, 25_000, "G2")]
    );
}

#[test]
fn malformed_json_names_file_line_and_column() {
    let p = fx("malformed.json");
    let e = ls::read(&p).unwrap_err();
    match &e {
        LsError::Json { line, column, .. } => assert_eq!((*line, *column), (19, 13), "{e}"),
        other => panic!("{other:?}"),
    }
    assert!(
        err_text(&e, &p)
            .starts_with("FILE:19:13: not valid JSON: expected `,` or `}` at line 19 column 13"),
        "{e}"
    );
}

fn parse_err(text: &str) -> String {
    let p = Path::new("x.json");
    let v = Vocabularies::builtin();
    match ls::parse(text, p) {
        Err(e) => e.to_string(),
        Ok(tasks) => {
            let mut w = Vec::new();
            match ls::tracks_of(&tasks[0], p, clock(), Some(&v), &mut w) {
                Err(e) => e.to_string(),
                Ok(t) => panic!("accepted: {t:?}"),
            }
        }
    }
}

fn task_with(result: &str) -> String {
    format!(
        r#"[{{"id": 5, "data": {{"session_id": "trial"}}, "annotations": [{{"id": 9, "result": [{result}]}}]}}]"#
    )
}

#[test]
fn structural_errors_name_the_place() {
    assert_eq!(
        parse_err(r#"{"tasks": []}"#),
        "x.json: the document: is an object, not a list of tasks (export the project from Label Studio as JSON)"
    );
    assert_eq!(
        parse_err(r#"[{"id": 3, "data": {"csv": "a.csv"}}]"#),
        "x.json: task 1 (id 3): has no data.session_id (the session the task was exported from); tasks made by \
         `surgemark export labelstudio` carry it"
    );
    let r = |v: &str| {
        format!(
            r#"{{"id": "r1", "type": "timeserieslabels", "from_name": "surgemes", "to_name": "ts", "value": {v}}}"#
        )
    };
    assert_eq!(
        parse_err(&task_with(&r(
            r#"{"start": 1, "end": 1, "instant": true, "timeserieslabels": ["G1"]}"#
        ))),
        "x.json: task 1 (id 5, session trial), annotation 1 (id 9), result 1 (id \"r1\"): \"surgemes\": an instant \
         (point) region; surgemark segments are intervals: drag it into a region in Label Studio"
    );
    assert_eq!(
        parse_err(&task_with(&r(
            r#"{"start": "1.0", "end": 2, "timeserieslabels": ["G1"]}"#
        ))),
        "x.json: task 1 (id 5, session trial), annotation 1 (id 9), result 1 (id \"r1\"): \"surgemes\": value.start \
         is a string \"1.0\", not a number of seconds (the task's time column is seconds from the session's first \
         timestamp)"
    );
    assert_eq!(
        parse_err(&task_with(&r(
            r#"{"start": 1, "end": 2, "timeserieslabels": ["G1", "G2"]}"#
        ))),
        "x.json: task 1 (id 5, session trial), annotation 1 (id 9), result 1 (id \"r1\"): \"surgemes\" region [1 s, \
         2 s) has 2 labels (G1, G2); a surgemark segment has one"
    );
    assert_eq!(
        parse_err(&task_with(&r(
            r#"{"start": 3, "end": 2, "timeserieslabels": ["G1"]}"#
        ))),
        "x.json: task 1 (id 5, session trial), annotation 1 (id 9), result 1 (id \"r1\"): \"surgemes\" region \"G1\" \
         [3 s, 2 s) does not end after it starts"
    );
    assert_eq!(
        parse_err(&task_with(&r(
            r#"{"start": -0.5, "end": 2, "timeserieslabels": ["G1"]}"#
        ))),
        "x.json: task 1 (id 5, session trial), annotation 1 (id 9), result 1 (id \"r1\"): \"surgemes\" region \"G1\" \
         [-0.5 s, 2 s) lies outside the session, which runs from 0 s to 20.010 s (0 = the session's first \
         timestamp); the task belongs to another recording or its times are shifted"
    );
}

#[test]
fn cancelled_annotations_other_results_and_foreign_predictions_are_warnings() {
    let text = r#"[{"id": 5, "data": {"session_id": "trial"},
      "annotations": [
        {"id": 1, "result": [{"id": "a", "type": "timeserieslabels", "from_name": "surgemes", "to_name": "ts",
                              "value": {"start": 0, "end": 1, "instant": false, "timeserieslabels": ["G1"]}}]},
        {"id": 2, "was_cancelled": true, "result": []},
        {"id": 3, "result": [
           {"id": "b", "type": "timeserieslabels", "from_name": "surgemes", "to_name": "ts",
            "value": {"start": 0.25, "end": 1.75, "instant": false, "timeserieslabels": ["G2"]}},
           {"id": "c", "type": "choices", "from_name": "quality", "to_name": "ts", "value": {"choices": ["good"]}}]}],
      "predictions": [{"id": 7, "model_version": "other-model", "result": []}]}]"#;
    let p = Path::new("x.json");
    let tasks = ls::parse(text, p).unwrap();
    let mut w = tasks[0].warnings.clone();
    let tracks = ls::tracks_of(&tasks[0], p, clock(), None, &mut w).unwrap();
    // The last annotation that was not cancelled.
    assert_eq!(tracks[0].segments, vec![seg(250, 1750, "G2")]);
    assert_eq!(tracks.len(), 2);
    assert_eq!(
        w,
        vec![
            "x.json: task 1 (id 5, session trial), annotation 2 (id 2) was cancelled (skipped) in Label Studio; not \
             imported",
            "x.json: task 1 (id 5, session trial) has 2 annotations; imported the last, annotation 3 (id 3), not \
             annotation 1 (id 1)",
            "x.json: task 1 (id 5, session trial), prediction 1 (model version \"other-model\") is not one of \
             surgemark's automatic tracks; ignored (accept its regions into an annotation in Label Studio to import \
             them)",
            "x.json: task 1 (id 5, session trial), annotation 3 (id 3), result 2 (id \"c\"): a result of type \
             \"choices\", not \"timeserieslabels\" regions; skipped",
        ]
    );
}

/// Every kind of track surgemark has, with times that are not on whole milliseconds.
fn rich_annotation(hash: &str) -> Annotation {
    let mut a = Annotation::new("trial", hash, "jdoe");
    a.tracks = store::default_tracks();
    a.tracks[0].segments = vec![
        Segment::new(T0, T0 + 1_500_000_001, "G1"),
        Segment::new(T0 + 1_500_000_001, ms(4000), "G5"),
        seg(4200, 9000, "G2"),
    ];
    a.tracks[1].segments = vec![seg(0, 2000, "idle"), seg(2000, 5000, "interaction")];
    let mut psm2 = Track::new("force_states PSM2", TrackKind::ForceState, "force_states");
    psm2.segments = vec![Segment::new(ms(10), ms(10) + 333_333, "free_motion")];
    a.tracks.push(psm2);
    let mut notes = Track::new("notes & <remarks>", TrackKind::Free, "");
    notes.segments = vec![seg(3000, 3500, "needle \"slipped\" <again> & ünïcode")];
    a.tracks.push(notes);
    let mut phases = Track::new("phases", TrackKind::Free, "my_phases");
    phases.segments = vec![seg(0, 5000, "prep"), seg(5000, SESSION_END_MS, "closure")];
    a.tracks.push(phases);
    let mut auto = Track::new("surgemes (auto)", TrackKind::Surgeme, "jigsaws");
    auto.read_only = true;
    auto.segments = vec![seg(0, 1400, "G1"), seg(1400, 20_000, "G5")];
    a.tracks.push(auto);
    a.tracks.push(Track::new("empty", TrackKind::Free, ""));
    a
}

#[test]
fn task_then_import_gives_identical_tracks_to_the_nanosecond() {
    let a = rich_annotation("");
    let task = ls::to_task(
        &a.tracks,
        &TaskOptions {
            origin_ns: T0,
            session_id: "trial",
            session_hash: "abc",
            annotator: "jdoe",
            csv: "trial.csv",
        },
    );
    assert_eq!(task["data"]["csv"], "trial.csv");
    assert_eq!(task["data"]["session_id"], "trial");
    assert_eq!(task["data"]["time_origin_ns"], "1700000000000000000");
    let r = &task["annotations"][0]["result"];
    assert_eq!(
        r[0],
        serde_json::json!({
            "id": "t0s0", "from_name": "surgemes", "to_name": "ts", "type": "timeserieslabels",
            "origin": "manual",
            "value": {"start": 0.0, "end": 1.500000001, "instant": false, "timeserieslabels": ["G1"]}
        })
    );
    // Manual regions: 3 + 2 + 1 + 1 + 2; the automatic track is a prediction.
    assert_eq!(r.as_array().unwrap().len(), 9);
    let p = &task["predictions"];
    assert_eq!(p.as_array().unwrap().len(), 1);
    assert_eq!(p[0]["model_version"], "surgemark:surgemes (auto)");
    assert_eq!(p[0]["result"][1]["from_name"], "surgemes");
    assert_eq!(p[0]["result"][1]["value"]["end"], 20.0);

    let text = serde_json::to_string_pretty(&Value::Array(vec![task])).unwrap();
    let path = Path::new("rt.json");
    let tasks = ls::parse(&text, path).unwrap();
    let mut w = Vec::new();
    let got = ls::tracks_of(
        &tasks[0],
        path,
        clock(),
        Some(&Vocabularies::builtin()),
        &mut w,
    )
    .unwrap();
    assert_eq!(got, a.tracks);
    assert!(w.is_empty(), "{w:?}");
}

#[test]
fn config_lists_the_vocabularies_and_channels() {
    let v = Vocabularies::builtin();
    let a = rich_annotation("");
    let controls = ls::controls_for(&a.tracks, &v);
    let names: Vec<&str> = controls.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "surgemes",
            "force_states",
            "force_states PSM2",
            "notes & <remarks>",
            "phases"
        ]
    );
    let x = ls::config_xml(
        &[
            ls::ConfigChannel {
                column: "/PSM1/measured_cv/twist.linear.x".into(),
                units: Some("m/s".into()),
                display_format: ",.3f".into(),
            },
            ls::ConfigChannel {
                column: "/PSM1/jaw/measured_js/position[0]".into(),
                units: None,
                display_format: String::new(),
            },
        ],
        &controls,
    );
    let doc = roxmltree::Document::parse(&x).unwrap();
    let ts = doc
        .descendants()
        .find(|n| n.has_tag_name("TimeSeries"))
        .unwrap();
    assert_eq!(
        [
            ts.attribute("name"),
            ts.attribute("valueType"),
            ts.attribute("value"),
            ts.attribute("timeColumn")
        ],
        [Some("ts"), Some("url"), Some("$csv"), Some("time")]
    );
    let chans: Vec<(&str, Option<&str>)> = ts
        .children()
        .filter(|n| n.has_tag_name("Channel"))
        .map(|n| (n.attribute("column").unwrap(), n.attribute("units")))
        .collect();
    assert_eq!(
        chans,
        [
            ("/PSM1/measured_cv/twist.linear.x", Some("m/s")),
            ("/PSM1/jaw/measured_js/position[0]", None)
        ]
    );
    let labels = |control: &str| -> Vec<String> {
        let c = doc
            .descendants()
            .find(|n| n.has_tag_name("TimeSeriesLabels") && n.attribute("name") == Some(control))
            .unwrap_or_else(|| panic!("no control {control}"));
        assert_eq!(c.attribute("toName"), Some("ts"));
        c.children()
            .filter(|n| n.has_tag_name("Label"))
            .map(|n| n.attribute("value").unwrap().to_string())
            .collect()
    };
    let jigsaws: Vec<String> = (1..=15).map(|i| format!("G{i}")).collect();
    assert_eq!(labels("surgemes"), jigsaws);
    assert_eq!(
        labels("force_states"),
        ["idle", "interaction", "free_motion", "thread_traction"]
    );
    assert_eq!(
        labels("notes & <remarks>"),
        ["needle \"slipped\" <again> & ünïcode"]
    );
    assert_eq!(labels("phases"), ["prep", "closure"]);
    let g2 = doc
        .descendants()
        .find(|n| n.has_tag_name("Label") && n.attribute("value") == Some("G2"))
        .unwrap();
    assert_eq!(g2.attribute("hint"), Some("Positioning needle"));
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

fn load_tracks(p: &Path) -> Vec<Track> {
    store::load(
        p,
        &LoadCheck {
            session_hash: None,
            vocabularies: None,
        },
    )
    .unwrap()
    .annotation
    .tracks
}

/// A dataset folder with two sessions, `trial` annotated (rich annotation by `jdoe`), `other` not.
fn dataset() -> (tempfile::TempDir, PathBuf, Annotation) {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    std::fs::create_dir_all(data.join("sub")).unwrap();
    let (session, s) = session_in(&data, "trial");
    session_in(&data.join("sub"), "other");
    let a = rich_annotation(&s.meta.content_hash);
    store::save(&store::annotation_path(&session, "jdoe"), &a, 1, 0, 0).unwrap();
    (dir, data, a)
}

#[test]
fn cli_export_writes_tasks_config_and_csvs() {
    let (dir, data, _) = dataset();
    let out = dir.path().join("ls");
    let msg = run_ok(
        bin()
            .args(["export", "labelstudio"])
            .arg(&data)
            .arg("--out")
            .arg(&out)
            .args(["--channels", "/PSM1/measured_cv/twist.linear.[xz]"])
            .args(["--csv-url", "/data/local-files/?d=ls/"]),
    );
    assert!(
        msg.starts_with("wrote 2 task(s) (1 with an annotation)"),
        "{msg}"
    );
    let tasks: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("tasks.json")).unwrap()).unwrap();
    let tasks = tasks.as_array().unwrap();
    assert_eq!(tasks.len(), 2);
    // Sorted by path: data/sub/other.mcap before data/trial.mcap.
    assert_eq!(tasks[0]["data"]["session_id"], "other");
    assert!(tasks[0].get("annotations").is_none());
    assert_eq!(tasks[1]["data"]["session_id"], "trial");
    assert_eq!(tasks[1]["data"]["csv"], "/data/local-files/?d=ls/trial.csv");
    assert_eq!(tasks[1]["data"]["annotator"], "jdoe");
    assert_eq!(
        tasks[1]["annotations"][0]["result"][2]["value"],
        serde_json::json!({"start": 4.2, "end": 9.0, "instant": false, "timeserieslabels": ["G2"]})
    );

    let csv = std::fs::read_to_string(out.join("trial.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 2002);
    assert_eq!(
        lines[0],
        "time,/PSM1/measured_cv/twist.linear.x,/PSM1/measured_cv/twist.linear.z"
    );
    assert_eq!(
        lines[1],
        format!("0.000000000,{},{}", value(0, 0), value(0, 2))
    );
    assert_eq!(
        lines[2],
        format!("0.010000000,{},{}", value(1, 0), value(1, 2))
    );
    assert!(
        lines[2].starts_with("0.010000000,0.009999833334166664,"),
        "{}",
        lines[2]
    );
    assert_eq!(
        lines[2001],
        format!("20.000000000,{},{}", value(2000, 0), value(2000, 2))
    );

    let config = std::fs::read_to_string(out.join("config.xml")).unwrap();
    assert!(
        config.contains(r#"<Channel column="/PSM1/measured_cv/twist.linear.x""#),
        "{config}"
    );
    assert!(!config.contains("twist.linear.y"), "{config}");
    assert!(config.contains(r#"<TimeSeriesLabels name="surgemes" toName="ts">"#));
    assert!(config.contains(r#"<Label value="G15""#));
    assert!(config.contains(r#"<TimeSeriesLabels name="phases" toName="ts">"#));

    // A glob that matches nothing is an error naming the session.
    let e = run_err(
        bin()
            .args(["export", "labelstudio"])
            .arg(data.join("trial.mcap"))
            .arg("--out")
            .arg(&out)
            .args(["--channels", "/nothing/*"]),
    );
    assert!(
        e.contains("trial.mcap") && e.contains("no channel matches"),
        "{e}"
    );
}

#[test]
fn cli_export_then_import_round_trips_and_never_overwrites_without_force() {
    let (dir, data, a) = dataset();
    let out = dir.path().join("ls");
    run_ok(
        bin()
            .args(["export", "labelstudio"])
            .arg(&data)
            .arg("--out")
            .arg(&out),
    );
    let tasks = out.join("tasks.json");
    let import = |annotator: &str, force: bool| {
        let mut c = bin();
        c.args(["import", "labelstudio"])
            .arg(&tasks)
            .arg("--dataset")
            .arg(&data)
            .args(["--annotator", annotator]);
        if force {
            c.arg("--force");
        }
        c
    };
    let report = run_ok(&mut import("back", false));
    assert!(
        report.starts_with("imported 1 task(s), 11 segment(s) from"),
        "{report}"
    );
    let back = store::annotation_path(&data.join("trial.mcap"), "back");
    assert_eq!(load_tracks(&back), a.tracks);
    // The unannotated session got no file.
    assert!(store::find_annotations(&data.join("sub/other.mcap")).is_empty());

    // Again without --force: refused, file unchanged.
    let before = std::fs::read(&back).unwrap();
    let e = run_err(&mut import("back", false));
    assert!(e.contains("already exist") && e.contains("--force"), "{e}");
    assert!(e.contains("trial.back.annotation.json"), "{e}");
    assert_eq!(std::fs::read(&back).unwrap(), before);
    assert!(!back.parent().unwrap().join(".backups").exists());

    // With --force over an edited export: replaced, old version kept as a backup.
    let mut doc: Value = serde_json::from_str(&std::fs::read_to_string(&tasks).unwrap()).unwrap();
    let t = &mut doc[1];
    t["annotations"][0]["result"] = serde_json::json!([{
        "id": "n1", "type": "timeserieslabels", "from_name": "surgemes", "to_name": "ts", "origin": "manual",
        "value": {"start": 2.5, "end": 3.25, "instant": false, "timeserieslabels": ["G4"]}
    }]);
    t["predictions"] = serde_json::json!([]);
    t["data"]["tracks"] = Value::Null;
    let small = dir.path().join("small.json");
    std::fs::write(&small, serde_json::to_string(&doc).unwrap()).unwrap();
    let mut c = bin();
    c.args(["import", "labelstudio"])
        .arg(&small)
        .arg("--dataset")
        .arg(&data)
        .args(["--annotator", "back", "--force"]);
    let report = run_ok(&mut c);
    assert!(
        report.contains("the replaced annotation is kept as"),
        "{report}"
    );
    let got = load_tracks(&back);
    assert_eq!(got.len(), 2);
    assert_eq!(got[0].segments, vec![seg(2500, 3250, "G4")]);
    assert!(got[1].segments.is_empty());
    let backups = store::backups(&back);
    assert_eq!(backups.len(), 1, "{backups:?}");
    assert_eq!(load_tracks(&backups[0].1), a.tracks);
}

#[test]
fn cli_refusals_write_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let (session, _) = session_in(dir.path(), "trial");
    for (name, needle) in [
        ("overlap.json", "overlaps"),
        ("beyond_session.json", "lies outside the session"),
        ("malformed.json", ":19:13: not valid JSON"),
    ] {
        let e = run_err(
            bin()
                .args(["import", "labelstudio"])
                .arg(fx(name))
                .arg("--dataset")
                .arg(dir.path())
                .args(["--annotator", "refused"]),
        );
        assert!(e.contains(&fx(name).display().to_string()), "{e}");
        assert!(e.contains(needle), "{name}: {e}");
        assert!(store::find_annotations(&session).is_empty(), "{name}");
    }
    // A task of a session the dataset does not have.
    let mut doc: Value =
        serde_json::from_str(&std::fs::read_to_string(fx("valid.json")).unwrap()).unwrap();
    doc[0]["data"]["session_id"] = "nope".into();
    let p = dir.path().join("nope.json");
    std::fs::write(&p, doc.to_string()).unwrap();
    let e = run_err(
        bin()
            .args(["import", "labelstudio"])
            .arg(&p)
            .arg("--dataset")
            .arg(dir.path()),
    );
    assert!(
        e.contains("task 1 (id 41, session nope): no session nope.mcap under"),
        "{e}"
    );

    // The valid fixture imports, with the unknown-label one as a warning.
    let out = bin()
        .args(["import", "labelstudio"])
        .arg(fx("unknown_label.json"))
        .arg("--dataset")
        .arg(&session)
        .args(["--annotator", "ok"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("warning: ") && stderr.contains("\"G99\" is not in vocabulary"),
        "{stderr}"
    );
    let t = load_tracks(&store::annotation_path(&session, "ok"));
    assert_eq!(
        t[0].segments,
        vec![seg(0, 1000, "G1"), seg(1000, 2000, "G99")]
    );
}

#[test]
fn no_input_panics_truncated_or_corrupted_exports_are_errors_or_imports() {
    let text = std::fs::read_to_string(fx("valid.json")).unwrap();
    let p = Path::new("t.json");
    let v = Vocabularies::builtin();
    let mut errors = 0;
    let mut cuts: Vec<usize> = (0..text.len()).step_by(7).collect();
    cuts.push(text.len());
    for cut in cuts {
        let Some(t) = text.get(..cut) else { continue };
        match ls::parse(t, p) {
            Err(e) => {
                errors += 1;
                assert!(e.to_string().starts_with("t.json"), "{e}");
            }
            Ok(tasks) => {
                for task in &tasks {
                    let _ = ls::tracks_of(task, p, clock(), Some(&v), &mut Vec::new());
                }
            }
        }
    }
    assert!(errors > 100, "{errors}");
    // Values of the wrong types anywhere.
    for bad in [
        "null",
        "3",
        "[1]",
        "[{\"data\": 1}]",
        "[{\"data\": {\"session_id\": 7}}]",
        "[{\"data\": {\"session_id\": \"s\", \"tracks\": 3}}]",
        "[{\"data\": {\"session_id\": \"s\"}, \"annotations\": {}}]",
        "[{\"data\": {\"session_id\": \"s\"}, \"annotations\": [{\"result\": [1]}]}]",
        "[{\"data\": {\"session_id\": \"s\"}, \"annotations\": [{\"result\": [{\"type\": \"timeserieslabels\"}]}]}]",
        "[{\"data\": {\"session_id\": \"s\"}, \"annotations\": [{\"result\": [{\"type\": \"timeserieslabels\", \"from_name\": \"x\", \"value\": {\"start\": 1e308, \"end\": 1.7e308, \"timeserieslabels\": [\"a\"]}}]}]}]",
    ] {
        let r = ls::parse(bad, p)
            .and_then(|tasks| ls::tracks_of(&tasks[0], p, clock(), Some(&v), &mut Vec::new()));
        assert!(r.is_err(), "{bad}");
    }
}

#[test]
fn regions_may_end_up_to_a_millisecond_after_the_session_end() {
    let p = Path::new("x.json");
    let r = |end: &str| {
        task_with(&format!(
            r#"{{"id": "r1", "type": "timeserieslabels", "from_name": "force_states", "to_name": "ts",
               "value": {{"start": 19.5, "end": {end}, "instant": false, "timeserieslabels": ["idle"]}}}}"#
        ))
    };
    // Seconds as Label Studio stores them come back at the nearest ns (8.2 · 10⁹ is 8199999999.999999 in f64).
    let tasks = ls::parse(&r("20.0").replace("19.5", "8.2"), p).unwrap();
    let t = ls::tracks_of(&tasks[0], p, clock(), None, &mut Vec::new()).unwrap();
    assert_eq!(t[1].segments, vec![seg(8_200, 20_000, "idle")]);
    // 0.9 ms beyond the end (last timestamp + one sample interval): kept as it is.
    let tasks = ls::parse(&r("20.0109"), p).unwrap();
    let t = ls::tracks_of(&tasks[0], p, clock(), None, &mut Vec::new()).unwrap();
    assert_eq!(
        t[1].segments,
        vec![Segment::new(ms(19_500), ms(20_010) + 900_000, "idle")]
    );
    // 1.1 ms beyond: refused, with the session's end to the ns.
    let odd = Clock {
        origin_ns: T0,
        end_ns: T0 + 20_009_876_543,
    };
    let tasks = ls::parse(&r("20.011"), p).unwrap();
    let e = ls::tracks_of(&tasks[0], p, odd, None, &mut Vec::new()).unwrap_err();
    assert!(
        e.to_string().contains(
            "[19.5 s, 20.011 s) lies outside the session, which runs from 0 s to 20.009876543 s"
        ),
        "{e}"
    );
}

#[test]
fn cli_export_of_several_time_bases_needs_channels_or_rate() {
    let dir = tempfile::tempdir().unwrap();
    let mut fast = Stream::new("/PSM1/measured_cv", "");
    fast.timestamps = (0..101).map(|i| T0 + i * 10 * MS).collect();
    fast.channels = vec![Channel {
        name: "twist.linear.x".into(),
        values: (0..101).map(|i| i as f64).collect(),
    }];
    let mut slow = Stream::new("/PSM1/jaw/measured_js", "");
    slow.timestamps = (0..11).map(|i| T0 + i * 100 * MS).collect();
    slow.channels = vec![Channel {
        name: "position[0]".into(),
        values: (0..11).map(|i| 10.0 * i as f64).collect(),
    }];
    let mut s = Session::default();
    s.streams.push(fast);
    s.streams.push(slow);
    let path = dir.path().join("two.mcap");
    write_session(&s, &path, WriteOptions::default()).unwrap();
    let out = dir.path().join("ls");
    let e = run_err(
        bin()
            .args(["export", "labelstudio"])
            .arg(&path)
            .arg("--out")
            .arg(&out),
    );
    assert!(
        e.contains("two.mcap: the chosen channels have 2 different time bases (first streams: /PSM1/measured_cv, \
                    /PSM1/jaw/measured_js)"),
        "{e}"
    );
    assert!(!out.join("tasks.json").exists());
    // One time base chosen by glob: the 10 Hz stream alone.
    run_ok(
        bin()
            .args(["export", "labelstudio"])
            .arg(&path)
            .arg("--out")
            .arg(&out)
            .args(["--channels", "/PSM1/jaw/*"]),
    );
    let csv = std::fs::read_to_string(out.join("two.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 12);
    assert_eq!(
        lines[..3],
        [
            "time,/PSM1/jaw/measured_js/position[0]",
            "0.000000000,0",
            "0.100000000,10"
        ]
    );
    // Resampled at 20 Hz onto one time base (linear interpolation).
    run_ok(
        bin()
            .args(["export", "labelstudio"])
            .arg(&path)
            .arg("--out")
            .arg(&out)
            .args(["--rate", "20"]),
    );
    let csv = std::fs::read_to_string(out.join("two.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(
        lines[..3],
        [
            "time,/PSM1/measured_cv/twist.linear.x,/PSM1/jaw/measured_js/position[0]",
            "0.000000000,0,0",
            "0.050000000,5,5"
        ]
    );
    let config = std::fs::read_to_string(out.join("config.xml")).unwrap();
    assert!(
        config.contains(r#"<Channel column="/PSM1/jaw/measured_js/position[0]""#),
        "{config}"
    );
}

#[test]
fn import_into_an_annotation_open_in_an_editor_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let (session, _) = session_in(dir.path(), "trial");
    let (_ws, _) = surgemark::annotate::store::Workspace::open(
        &session,
        "jdoe",
        &surgemark::annotate::store::OpenOptions::default(),
    )
    .unwrap();
    let err = run_err(
        bin()
            .args(["import", "labelstudio"])
            .arg(fx("valid.json"))
            .arg("--dataset")
            .arg(dir.path())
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

// ---------------------------------------------------------------------------------------------------------------
// Exports written by the real application: Label Studio 1.23.2, `scripts/labelstudio/make_real_exports.py`.

fn real(name: &str) -> PathBuf {
    exchange_support::fixture("labelstudio/real", name)
}

const REAL_SESSIONS: [&str; 4] = [
    "suturing/suturing_E1_001",
    "suturing/suturing_N1_001",
    "knot_tying/knot_tying_I1_001",
    "reconstructive_suturing/reconstructive_suturing_R1_001",
];

/// The sessions the script exported, with their simulator annotations, as it prepared them: the track
/// "force_states PSM2" of reconstructive_suturing_R1_001 automatic (exported as a prediction).
fn real_dataset() -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    std::fs::create_dir_all(&data).unwrap();
    let samples = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_sessions");
    for s in REAL_SESSIONS {
        for ext in [".mcap", ".simulator.annotation.json"] {
            let from = samples.join(format!("{s}{ext}"));
            let to = data.join(from.file_name().unwrap());
            std::fs::copy(&from, &to).unwrap();
        }
    }
    let ap = data.join("reconstructive_suturing_R1_001.simulator.annotation.json");
    let mut a: Value = serde_json::from_str(&std::fs::read_to_string(&ap).unwrap()).unwrap();
    for t in a["tracks"].as_array_mut().unwrap() {
        if t["name"] == "force_states PSM2" {
            t["read_only"] = Value::Bool(true);
        }
    }
    std::fs::write(&ap, serde_json::to_string_pretty(&a).unwrap()).unwrap();
    (dir, data)
}

/// The tracks of a session's simulator annotation, with the edits the script made in Label Studio
/// (`tests/fixtures/labelstudio/real/edits.json`).
fn expected_tracks(data: &Path, id: &str) -> Vec<Track> {
    let mut tracks = load_tracks(&data.join(format!("{id}.simulator.annotation.json")));
    let session = surgemark::session::load_session(&data.join(format!("{id}.mcap"))).unwrap();
    let o = session.time_range().unwrap().0;
    let shift = |ns: i64, by: f64| ls::to_ns(ls::to_seconds(ns, o) + by, o).unwrap();
    match id {
        "suturing_E1_001" => {
            let s = &mut tracks[0].segments;
            s[1].label = "G4".into();
            s[3] = Segment::new(
                shift(s[3].start_ns, 0.25),
                shift(s[3].end_ns, -0.25),
                &s[3].label,
            );
            let mut f = Track::new("force_states", TrackKind::ForceState, "force_states");
            f.segments = vec![Segment::new(
                ls::to_ns(0.5, o).unwrap(),
                ls::to_ns(2.0, o).unwrap(),
                "idle",
            )];
            tracks.push(f);
        }
        "suturing_N1_001" => {
            tracks[0].segments.pop();
        }
        _ => {}
    }
    tracks
}

/// Import one of the real exports into a fresh copy of the sessions: the tracks per session and every warning.
fn import_real(
    name: &str,
) -> (
    BTreeMap<String, Vec<Track>>,
    Vec<String>,
    PathBuf,
    tempfile::TempDir,
) {
    let (dir, data) = real_dataset();
    let (outcomes, general) =
        surgemark::cli::labelstudio::import_labelstudio(&real(name), &data, "ls", false).unwrap();
    let mut warnings = general;
    let mut by_session = BTreeMap::new();
    for o in outcomes {
        warnings.extend(o.warnings);
        let file = o.path.file_name().unwrap().to_string_lossy().to_string();
        let id = file
            .strip_suffix(".ls.annotation.json")
            .unwrap()
            .to_string();
        // What was written is what the import reported.
        assert_eq!(load_tracks(&o.path), o.tracks, "{}", o.path.display());
        by_session.insert(id, o.tracks);
    }
    let file = real(name).display().to_string();
    let warnings = warnings.iter().map(|w| w.replace(&file, "FILE")).collect();
    (by_session, warnings, data, dir)
}

fn segment_count(tracks: &BTreeMap<String, Vec<Track>>) -> usize {
    tracks.values().flatten().map(|t| t.segments.len()).sum()
}

#[test]
fn real_snapshot_export_round_trips_edits_and_the_prediction() {
    let (tracks, warnings, data, _dir) = import_real("export_snapshot.json");
    assert_eq!(tracks.len(), 4);
    for (id, t) in &tracks {
        assert_eq!(*t, expected_tracks(&data, id), "{id}");
    }
    let r1 = &tracks["reconstructive_suturing_R1_001"];
    assert_eq!(
        r1.iter()
            .map(|t| (t.name.as_str(), t.read_only, t.segments.len()))
            .collect::<Vec<_>>(),
        [("force_states", false, 46), ("force_states PSM2", true, 31)]
    );
    // 11 + 77 + 21 (20 surgemes, 1 force state) + 18
    assert_eq!(segment_count(&tracks), 127);
    assert_eq!(
        warnings,
        [
            "FILE: task 1 (id 1, session knot_tying_I1_001), annotation 2 (id 6) was cancelled (skipped) in Label \
             Studio; not imported",
            "FILE: task 4 (id 4, session suturing_N1_001) has 2 annotations; imported the last, annotation 2 (id \
             5), not annotation 1 (id 4)",
        ]
    );
}

#[test]
fn real_quick_export_skips_id_only_predictions_with_a_note() {
    // The Export button's JSON: `"predictions": [1]`.
    let text = std::fs::read_to_string(real("export_quick.json")).unwrap();
    let doc: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(doc[1]["predictions"], serde_json::json!([1]));
    for name in ["export_quick.json", "export_snapshot_ids.json"] {
        let (tracks, warnings, data, _dir) = import_real(name);
        for (id, t) in &tracks {
            let mut want = expected_tracks(&data, id);
            // The automatic track is not in this export.
            want.retain(|t| !t.read_only);
            assert_eq!(*t, want, "{name}: {id}");
        }
        assert_eq!(segment_count(&tracks), 127 - 31, "{name}");
        assert_eq!(
            warnings,
            [
                "FILE: task 1 (id 1, session knot_tying_I1_001), annotation 2 (id 6) was cancelled (skipped) in \
                 Label Studio; not imported",
                "FILE: task 2 (id 2, session reconstructive_suturing_R1_001): prediction listed by id only (1), as \
                 Label Studio's quick export (the Export button) writes them; skipped: the annotation is what is \
                 imported (a snapshot export, Export → Create New Snapshot, carries the predictions themselves)",
                "FILE: task 2 (id 2, session reconstructive_suturing_R1_001): automatic track(s) \"force_states \
                 PSM2\" left out: this export lists their predictions by id only",
                "FILE: task 4 (id 4, session suturing_N1_001) has 2 annotations; imported the last, annotation 2 \
                 (id 5), not annotation 1 (id 4)",
            ],
            "{name}"
        );
    }
}

#[test]
fn real_json_min_export_places_the_regions_of_the_last_annotation() {
    let (tracks, warnings, data, _dir) = import_real("export_min.json");
    assert_eq!(tracks.len(), 4);
    for (id, t) in &tracks {
        let mut want = expected_tracks(&data, id);
        want.retain(|t| !t.read_only);
        assert_eq!(*t, want, "{id}");
    }
    assert_eq!(
        warnings,
        [
            "FILE: task 2 (id 2, session reconstructive_suturing_R1_001): automatic track(s) \"force_states PSM2\" \
             left out: a JSON-MIN export has no predictions",
            "FILE: task 4 (id 4, session suturing_N1_001) has 2 annotations; imported the last, annotation 2 (id \
             5), not annotation 1 (id 4)",
        ]
    );
}

#[test]
fn real_csv_export_is_refused_naming_the_file() {
    let (_dir, data) = real_dataset();
    let e =
        surgemark::cli::labelstudio::import_labelstudio(&real("export.csv"), &data, "ls", false)
            .unwrap_err();
    let text = format!("{e:#}").replace(&real("export.csv").display().to_string(), "FILE");
    assert_eq!(
        text,
        "FILE:1:16: not valid JSON: trailing characters at line 1 column 16 (import reads Label Studio's JSON or \
         JSON-MIN export, not its CSV, TSV or other formats)"
    );
    assert_eq!(
        std::fs::read_dir(&data).unwrap().count(),
        8,
        "nothing written"
    );
}

#[test]
fn real_config_lists_the_channels_every_task_has_with_units_and_formats() {
    let config = std::fs::read_to_string(real("config.xml")).unwrap();
    let doc = roxmltree::Document::parse(&config).unwrap();
    let chans: Vec<(&str, Option<&str>, Option<&str>)> = doc
        .descendants()
        .filter(|n| n.has_tag_name("Channel"))
        .map(|n| {
            (
                n.attribute("column").unwrap(),
                n.attribute("units"),
                n.attribute("displayFormat"),
            )
        })
        .collect();
    // PSM1 and PSM2 pose and twist: 2 × (7 + 6); the MTMs, jaws and wrenches are not in every session.
    assert_eq!(chans.len(), 26);
    assert_eq!(
        chans[7],
        (
            "/PSM1/measured_cv/twist.linear.x",
            Some("m/s"),
            Some(",.2f")
        )
    );
    assert_eq!(
        chans[0],
        ("/PSM1/measured_cp/pose.position.x", Some("m"), Some(",.3f"))
    );
    assert!(chans.iter().all(|c| c.2.is_some()), "{chans:?}");
    let tasks: Value =
        serde_json::from_str(&std::fs::read_to_string(real("tasks.json")).unwrap()).unwrap();
    assert_eq!(tasks.as_array().unwrap().len(), 4);
}

#[test]
fn export_of_sessions_with_different_channels_shares_them_or_splits_by_channel_set() {
    let (dir, data) = real_dataset();
    let out = dir.path().join("ls");
    let msg = run_ok(
        bin()
            .args(["export", "labelstudio"])
            .arg(&data)
            .arg("--out")
            .arg(&out),
    );
    assert!(
        msg.contains("the labelling config (26 channel(s))")
            && msg.contains("left out 50 channel(s) that not every session has"),
        "{msg}"
    );
    let config = std::fs::read_to_string(out.join("config.xml")).unwrap();
    let channels: Vec<String> = roxmltree::Document::parse(&config)
        .unwrap()
        .descendants()
        .filter(|n| n.has_tag_name("Channel"))
        .map(|n| n.attribute("column").unwrap().to_string())
        .collect();
    let header = |p: &Path| -> Vec<String> {
        let t = std::fs::read_to_string(p).unwrap();
        t.lines()
            .next()
            .unwrap()
            .split(',')
            .skip(1)
            .map(str::to_string)
            .collect()
    };
    for s in REAL_SESSIONS {
        let id = s.rsplit('/').next().unwrap();
        // Every CSV has exactly the config's channels, so every task renders.
        assert_eq!(header(&out.join(format!("{id}.csv"))), channels, "{id}");
    }
    // One project per channel set: the three 30 Hz bench-top trials (PSMs, MTMs, jaws, grippers: 64) and the
    // dVRK session (PSMs, jaws and wrenches: 38).
    let split = dir.path().join("split");
    let msg = run_ok(
        bin()
            .args(["export", "labelstudio"])
            .arg(&data)
            .arg("--out")
            .arg(&split)
            .arg("--split-by-channels"),
    );
    assert!(!msg.contains("left out"), "{msg}");
    let projects: Vec<(usize, Vec<String>)> = ["channels-1", "channels-2"]
        .iter()
        .map(|d| {
            let tasks: Value = serde_json::from_str(
                &std::fs::read_to_string(split.join(d).join("tasks.json")).unwrap(),
            )
            .unwrap();
            let ids: Vec<String> = tasks
                .as_array()
                .unwrap()
                .iter()
                .map(|t| t["data"]["session_id"].as_str().unwrap().to_string())
                .collect();
            let config = std::fs::read_to_string(split.join(d).join("config.xml")).unwrap();
            let n = config.matches("<Channel ").count();
            for id in &ids {
                assert_eq!(
                    header(&split.join(d).join(format!("{id}.csv"))).len(),
                    n,
                    "{d}/{id}"
                );
            }
            (n, ids)
        })
        .collect();
    assert_eq!(
        projects,
        [
            (
                64,
                vec![
                    "knot_tying_I1_001".to_string(),
                    "suturing_E1_001".into(),
                    "suturing_N1_001".into()
                ]
            ),
            (38, vec!["reconstructive_suturing_R1_001".to_string()]),
        ]
    );
    assert!(!split.join("channels-3").exists());
}

#[test]
fn id_only_predictions_are_skipped_json_min_records_become_annotations() {
    let p = Path::new("x.json");
    let tasks = ls::parse(
        r#"[{"id": 5, "data": {"session_id": "trial"}, "annotations": [], "predictions": [3, 4]}]"#,
        p,
    )
    .unwrap();
    assert_eq!(tasks[0].prediction_ids, [3, 4]);
    assert!(tasks[0].predictions.is_empty() && tasks[0].annotation.is_none());
    assert_eq!(
        tasks[0].warnings,
        [
            "x.json: task 1 (id 5, session trial): 2 predictions listed by id only (3, 4), as Label Studio's quick \
          export (the Export button) writes them; skipped: the annotation is what is imported (a snapshot export, \
          Export → Create New Snapshot, carries the predictions themselves)"
        ]
    );
    // JSON-MIN: two records of task 5 (newest first, as Label Studio writes them), one of task 6 without regions.
    let min = r#"[
      {"session_id": "trial", "id": 5, "annotation_id": 12, "annotator": 1,
       "surgemes": [{"start": 1, "end": 2, "instant": false, "timeserieslabels": ["G2"]}],
       "notes": [{"start": 0.5, "end": 0.75, "instant": false, "timeserieslabels": ["slip"]}],
       "quality": "good"},
      {"session_id": "trial", "id": 5, "annotation_id": 11, "annotator": 1,
       "surgemes": [{"start": 0, "end": 1, "instant": false, "timeserieslabels": ["G1"]}]},
      {"session_id": "other", "id": 6, "annotation_id": 13, "annotator": 2}
    ]"#;
    let tasks = ls::parse(min, p).unwrap();
    assert_eq!(tasks.len(), 2);
    assert_eq!(tasks[0].format, ls::ExportFormat::JsonMin);
    assert_eq!(
        tasks[0].annotation.as_ref().unwrap().place,
        "task 1 (id 5, session trial), annotation 2 (id 12)"
    );
    let mut w = tasks[0].warnings.clone();
    let t = ls::tracks_of(&tasks[0], p, clock(), None, &mut w).unwrap();
    assert_eq!(
        t.iter()
            .map(|t| (t.name.as_str(), t.segments.clone()))
            .collect::<Vec<_>>(),
        [
            ("surgemes", vec![seg(1000, 2000, "G2")]),
            ("force_states", vec![]),
            ("notes", vec![seg(500, 750, "slip")]),
        ]
    );
    assert_eq!(
        w,
        [
            "x.json: task 1 (id 5, session trial) has 2 annotations; imported the last, annotation 2 (id 12), not \
          annotation 1 (id 11)"
        ]
    );
    assert!(tasks[1].annotation.as_ref().unwrap().results.is_empty());
    // A JSON-MIN region without an end is refused with its place.
    let e = ls::parse(
        r#"[{"session_id": "trial", "id": 5, "annotation_id": 1, "surgemes": [{"start": 1, "timeserieslabels": ["G1"]}]}]"#,
        p,
    )
    .and_then(|t| ls::tracks_of(&t[0], p, clock(), None, &mut Vec::new()))
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "x.json: task 1 (id 5, session trial), annotation 1 (id 1), result 1: \"surgemes\": value has no end"
    );
    // A list mixing records and something else.
    assert_eq!(
        ls::parse(r#"[{"session_id": "trial", "id": 5}, 3]"#, p)
            .unwrap_err()
            .to_string(),
        "x.json: record 2: is a number, not a task record (the other records are of Label Studio's JSON-MIN export)"
    );
}

#[test]
fn no_real_export_panics_when_cut_anywhere() {
    let p = Path::new("t.json");
    let v = Vocabularies::builtin();
    for name in [
        "export_quick.json",
        "export_min.json",
        "export_snapshot.json",
    ] {
        let text = std::fs::read_to_string(real(name)).unwrap();
        for cut in (0..text.len()).step_by(97) {
            let Some(t) = text.get(..cut) else { continue };
            if let Ok(tasks) = ls::parse(t, p) {
                for task in &tasks {
                    let _ = ls::tracks_of(task, p, clock(), Some(&v), &mut Vec::new());
                }
            }
        }
    }
}
