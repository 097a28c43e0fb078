//! `dataset init` / `dataset check`, and every manifest the project writes (`simulate`, `import jigsaws`,
//! `dataset init`) checked against the committed JSON Schema, docs/manifest.schema.json.

use std::path::{Path, PathBuf};
use surgemark::cli::dataset::init;
use surgemark::session::Skill;
use surgemark::session::dataset::{Dataset, MANIFEST_FILE};
use surgemark::session::dataset_init::{self, InitError, read_meta};
use surgemark::session::mcap::WriteOptions;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn schema() -> jsonschema::Validator {
    let text = std::fs::read_to_string(root().join("docs/manifest.schema.json")).expect("schema");
    let v: serde_json::Value = serde_json::from_str(&text).expect("schema is JSON");
    jsonschema::validator_for(&v).expect("a valid JSON Schema")
}

fn assert_valid(manifest: &Path) {
    let text = std::fs::read_to_string(manifest).expect("manifest");
    let v: serde_json::Value = serde_json::from_str(&text).expect("manifest is JSON");
    let errors: Vec<String> = schema().iter_errors(&v).map(|e| e.to_string()).collect();
    assert!(errors.is_empty(), "{}: {errors:?}", manifest.display());
}

/// A folder with two bags (one annotated), one MCAP-less CSV row, and a CSV.
fn folder() -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    let bags = root().join("tests/fixtures/rosbag");
    std::fs::create_dir_all(dir.path().join("suturing")).expect("mkdir");
    std::fs::copy(
        bags.join("dvrk_none.bag"),
        dir.path().join("suturing/Suturing_B001.bag"),
    )
    .expect("copy");
    std::fs::copy(
        bags.join("dvrk_lz4.bag"),
        dir.path().join("suturing/Suturing_C001.bag"),
    )
    .expect("copy");
    std::fs::write(
        dir.path()
            .join("suturing/Suturing_B001.jdoe.annotation.json"),
        "{}",
    )
    .expect("write");
    std::fs::write(
        dir.path().join("meta.csv"),
        "Trial,Surgeon,Skill,GRS,Room\nSuturing_B001.bag,B,N,13,lab 2\nSuturing_C001,C,intermediate,19.5,\nSuturing_D001,D,E,22,lab 1\n",
    )
    .expect("write");
    dir
}

#[test]
fn init_pairs_recordings_reads_the_csv_and_writes_a_valid_manifest() {
    let dir = folder();
    let report = init(
        dir.path(),
        Some(&dir.path().join("meta.csv")),
        Some("suturing"),
        None,
        false,
    )
    .expect("init");
    assert!(
        report.contains("meta.csv:4: session \"Suturing_D001\" has no recording"),
        "{report}"
    );
    assert!(
        report.contains("wrote") && report.contains("2 sessions, 1 annotated"),
        "{report}"
    );
    assert!(
        report.contains("Suturing_B001  suturing  B        novice"),
        "{report}"
    );
    let manifest = dir.path().join(MANIFEST_FILE);
    assert_valid(&manifest);
    let ds = Dataset::load(dir.path()).expect("the manifest loads");
    let b = ds.entry("Suturing_B001").expect("B001");
    assert_eq!(b.file, PathBuf::from("suturing/Suturing_B001.bag"));
    assert_eq!(
        b.annotations,
        [PathBuf::from("suturing/Suturing_B001.jdoe.annotation.json")]
    );
    assert_eq!(b.surgeon.as_deref(), Some("B"));
    assert_eq!(b.skill, Some(Skill::Novice));
    assert_eq!(b.scores.get("grs_total"), Some(&13.0));
    assert_eq!(b.metadata.get("Room").map(String::as_str), Some("lab 2"));
    assert!(!ds.manifest.simulated);
    let c = ds.entry("Suturing_C001").expect("C001");
    assert_eq!((c.skill, c.metadata.len()), (Some(Skill::Intermediate), 0));
    // A second init needs --force; check lists C001's missing annotations by line.
    let e = init(dir.path(), None, None, None, false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("manifest.json exists: pass --force"), "{e}");
    let findings = dataset_init::check(dir.path());
    assert_eq!(findings.len(), 1, "{findings:?}");
    assert!(findings[0].to_string().ends_with("session \"Suturing_C001\" has no annotations (annotate it with `surgemark open`, then run `dataset init` again)"));
    let text = std::fs::read_to_string(&manifest).expect("read");
    let line = text
        .lines()
        .position(|l| l.contains("\"id\": \"Suturing_C001\""))
        .expect("line")
        + 1;
    assert_eq!(findings[0].line, line);
}

