//! `surgemark evaluate --json` and `surgemark train` end to end on the simulated sample protocol.
use assert_cmd::Command;

/// A temporary folder with the simulated sample protocol (seed 2) in `ds/`.
fn sample_set() -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("ds");
    Command::cargo_bin("surgemark")
        .expect("binary")
        .args(["simulate", "--protocol", "sample", "--seed", "2", "--out"])
        .arg(&out)
        .assert()
        .success();
    (dir, out)
}

/// `surgemark evaluate --json --task suturing --segmenters SEGMENTERS DATASET`, which must succeed.
fn evaluate_suturing_json(dataset: &std::path::Path, segmenters: &str) -> serde_json::Value {
    let o = Command::cargo_bin("surgemark")
        .expect("binary")
        .args(["evaluate", "--json", "--task", "suturing", "--segmenters"])
        .arg(segmenters)
        .arg(dataset)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("json")
}

#[test]
fn evaluate_json_and_train_on_simulated_sample_set() {
    let (dir, out) = sample_set();
    let v = evaluate_suturing_json(&out, "quick");
    let results = v["results"].as_array().expect("results");
    // The grammar HMM and the DTW-GMR boundary transfer (no target for the latter).
    assert_eq!(results.len(), 2);
    assert_eq!(results[1]["method"], "dtw-gmr-transfer");
    let t = results[1]["pooled"]["accuracy"].as_f64().unwrap_or(-1.0);
    assert!((0.0..=1.0).contains(&t), "transfer accuracy {t}");
    let r = &results[0];
    assert_eq!(r["task"], "suturing");
    assert_eq!(r["method"], "grammar_hmm");
    assert_eq!(r["protocol"], "split");
    for k in [
        "accuracy",
        "macro_f1",
        "kappa",
        "edit",
        "f1_10",
        "f1_25",
        "f1_50",
        "boundary_f1",
    ] {
        let x = r["pooled"][k].as_f64().unwrap_or(-1.0);
        assert!((0.0..=1.0).contains(&x), "{k} = {x}");
    }
    // Measured 0.905 / 1.000 on this seed with simulator version 2 (docs/benchmarks.md: 0.866 /
    // 0.911 with version 1, at an earlier commit).
    assert!(r["pooled"]["accuracy"].as_f64().expect("acc") > 0.75);
    assert!(r["pooled"]["edit"].as_f64().expect("edit") > 0.8);
    assert_eq!(r["folds"].as_array().expect("folds").len(), 1);
    // Every score row says it is held out: the split's evaluation sessions are not trained on.
    assert_eq!(r["held_out"], true);
    assert_eq!(r["folds"][0]["held_out"], true);
    let sessions = r["sessions"].as_array().expect("per-session rows");
    assert!(!sessions.is_empty());
    for s in sessions {
        assert_eq!(s["held_out"], true, "{s}");
        assert_eq!(s["fold"], "split", "{s}");
        assert!(s["scores"]["accuracy"].as_f64().is_some(), "{s}");
    }
    // The text tables carry the same word in a last column.
    let o = Command::cargo_bin("surgemark")
        .expect("binary")
        .args(["evaluate", "--task", "suturing", "--segmenters", "quick"])
        .arg(&out)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    let header = text
        .lines()
        .find(|l| l.starts_with("session "))
        .expect("a table header");
    assert!(header.ends_with("  scored"), "{header}");
    let pooled = text
        .lines()
        .find(|l| l.starts_with("POOLED"))
        .expect("a pooled row");
    assert!(pooled.ends_with("  held out"), "{pooled}");

    Command::cargo_bin("surgemark")
        .expect("binary")
        .args(["train", "--task", "suturing"])
        .arg(&out)
        .assert()
        .success();
    let model = out.join(".surgemark/models/suturing-segmentation.json");
    let text = std::fs::read_to_string(&model).expect("model file");
    let m: serde_json::Value = serde_json::from_str(&text).expect("json");
    assert_eq!(m["format"], "surgemark-model");
    assert_eq!(m["kind"], "segmentation");
    assert_eq!(m["fingerprint"].as_str().map(str::len), Some(64));
    assert_eq!(m["trained_on"].as_array().map(Vec::len), Some(5));
    for (name, kind) in [
        ("suturing-surgeme_gmr", "surgeme_gmr"),
        ("suturing-surgeme_gmr_nodtw", "surgeme_gmr"),
        ("suturing-skill_hmm", "skill_hmm"),
    ] {
        let p = out.join(format!(".surgemark/models/{name}.json"));
        let text = std::fs::read_to_string(&p).expect("model file");
        let m: serde_json::Value = serde_json::from_str(&text).expect("json");
        assert_eq!(m["kind"], kind, "{name}");
    }
    let gmr: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join(".surgemark/models/suturing-surgeme_gmr.json"))
            .expect("gmr"),
    )
    .expect("json");
    assert_eq!(gmr["model"]["reproduction"]["dtw"], true);
    // By default the whole recording, as `table1` reproduces it: the unlabelled start and end are
    // its first and last pseudo-surgemes (the simulated labels start late and end early).
    let labels = gmr["model"]["reproduction"]["labels"]
        .as_array()
        .expect("labels");
    assert_eq!(
        labels.first().and_then(|l| l.as_str()),
        Some("(before the labels)")
    );
    assert_eq!(
        labels.last().and_then(|l| l.as_str()),
        Some("(after the labels)")
    );
    assert_eq!(gmr["trained_on"].as_array().map(Vec::len), Some(5));

    let e = Command::cargo_bin("surgemark")
        .expect("binary")
        .args(["evaluate", "--protocol", "loso"])
        .arg(dir.path().join("missing"))
        .output()
        .expect("run");
    assert_eq!(e.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&e.stderr).contains("missing"));
}

