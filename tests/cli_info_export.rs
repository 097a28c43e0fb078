//! The real binary: `info` (text and --json), `export data` (raw and resampled CSV), `import jigsaws`,
//! `simulate`, and the exit codes (0 ok, 1 error with the path in the message, 2 usage).

use assert_cmd::Command;
use std::path::{Path, PathBuf};
use surgemark::annotate::store;
use surgemark::session::mcap::write::{WriteOptions, write_session};
use surgemark::session::{Session, load_session};
use surgemark::simulate::{self, GROUND_TRUTH_ANNOTATOR, Task, TrialSpec, protocol};

fn bin() -> Command {
    Command::cargo_bin("surgemark").unwrap()
}

/// A short simulated knot-tying trial written with its ground truth into `dir`.
fn session_in(dir: &Path) -> (PathBuf, Session) {
    let sim = simulate::simulate(&TrialSpec {
        id: "knot_tying_E2_001".into(),
        task: Task::KnotTying,
        surgeon: protocol::surgeon(3, "E2"),
        seed: 3,
        start_ns: 1_709_542_800_000_000_000,
    });
    let path = dir.join("knot_tying_E2_001.mcap");
    write_session(&sim.session, &path, WriteOptions::default()).unwrap();
    let loaded = load_session(&path).unwrap();
    let mut a = sim.annotation;
    a.session_hash = loaded.meta.content_hash.clone();
    store::save(
        &store::annotation_path(&path, GROUND_TRUTH_ANNOTATOR),
        &a,
        1,
        0,
        0,
    )
    .unwrap();
    (path, loaded)
}

#[test]
fn info_json_describes_sessions_in_a_folder() {
    let dir = tempfile::tempdir().unwrap();
    let (path, s) = session_in(dir.path());
    let out = bin()
        .args(["info", "--json"])
        .arg(dir.path())
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: serde_json::Value = serde_json::from_slice(&out).unwrap();
    let arr = v.as_array().unwrap();
    assert_eq!(arr.len(), 1);
    let o = &arr[0];
    assert_eq!(o["path"].as_str().unwrap(), path.to_str().unwrap());
    assert!((o["duration_s"].as_f64().unwrap() - s.duration_s()).abs() < 1e-12);
    assert_eq!(
        o["message_count"].as_u64().unwrap() as usize,
        s.message_count()
    );
    let streams = o["streams"].as_array().unwrap();
    assert_eq!(streams.len(), 12);
    let cp = streams
        .iter()
        .find(|x| x["topic"] == "/PSM1/measured_cp")
        .unwrap();
    assert_eq!(
        cp["message_count"].as_u64().unwrap() as usize,
        s.stream("/PSM1/measured_cp").unwrap().len()
    );
    assert_eq!(cp["channels"].as_array().unwrap().len(), 7);
    assert!((cp["rate_hz"].as_f64().unwrap() - 30.0).abs() < 1e-6);
    let ann = o["annotations"].as_array().unwrap();
    assert_eq!(ann.len(), 1);
    assert_eq!(ann[0]["annotator"], "simulator");
    assert_eq!(ann[0]["tracks"][0]["name"], "surgemes");
    assert!(ann[0]["tracks"][0]["segments"].as_u64().unwrap() >= 6);
    assert!(o["warnings"].as_array().unwrap().is_empty());

    let text = bin()
        .arg("info")
        .arg(&path)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let text = String::from_utf8(text).unwrap();
    assert!(
        text.contains("/PSM2/jaw/measured_js")
            && text.contains("30.00 Hz")
            && text.contains("surgemes (")
    );
}