#[test]
fn check_names_file_and_line_for_every_problem() {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::write(dir.path().join("a.bag"), b"x").expect("write");
    std::fs::write(dir.path().join("a.x.annotation.json"), b"{}").expect("write");
    // No `simulated` (defaults to false), a duplicate id, a missing file, an unknown skill, no annotations.
    let text = r#"{
  "format": "surgemark-dataset",
  "version": 1,
  "sessions": [
    { "id": "a", "file": "a.bag", "annotations": ["a.x.annotation.json"], "task": "t" },
    { "id": "a", "file": "a.bag", "annotations": ["a.x.annotation.json"], "task": "t" },
    { "id": "b", "file": "b.bag", "annotations": ["a.x.annotation.json"], "task": "t", "skill": "master" },
    { "id": "c", "file": "../c.bag", "task": "t" }
  ]
}
"#;
    std::fs::write(dir.path().join(MANIFEST_FILE), text).expect("write");
    let f: Vec<String> = dataset_init::check(dir.path())
        .iter()
        .map(|f| f.to_string())
        .collect();
    let m = dir.path().join(MANIFEST_FILE).display().to_string();
    assert_eq!(f.len(), 5, "{f:#?}");
    assert!(
        f[0].starts_with(&format!(
            "{m}:6: session \"a\": the id appears twice (first at line 5)"
        )),
        "{}",
        f[0]
    );
    assert!(
        f[1].starts_with(&format!("{m}:7: session \"b\": recording file"))
            && f[1].ends_with("b.bag does not exist"),
        "{}",
        f[1]
    );
    assert!(
        f[2].starts_with(&format!("{m}:7: session \"b\": unknown skill \"master\"")),
        "{}",
        f[2]
    );
    assert!(
        f[3].starts_with(&format!("{m}:8: session \"c\" has no annotations")),
        "{}",
        f[3]
    );
    assert!(
        f[4].contains(":8: session \"c\": recording path ../c.bag must be relative"),
        "{}",
        f[4]
    );
    // Without the bad entries the manifest (still without `simulated`) loads.
    let good = text.replace("    { \"id\": \"a\", \"file\": \"a.bag\", \"annotations\": [\"a.x.annotation.json\"], \"task\": \"t\" },\n    { \"id\": \"b\"", "    { \"id\": \"b\"");
    let good = good
        .split("    { \"id\": \"b\"")
        .next()
        .expect("head")
        .trim_end()
        .trim_end_matches(',')
        .to_string()
        + "\n  ]\n}\n";
    std::fs::write(dir.path().join(MANIFEST_FILE), &good).expect("write");
    assert!(dataset_init::check(dir.path()).is_empty(), "{good}");
    assert!(!Dataset::load(dir.path()).expect("loads").manifest.simulated);
    // Not JSON: the line of the error.
    std::fs::write(dir.path().join(MANIFEST_FILE), "{\n  \"format\": \n}").expect("write");
    let f = dataset_init::check(dir.path());
    assert_eq!(f[0].line, 3, "{f:?}");
}

#[test]
fn bad_csvs_and_empty_folders_are_errors_naming_file_and_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let csv = dir.path().join("m.csv");
    std::fs::write(&csv, "session,skill\na,E\nb,N\na,I\n").expect("write");
    let e = read_meta(&csv).unwrap_err().to_string();
    assert!(
        e.contains("m.csv:4: a second row for session \"a\" (the first is line 2)"),
        "{e}"
    );
    std::fs::write(&csv, "session,skill\na,master\n").expect("write");
    let e = read_meta(&csv).unwrap_err().to_string();
    assert!(e.contains("m.csv:2: unknown skill level \"master\""), "{e}");
    std::fs::write(&csv, "name,skill\na,E\n").expect("write");
    let e = read_meta(&csv).unwrap_err().to_string();
    assert!(e.contains("m.csv:1: no column names the session"), "{e}");
    let e = dataset_init::find_recordings(dir.path()).unwrap_err();
    assert!(matches!(e, InitError::NoRecordings { .. }));
    // A bad CSV stops init before anything is written.
    std::fs::copy(
        root().join("tests/fixtures/rosbag/dvrk_none.bag"),
        dir.path().join("a.bag"),
    )
    .expect("copy");
    assert!(init(dir.path(), Some(&csv), None, None, false).is_err());
    assert!(!dir.path().join(MANIFEST_FILE).exists());
}

#[test]
fn manifests_of_simulate_and_import_jigsaws_follow_the_schema() {
    let sim = tempfile::tempdir().expect("tempdir");
    surgemark::simulate::protocol::write_dataset(
        surgemark::simulate::protocol::Protocol::Sample,
        1,
        sim.path(),
        WriteOptions::default(),
    )
    .expect("simulate");
    assert_valid(&sim.path().join(MANIFEST_FILE));
    let out = tempfile::tempdir().expect("tempdir");
    surgemark::cli::import::import_jigsaws(
        &root().join("tests/fixtures/jigsaws/Suturing"),
        out.path(),
        None,
    )
    .expect("import jigsaws");
    assert_valid(&out.path().join(MANIFEST_FILE));
}