/// `surgemark segment --json`: a labelled training session gets the automatic track of the model
/// of the fold that left its surgeon out (held out), an evaluation session the full model's (never
/// trained on it: held out too); `--in-sample` gives training sessions the full model's tracks,
/// which are then marked in-sample.
#[test]
fn segment_says_per_session_whether_its_tracks_are_held_out() {
    let (_dir, out) = sample_set();
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("manifest.json")).expect("manifest"),
    )
    .expect("json");
    let entry = |id: &str| {
        manifest["sessions"]
            .as_array()
            .expect("sessions")
            .iter()
            .find(|e| e["id"] == id)
            .cloned()
            .expect("a manifest entry")
    };
    let run = |extra: &[&str]| -> serde_json::Value {
        let o = Command::cargo_bin("surgemark")
            .expect("binary")
            .args(["segment", "--json", "--task", "suturing"])
            .args(extra)
            .arg(&out)
            .output()
            .expect("run");
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).expect("json")
    };
    let v = run(&[]);
    let sessions = v["sessions"].as_array().expect("sessions");
    let (mut train, mut eval) = (0, 0);
    for s in sessions {
        let id = s["session"].as_str().expect("id");
        let e = entry(id);
        let auto = &s["tracks"][0];
        assert_eq!(auto["track"], "surgemes (auto)", "{s}");
        assert_eq!(auto["held_out"], true, "{s}");
        assert!(auto["accuracy"].as_f64().is_some(), "labelled: scored {s}");
        if e["split"] == "train" {
            train += 1;
            let surgeon = e["surgeon"].as_str().expect("surgeon");
            assert_eq!(auto["fold"], format!("user {surgeon}"), "{s}");
            assert!(
                auto["provenance"]
                    .as_str()
                    .is_some_and(|p| p.starts_with("held out (leave-one-user-out")),
                "{s}"
            );
        } else {
            eval += 1;
            assert!(auto.get("fold").is_none(), "{s}");
            assert_eq!(auto["provenance"], "held out (not a training session)");
        }
    }
    assert!(
        train >= 2 && eval >= 1,
        "{train} training, {eval} evaluation sessions"
    );
    let v = run(&["--in-sample"]);
    for s in v["sessions"].as_array().expect("sessions") {
        let e = entry(s["session"].as_str().expect("id"));
        assert_eq!(
            s["tracks"][0]["held_out"],
            e["split"] != "train",
            "in-sample exactly for the training sessions: {s}"
        );
    }
}

/// `evaluate --segmenters params.json` with mean-adaptation and insertion-penalty candidates reports,
/// per fold, what the inner CV chose ("none" or a τ of the list; a penalty of the list); without
/// candidates the keys are absent.
#[test]
fn evaluate_reports_the_adaptation_and_insertion_penalty_chosen_per_fold() {
    let (dir, out) = sample_set();
    let params = surgemark::pipeline::segmentation::SegmentationParams {
        adapt_frames: vec![5.0, 50.0],
        insertion_penalties: vec![0.0, 1.5],
        ..surgemark::pipeline::segmentation::SegmentationParams::quick()
    };
    let file = dir.path().join("adapt.json");
    std::fs::write(&file, serde_json::to_string(&params).expect("json")).expect("write");
    let v = evaluate_suturing_json(&out, &format!("quick,{}", file.display()));
    let results = v["results"].as_array().expect("results");
    let quick = results
        .iter()
        .find(|r| r["method"] == "grammar_hmm")
        .expect("quick");
    assert!(
        quick["folds"][0].get("adapt_frames").is_none(),
        "{}",
        quick["folds"][0]
    );
    let custom = results
        .iter()
        .find(|r| r["method"] == "custom")
        .expect("custom");
    let choice = &custom["folds"][0]["adapt_frames"];
    assert!(
        *choice == "none" || choice.as_f64() == Some(5.0) || choice.as_f64() == Some(50.0),
        "{choice}"
    );
    for fold in custom["folds"].as_array().expect("folds") {
        let q = fold["insertion_penalty"].as_f64();
        assert!(q == Some(0.0) || q == Some(1.5), "{fold}");
    }
}
