//! Channel maps (`session::channel_map`): the committed example loads; each bad input gives its one known error
//! naming the file and line; a recording with a lab's own topic names, read through the example map, gives the
//! same features as the same data under the CRTK names.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use surgemark::cli::dataset::init;
use surgemark::pipeline::features::{extract, gmr_groups, segmentation_groups};
use surgemark::session::channel_map::{ChannelMap, FieldSpec};
use surgemark::session::dataset::{Dataset, load_dataset};
use surgemark::session::dataset_init::{self, InitError};
use surgemark::session::groups::{find_groups, find_groups_with};
use surgemark::session::mcap::{WriteOptions, write_session};
use surgemark::session::{Arm, Group, Session, load_session};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn example() -> PathBuf {
    root().join("channel_maps/example_lab.toml")
}

fn parse(text: &str) -> Result<ChannelMap, String> {
    ChannelMap::parse(text, Path::new("lab.toml")).map_err(|e| e.to_string())
}

#[test]
fn the_example_map_loads_with_every_entry() {
    let m = ChannelMap::load(&example()).expect("the example channel map loads");
    assert!(m.builtin);
    assert_eq!(m.entries.len(), 10);
    let e = m.entry(Arm::PSM1, Group::Position).expect("PSM1 position");
    assert_eq!(e.topic, "/lab/psm_left/tool_pose");
    assert_eq!(e.fields, FieldSpec::Field("pose.position".into()));
    assert_eq!(e.line, 14);
    let j = m.entry(Arm::PSM1, Group::Jaw).expect("PSM1 jaw");
    assert_eq!(j.fields, FieldSpec::Field("position jaw".into()));
    let v = m
        .entry(Arm::PSM2, Group::LinearVelocity)
        .expect("PSM2 linear velocity");
    assert_eq!(
        v.fields,
        FieldSpec::Channels(vec![
            "twist.linear.x".into(),
            "twist.linear.y".into(),
            "twist.linear.z".into()
        ])
    );
    let g = m.entry(Arm::PSM2, Group::Jaw).expect("PSM2 jaw");
    assert_eq!(
        (g.topic.as_str(), &g.fields),
        ("/lab/psm_right/grip", &FieldSpec::Field("data".into()))
    );
    assert!(m.entry(Arm::MTML, Group::Position).is_none());
}

#[test]
fn bad_maps_name_file_and_line() {
    let cases: &[(&str, &str)] = &[
        (
            "[PSM1]\nposition = \"/a/pose pose.position\"\nvelocity = \"/a/twist twist.linear\"\n",
            "lab.toml:3: [PSM1] \"velocity\": unknown group (position, orientation, linear_velocity",
        ),
        (
            "\n[PSM9]\nposition = \"/a/pose pose.position\"\n",
            "lab.toml:2: unknown arm [PSM9]",
        ),
        (
            "[PSM1]\njaw = \"/a/jaw\"\n",
            "lab.toml:2: [PSM1] \"jaw\": bad field syntax \"/a/jaw\": no field after the topic",
        ),
        (
            "[PSM2]\n\nposition = \"/a/pose pose..position\"\n",
            "lab.toml:3: [PSM2] \"position\": bad field syntax \"pose..position\"",
        ),
        (
            "[PSM1]\nposition = \"a/pose pose.position\"\n",
            "lab.toml:2: [PSM1] \"position\": bad topic \"a/pose\"",
        ),
        (
            "[PSM1]\nposition = { topic = \"/a/p\", channels = [\"x\", \"y\"] }\n",
            "lab.toml:2: [PSM1] \"position\": 2 channels given, a position takes 3",
        ),
        (
            "[PSM1]\nposition = 3\n",
            "lab.toml:2: [PSM1] \"position\": bad field syntax: write \"TOPIC FIELD\"",
        ),
        (
            "[PSM1]\nposition = \"/a/p pose.position\"\nposition = \"/a/q pose.position\"\n",
            "lab.toml:3: not a valid channel map",
        ),
        (
            "[meta]\nbuiltin = \"yes\"\n",
            "lab.toml:2: [meta] builtin must be true or false",
        ),
    ];
    for (text, want) in cases {
        let e = parse(text).expect_err(text);
        assert!(e.starts_with(want), "{text:?}\n got: {e}\nwant: {want}");
        assert_eq!(e.lines().count(), 1, "one error for {text:?}: {e}");
    }
    // Every problem in one pass, in line order.
    let e = parse("[PSM1]\nspeed = \"/a b\"\n[XYZ]\n").unwrap_err();
    assert_eq!(e.lines().count(), 2, "{e}");
    assert!(
        e.lines()
            .next()
            .unwrap()
            .starts_with("lab.toml:1: unknown arm [XYZ]")
            || e.lines().next().unwrap().starts_with("lab.toml:2:"),
        "{e}"
    );
    // An unreadable file names itself.
    let e = ChannelMap::load(Path::new("/no/such/map.toml"))
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("/no/such/map.toml: cannot read the channel map"),
        "{e}"
    );
}