#[test]
fn exit_codes() {
    // Usage errors: 2.
    bin().arg("info").assert().code(2);
    bin().args(["export", "data"]).assert().code(2);
    bin()
        .args(["simulate", "--protocol", "bogus", "--out", "x"])
        .assert()
        .code(2);
    bin().arg("--no-such-flag").assert().code(2);
    // Missing files: 1, and the message names the path.
    let missing = "/nonexistent/surgemark/trial.mcap";
    let err = bin()
        .args(["info", missing])
        .assert()
        .code(1)
        .get_output()
        .stderr
        .clone();
    assert!(String::from_utf8(err).unwrap().contains(missing));
    let err = bin()
        .args(["export", "data", missing])
        .assert()
        .code(1)
        .get_output()
        .stderr
        .clone();
    assert!(String::from_utf8(err).unwrap().contains(missing));
    let err = bin()
        .args([
            "import",
            "jigsaws",
            "/nonexistent/Suturing",
            "--out",
            "/tmp/x",
        ])
        .assert()
        .code(1)
        .get_output()
        .stderr
        .clone();
    assert!(
        String::from_utf8(err)
            .unwrap()
            .contains("/nonexistent/Suturing")
    );
    // --help everywhere.
    for args in [
        vec!["--help"],
        vec!["info", "--help"],
        vec!["simulate", "--help"],
        vec!["import", "jigsaws", "--help"],
        vec!["export", "data", "--help"],
    ] {
        bin().args(&args).assert().success();
    }
}

