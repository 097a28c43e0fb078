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

/// Run the binary with `args`, returning (success, stdout, stderr).
fn surgemark(args: &[String]) -> (bool, Vec<u8>, String) {
    let o = Command::cargo_bin("surgemark")
        .expect("binary")
        .args(args)
        .output()
        .expect("run");
    (
        o.status.success(),
        o.stdout,
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// The automatic annotation files and saved models under `dir`, by relative path.
fn written_files(dir: &std::path::Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("read_dir").flatten() {
            let p = e.path();
            let rel = p
                .strip_prefix(dir)
                .expect("under dir")
                .display()
                .to_string();
            if p.is_dir() {
                if !rel.ends_with("shards") {
                    stack.push(p);
                }
            } else if rel.ends_with(".auto.annotation.json") || rel.contains("models") {
                out.insert(rel, std::fs::read(&p).expect("read"));
            }
        }
    }
    out
}

/// `base` then `extra` then the dataset, as owned arguments.
fn argv(base: &[&str], extra: &[&str], last: &str) -> Vec<String> {
    base.iter()
        .chain(extra)
        .chain(std::iter::once(&last))
        .map(|s| s.to_string())
        .collect()
}

/// `evaluate --shard K/N` on every K and `evaluate --merge` print byte for byte what one unsharded
/// run prints (tables and `--json`); `segment --shard` writes the same annotation and model files
/// and its merge prints the same JSON. A missing shard, shards of different runs and bad shard
/// specs are errors that say what is wrong.
#[test]
fn sharded_runs_merge_into_exactly_the_unsharded_run() {
    let (dir, ds) = sample_set();
    let ds_s = ds.to_str().expect("utf-8 path").to_string();
    let shards = dir.path().join("shards");
    let shard_dir = shards.to_str().expect("utf-8 path").to_string();
    let base = [
        "evaluate",
        "--protocol",
        "louo",
        "--task",
        "suturing",
        "--segmenters",
        "quick",
    ];
    let ev = |extra: &[&str]| argv(&base, extra, &ds_s);
    let (ok, text, err) = surgemark(&ev(&[]));
    assert!(ok, "{err}");
    let (ok, json, err) = surgemark(&ev(&["--json"]));
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_slice(&json).expect("json");
    let folds = v["results"][0]["folds"].as_array().expect("folds").len();
    assert_eq!(folds, 4, "suturing has 4 surgeons: 4 louo folds");

    for k in [1, 3] {
        let spec = format!("{k}/3");
        let (ok, _, err) = surgemark(&ev(&["--shard", &spec, "--shard-dir", &shard_dir]));
        assert!(ok, "{err}");
        assert!(err.contains(&format!("shard {k}/3:")), "{err}");
    }
    let merge = |extra: &[&str]| surgemark(&argv(&["evaluate", "--merge"], extra, &shard_dir));
    let (ok, _, err) = merge(&[]);
    assert!(!ok && err.contains("shard 2/3 missing"), "{err}");
    let (ok, _, err) = surgemark(&ev(&["--shard", "2/3", "--shard-dir", &shard_dir]));
    assert!(ok, "{err}");
    let (ok, merged_text, err) = merge(&[]);
    assert!(ok, "{err}");
    assert_eq!(
        String::from_utf8_lossy(&merged_text),
        String::from_utf8_lossy(&text)
    );
    let (ok, merged_json, err) = merge(&["--json"]);
    assert!(ok, "{err}");
    assert_eq!(
        merged_json, json,
        "--json of the merge is the unsharded one"
    );

    // A shard of another run (N = 2) in the same folder.
    let (ok, _, err) = surgemark(&ev(&["--shard", "1/2", "--shard-dir", &shard_dir]));
    assert!(ok, "{err}");
    let (ok, _, err) = merge(&[]);
    assert!(
        !ok && err.contains("shard 1/2") && err.contains("one run"),
        "{err}"
    );

    for (spec, says) in [
        ("0/3", "K counts from 1 to N (3)"),
        ("4/3", "K counts from 1 to N (3)"),
        ("x", "is not K/N"),
        ("1/x", "whole numbers"),
    ] {
        let (ok, _, err) = surgemark(&ev(&["--shard", spec]));
        assert!(!ok && err.contains(says), "--shard {spec}: {err}");
    }
    let (ok, _, err) = surgemark(&ev(&["--shard", "1/3", "--json"]));
    assert!(!ok && err.contains("--merge"), "{err}");

    // segment: the same files and the same report.
    let seg = |extra: &[&str]| argv(&["segment", "--task", "suturing"], extra, &ds_s);
    let (ok, json, err) = surgemark(&seg(&["--json"]));
    assert!(ok, "{err}");
    let files = written_files(&ds);
    assert_eq!(
        files
            .keys()
            .filter(|k| k.ends_with(".auto.annotation.json"))
            .count(),
        7,
        "{:?}",
        files.keys()
    );
    for f in files.keys() {
        std::fs::remove_file(ds.join(f)).expect("remove");
    }
    for k in [1, 2] {
        let spec = format!("{k}/2");
        let (ok, _, err) = surgemark(&seg(&["--shard", &spec]));
        assert!(ok, "{err}");
    }
    let (ok, merged, err) = surgemark(&argv(&["segment", "--merge", "--json"], &[], &ds_s));
    assert!(ok, "{err}");
    assert_eq!(merged, json, "segment --merge --json is the unsharded one");
    assert_eq!(written_files(&ds), files, "the same files, byte for byte");
}