/// A folder with the two dVRK fixture bags (`/PSM1/measured_cp`, ...).
fn bag_folder() -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("tempdir");
    for (src, dst) in [("dvrk_none.bag", "a.bag"), ("dvrk_lz4.bag", "b.bag")] {
        std::fs::copy(
            root().join("tests/fixtures/rosbag").join(src),
            dir.path().join(dst),
        )
        .expect("copy");
    }
    dir
}

#[test]
fn a_map_naming_a_topic_no_recording_has_is_an_error_with_its_line() {
    let dir = bag_folder();
    let map = dir.path().join("lab.toml");
    std::fs::write(
        &map,
        "[PSM1]\nposition = \"/PSM1/measured_cp pose.position\"\n\njaw = \"/lab/left/grip data\"\n",
    )
    .expect("write");
    let e = init(dir.path(), None, None, Some(&map), false)
        .unwrap_err()
        .to_string();
    let want = format!(
        "{}:4: [PSM1] jaw: no recording in the folder has the topic /lab/left/grip (their topics: /PSM1/jaw/measured_js, /PSM1/measured_cp",
        map.display()
    );
    assert!(e.starts_with(&want), "{e}");
    assert_eq!(e.lines().count(), 1, "{e}");
    // Nothing was written.
    assert!(!dir.path().join("manifest.json").exists());

    // A topic that is there but without the field named.
    std::fs::write(
        &map,
        "[PSM1]\nposition = \"/PSM1/measured_cp pose.place\"\n",
    )
    .expect("write");
    let m = ChannelMap::load(&map).expect("parses");
    let recs = dataset_init::find_recordings(dir.path()).expect("recordings");
    let Err(InitError::ChannelMap(errs)) = dataset_init::check_channel_map(&m, &recs) else {
        panic!("a field the topic lacks is an error");
    };
    let e = errs.to_string();
    assert!(
        e.starts_with(&format!(
            "{}:2: [PSM1] position: /PSM1/measured_cp has no position channels pose.place (its channels: pose.position.x",
            map.display()
        )),
        "{e}"
    );

    // A good map goes into the manifest; `dataset check` checks it again and finds the topic gone.
    std::fs::write(
        &map,
        "[PSM1]\nposition = \"/PSM1/measured_cp pose.position\"\n",
    )
    .expect("write");
    let report = init(dir.path(), None, None, Some(&map), false).expect("init");
    assert!(
        report.contains("channel map lab.toml: 1 entries"),
        "{report}"
    );
    let ds = Dataset::load(dir.path()).expect("the manifest loads");
    assert_eq!(ds.manifest.channel_map, Some(PathBuf::from("lab.toml")));
    // The manifest with its channel_map follows the committed JSON Schema.
    let schema: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(root().join("docs/manifest.schema.json")).expect("schema"),
    )
    .expect("JSON");
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("manifest.json")).expect("manifest"),
    )
    .expect("JSON");
    let v = jsonschema::validator_for(&schema).expect("a valid schema");
    let errors: Vec<String> = v.iter_errors(&manifest).map(|e| e.to_string()).collect();
    assert!(errors.is_empty(), "{errors:?}");
    assert_eq!(manifest["channel_map"], "lab.toml");
    std::fs::write(
        &map,
        "[PSM1]\nposition = \"/PSM1/measured_cp pose.position\"\njaw = \"/gone jaw\"\n",
    )
    .expect("write");
    let findings = dataset_init::check(dir.path());
    assert_eq!(findings.len(), 3, "{findings:?}");
    let map_findings: Vec<String> = findings
        .iter()
        .filter(|f| f.file == map)
        .map(|f| f.to_string())
        .collect();
    assert_eq!(map_findings.len(), 1, "{findings:?}");
    assert!(
        map_findings[0].contains(":3: [PSM1] jaw: no recording in the folder has the topic /gone"),
        "{map_findings:?}"
    );
}

/// The topic a lab records each CRTK topic of the sample session under (see the example map).
fn lab_topic(crtk: &str) -> Option<&'static str> {
    Some(match crtk {
        "/PSM1/measured_cp" => "/lab/psm_left/tool_pose",
        "/PSM1/measured_cv" => "/lab/psm_left/tool_twist",
        "/PSM1/jaw/measured_js" => "/lab/psm_left/jaw",
        "/PSM2/measured_cp" => "/lab/psm_right/tool_pose",
        "/PSM2/measured_cv" => "/lab/psm_right/tool_twist",
        "/PSM2/jaw/measured_js" => "/lab/psm_right/grip",
        _ => return None,
    })
}