/// Parse a CSV of the export (no quoting needed for these names).
fn rows(text: &str) -> Vec<Vec<String>> {
    text.lines()
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

#[test]
fn export_data_raw_values_are_the_loaded_f64s() {
    let dir = tempfile::tempdir().unwrap();
    let (path, s) = session_in(dir.path());
    let out = bin()
        .args(["export", "data"])
        .arg(&path)
        .args([
            "--channels",
            "/PSM1/measured_cp/pose.*,/PSM2/jaw/*",
            "--layout",
            "long",
            "--format",
            "csv",
        ])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let r = rows(&String::from_utf8(out).unwrap());
    assert_eq!(r[0], vec!["topic", "timestamp_ns", "channel", "value"]);
    let cp = s.stream("/PSM1/measured_cp").unwrap();
    let jaw = s.stream("/PSM2/jaw/measured_js").unwrap();
    assert_eq!(r.len() - 1, cp.len() * 7 + jaw.len() * 3);
    let mut checked = 0;
    for row in &r[1..] {
        let st = s.stream(&row[0]).unwrap();
        let t: i64 = row[1].parse().unwrap();
        let i = st.timestamps.binary_search(&t).unwrap();
        let v: f64 = row[3].parse().unwrap();
        assert_eq!(
            v.to_bits(),
            st.channel(&row[2]).unwrap().values[i].to_bits(),
            "{row:?}"
        );
        checked += 1;
    }
    assert_eq!(checked, r.len() - 1);
}

#[test]
fn export_data_resampled_is_wide_on_one_time_base() {
    let dir = tempfile::tempdir().unwrap();
    let (path, s) = session_in(dir.path());
    let out_file = dir.path().join("out.csv");
    bin()
        .args(["export", "data"])
        .arg(&path)
        .args([
            "--channels",
            "/PSM*/measured_cv/twist.linear.x",
            "--rate",
            "30",
            "--out",
        ])
        .arg(&out_file)
        .assert()
        .success();
    let r = rows(&std::fs::read_to_string(&out_file).unwrap());
    assert_eq!(
        r[0],
        vec![
            "timestamp_ns",
            "/PSM1/measured_cv/twist.linear.x [m/s]",
            "/PSM2/measured_cv/twist.linear.x [m/s]"
        ]
    );
    // The recording is at 30 Hz from its first stamp, so resampling at 30 Hz hits every sample exactly.
    let cv1 = s.stream("/PSM1/measured_cv").unwrap();
    let cv2 = s.stream("/PSM2/measured_cv").unwrap();
    assert_eq!(r.len() - 1, cv1.len());
    for (i, row) in r[1..].iter().enumerate() {
        assert_eq!(row[0].parse::<i64>().unwrap(), cv1.timestamps[i]);
        assert_eq!(
            row[1].parse::<f64>().unwrap().to_bits(),
            cv1.channel("twist.linear.x").unwrap().values[i].to_bits()
        );
        assert_eq!(
            row[2].parse::<f64>().unwrap().to_bits(),
            cv2.channel("twist.linear.x").unwrap().values[i].to_bits()
        );
    }
    // At 60 Hz every other row lies between two samples, linearly interpolated.
    let out = bin()
        .args(["export", "data"])
        .arg(&path)
        .args([
            "--channels",
            "/PSM1/measured_cv/twist.linear.x",
            "--rate",
            "60",
        ])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let r = rows(&String::from_utf8(out).unwrap());
    let x = &cv1.channel("twist.linear.x").unwrap().values;
    let t: i64 = r[2][0].parse().unwrap();
    let (t0, t1) = (cv1.timestamps[0], cv1.timestamps[1]);
    assert!(t0 < t && t < t1);
    let w = (t - t0) as f64 / (t1 - t0) as f64;
    let mid: f64 = r[2][1].parse().unwrap();
    assert_eq!(mid, x[0] + (x[1] - x[0]) * w);
    // Bad arguments.
    let e = bin()
        .args(["export", "data"])
        .arg(&path)
        .args(["--rate", "0"])
        .assert()
        .code(1)
        .get_output()
        .stderr
        .clone();
    assert!(String::from_utf8(e).unwrap().contains("--rate"));
    let e = bin()
        .args(["export", "data"])
        .arg(&path)
        .args(["--channels", "/nope/*"])
        .assert()
        .code(1)
        .get_output()
        .stderr
        .clone();
    assert!(String::from_utf8(e).unwrap().contains("no channel matches"));
}

#[test]
fn export_data_wide_is_a_column_per_channel_with_units() {
    let dir = tempfile::tempdir().unwrap();
    let (path, s) = session_in(dir.path());
    let cp = s.stream("/PSM1/measured_cp").unwrap();
    let jaw = s.stream("/PSM1/jaw/measured_js").unwrap();
    // The simulator stamps every stream of a trial alike: one time base, one table.
    assert_eq!(cp.timestamps, jaw.timestamps);
    let out = bin()
        .args(["export", "data"])
        .arg(&path)
        .args(["--channels", "/PSM1/measured_cp/pose.*,/PSM1/jaw/*"])
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let r = rows(&String::from_utf8(out).unwrap());
    assert_eq!(
        r[0],
        vec![
            "timestamp_ns",
            "/PSM1/measured_cp/pose.position.x [m]",
            "/PSM1/measured_cp/pose.position.y [m]",
            "/PSM1/measured_cp/pose.position.z [m]",
            "/PSM1/measured_cp/pose.orientation.x",
            "/PSM1/measured_cp/pose.orientation.y",
            "/PSM1/measured_cp/pose.orientation.z",
            "/PSM1/measured_cp/pose.orientation.w",
            "/PSM1/jaw/measured_js/position[0] [rad]",
            "/PSM1/jaw/measured_js/velocity[0] [rad/s]",
            "/PSM1/jaw/measured_js/effort[0] [N*m]",
        ]
    );
    assert_eq!(r.len() - 1, cp.len());
    for (i, row) in r[1..].iter().enumerate() {
        assert_eq!(row.len(), 11);
        assert_eq!(row[0].parse::<i64>().unwrap(), cp.timestamps[i]);
        for (k, c) in cp.channels.iter().enumerate() {
            assert_eq!(
                row[1 + k].parse::<f64>().unwrap().to_bits(),
                c.values[i].to_bits()
            );
        }
        assert_eq!(
            row[8].parse::<f64>().unwrap().to_bits(),
            jaw.channels[0].values[i].to_bits()
        );
    }
    // `--layout long` with `--rate` is refused with the way to get it.
    let e = bin()
        .args(["export", "data"])
        .arg(&path)
        .args(["--layout", "long", "--rate", "30"])
        .assert()
        .code(1)
        .get_output()
        .stderr
        .clone();
    assert!(
        String::from_utf8(e)
            .unwrap()
            .contains("--layout wide --rate")
    );
}

#[test]
fn export_data_wide_writes_a_file_per_time_base() {
    let dir = tempfile::tempdir().unwrap();
    let (_, mut s) = session_in(dir.path());
    // PSM1's jaw at 15 Hz: every other message of the 30 Hz stream.
    let jaw = s
        .streams
        .iter_mut()
        .find(|st| st.topic == "/PSM1/jaw/measured_js")
        .unwrap();
    jaw.timestamps = jaw.timestamps.iter().step_by(2).copied().collect();
    for c in &mut jaw.channels {
        c.values = c.values.iter().step_by(2).copied().collect();
    }
    let half = s.stream("/PSM1/jaw/measured_js").unwrap().clone();
    let path = dir.path().join("two_rates.mcap");
    write_session(&s, &path, WriteOptions::default()).unwrap();
    let globs = "/PSM1/measured_cv/twist.linear.*,/PSM1/jaw/*";
    // To standard output: refused, naming the time bases and the ways out.
    let e = bin()
        .args(["export", "data"])
        .arg(&path)
        .args(["--channels", globs])
        .assert()
        .code(1)
        .get_output()
        .stderr
        .clone();
    let e = String::from_utf8(e).unwrap();
    assert!(
        e.contains("2 different time bases") && e.contains("/PSM1/jaw/measured_js"),
        "{e}"
    );
    assert!(e.contains("--out") && e.contains("--rate"), "{e}");
    // With --out F.csv: F.<topic>.csv per time base.
    let out = dir.path().join("psm1.csv");
    bin()
        .args(["export", "data"])
        .arg(&path)
        .args(["--channels", globs, "--out"])
        .arg(&out)
        .assert()
        .success();
    let cv = rows(&std::fs::read_to_string(dir.path().join("psm1.PSM1_measured_cv.csv")).unwrap());
    let jw =
        rows(&std::fs::read_to_string(dir.path().join("psm1.PSM1_jaw_measured_js.csv")).unwrap());
    assert!(!out.exists());
    assert_eq!(cv[0].len(), 4);
    assert_eq!(cv[0][1], "/PSM1/measured_cv/twist.linear.x [m/s]");
    assert_eq!(cv.len() - 1, s.stream("/PSM1/measured_cv").unwrap().len());
    assert_eq!(jw.len() - 1, half.len());
    assert_eq!(jw[1][0].parse::<i64>().unwrap(), half.timestamps[0]);
    assert_eq!(jw[2][0].parse::<i64>().unwrap(), half.timestamps[1]);
    assert_eq!(
        jw[2][1].parse::<f64>().unwrap().to_bits(),
        half.channels[0].values[1].to_bits()
    );
    // Into a directory: DIR/<topic>.csv.
    let d = dir.path().join("tables");
    std::fs::create_dir(&d).unwrap();
    bin()
        .args(["export", "data"])
        .arg(&path)
        .args(["--channels", globs, "--out"])
        .arg(&d)
        .assert()
        .success();
    assert!(d.join("PSM1_measured_cv.csv").is_file());
    assert!(d.join("PSM1_jaw_measured_js.csv").is_file());
}

#[test]
fn import_and_simulate_commands() {
    let dir = tempfile::tempdir().unwrap();
    let fixture =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/jigsaws/Needle_Passing");
    let out = dir.path().join("np");
    let stdout = bin()
        .args(["import", "jigsaws"])
        .arg(&fixture)
        .arg("--out")
        .arg(&out)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let stdout = String::from_utf8(stdout).unwrap();
    assert!(
        stdout.contains("imported 2 trial(s)") && stdout.contains("columns 39-57 -> PSM1"),
        "{stdout}"
    );
    assert!(out.join("Needle_Passing_B001.mcap").is_file());
    assert!(
        out.join("Needle_Passing_B001.jigsaws.annotation.json")
            .is_file()
    );
    // info reads the imported folder, with the manifest's fields.
    let j = bin()
        .args(["info", "--json"])
        .arg(&out)
        .assert()
        .success()
        .get_output()
        .stdout
        .clone();
    let v: serde_json::Value = serde_json::from_slice(&j).unwrap();
    assert_eq!(v[0]["dataset"]["skill"], "novice");
    assert_eq!(v[0]["dataset"]["surgeon"], "B");
    assert_eq!(v[0]["annotations"][0]["annotator"], "jigsaws");
}