/// A sample session without its images, written twice by surgemark's own MCAP writer: under the CRTK names, and
/// under the example lab's names (the right jaw as a single `data` channel, a std_msgs/Float64-like message).
fn write_pair(dir: &Path) -> (PathBuf, PathBuf) {
    let src = root().join("sample_sessions/suturing/suturing_E1_001.mcap");
    let mut crtk: Session = load_session(&src).expect("the sample session loads");
    crtk.images.clear();
    let mut lab = crtk.clone();
    for s in &mut lab.streams {
        if let Some(t) = lab_topic(&s.topic) {
            if t == "/lab/psm_right/grip" {
                s.channels.retain(|c| c.name == "position jaw");
                s.channels[0].name = "data".into();
                s.schema.clear();
            }
            s.topic = t.to_string();
        }
    }
    for (d, s) in [("crtk", &crtk), ("lab", &lab)] {
        let folder = dir.join(d);
        std::fs::create_dir_all(&folder).expect("mkdir");
        write_session(s, &folder.join("trial_001.mcap"), WriteOptions::default())
            .expect("write the MCAP");
        std::fs::copy(
            src.with_file_name("suturing_E1_001.simulator.annotation.json"),
            folder.join("trial_001.simulator.annotation.json"),
        )
        .expect("copy the annotation");
    }
    (dir.join("crtk"), dir.join("lab"))
}

#[test]
fn lab_topic_names_through_the_example_map_give_the_crtk_features() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (crtk, lab) = write_pair(dir.path());
    // Without a map the lab recording has no PSM groups at all: the features cannot be made.
    let raw = load_session(&lab.join("trial_001.mcap")).expect("loads");
    assert!(raw.group(Arm::PSM1, Group::Position).is_none());
    assert!(extract(&raw, &segmentation_groups()).is_err());
    assert_eq!(
        find_groups(&raw.streams)
            .iter()
            .filter(|g| g.arm == Arm::PSM1 || g.arm == Arm::PSM2)
            .count(),
        0
    );

    init(&crtk, None, Some("suturing"), None, false).expect("init, CRTK names");
    let report =
        init(&lab, None, Some("suturing"), Some(&example()), false).expect("init, lab names");
    assert!(
        report.contains("channel map example_lab.toml: 10 entries"),
        "{report}"
    );
    assert!(
        lab.join("example_lab.toml").is_file(),
        "copied beside the manifest"
    );
    let load =
        |d: &Path| load_dataset(d, None, &mut |_, _| ControlFlow::Continue(())).expect("loads");
    let a = load(&crtk);
    let b = load(&lab);
    let (a, b) = (&a.items[0].session, &b.items[0].session);
    // Every group of the CRTK recording is found in the lab's, with the same values.
    let labels = |s: &Session| -> Vec<String> { s.groups.iter().map(|g| g.label()).collect() };
    assert_eq!(labels(a), labels(b));
    assert_eq!(a.groups.len(), 20, "{:?}", labels(a));
    for groups in [segmentation_groups(), gmr_groups()] {
        let fa = extract(a, &groups).expect("CRTK features");
        let fb = extract(b, &groups).expect("lab features");
        assert_eq!(fa.times_ns, fb.times_ns);
        assert_eq!(fa.data, fb.data, "the same numbers, bit for bit");
        assert!(fa.data.rows() > 2000);
    }
    let fa = extract(a, &[(Arm::PSM2, Group::Orientation)]).expect("orientation");
    let fb = extract(b, &[(Arm::PSM2, Group::Orientation)]).expect("orientation");
    assert_eq!(fa.data, fb.data);
    // Where the features come from differs: the lab's topics.
    let fb = extract(b, &segmentation_groups()).expect("lab features");
    assert_eq!(fb.names[0], "/lab/psm_left/tool_pose/pose.position.x");
    assert!(
        fb.names.contains(&"/lab/psm_right/grip/data".to_string()),
        "{:?}",
        fb.names
    );
    // The map applied by hand gives the same groups as the dataset does.
    let m = ChannelMap::load(&example()).expect("loads");
    assert_eq!(find_groups_with(&raw.streams, &m), b.groups);
}

#[test]
fn the_builtin_map_turned_off_finds_only_the_entries() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (_, lab) = write_pair(dir.path());
    let raw = load_session(&lab.join("trial_001.mcap")).expect("loads");
    let mut m = ChannelMap::load(&example()).expect("loads");
    let with = find_groups_with(&raw.streams, &m);
    assert!(with.iter().any(|g| g.arm == Arm::MTML));
    m.builtin = false;
    let without = find_groups_with(&raw.streams, &m);
    assert_eq!(without.len(), 10);
    assert!(
        without
            .iter()
            .all(|g| g.arm == Arm::PSM1 || g.arm == Arm::PSM2)
    );
}
