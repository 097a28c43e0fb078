//! Crash test of the paths that write or read annotations besides editing (annotate_crash.rs has the
//! editor): a child process runs `import eaf`, `import labelstudio`, `import mcap`, `export mcap` or
//! first-look loading in a loop and is killed with SIGKILL at random moments, 30 times per path.
//! After every kill the annotation file parses and holds one whole state — the one before an import
//! or the one after it, never half of each — and so does what the journal replays (an import is one
//! journalled edit, `Edit::ReplaceTracks`); every backup parses; an exported MCAP is either absent
//! or complete with the annotation inside; and edits acknowledged by an editor that was loading a
//! recording (first look) all come back.
//!
//! The child is this test binary itself, run with `--ignored --exact import_crash::import_crash_child` and
//! `SURGEMARK_IMPORT_CRASH_DIR` / `SURGEMARK_IMPORT_CRASH_OP` set.

use crate::exchange_support;

use exchange_support::{MS, T0, bin, session_in};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;
use surgemark::annotate::store::{self, LoadCheck, OpenOptions, Workspace};
use surgemark::annotate::{Annotation, Edit, Segment, Track, TrackKind};
use surgemark::cli::import_eaf::import_eaf;
use surgemark::cli::labelstudio::import_labelstudio;
use surgemark::cli::mcap_annotation::{export_mcap, import_mcap};
use surgemark::session::{load_first, load_session};

const DIR: &str = "SURGEMARK_IMPORT_CRASH_DIR";
const OP: &str = "SURGEMARK_IMPORT_CRASH_OP";
/// Annotator of the embedded annotations (and so of what `import mcap` writes).
const SOURCE: &str = "x";
/// Annotator the other imports write, and the editor's.
const TARGET: &str = "crash";
const ROUNDS: usize = 30;

fn session(dir: &Path) -> PathBuf {
    dir.join("data/trial.mcap")
}

/// Two different annotations to import, as `(name, tracks)`.
fn versions(hash: &str) -> [Annotation; 2] {
    let seg = |a: i64, b: i64, l: &str| Segment::new(T0 + a * MS, T0 + b * MS, l);
    let mut a = Annotation::new("trial", hash, SOURCE);
    let mut s = Track::new("surgemes", TrackKind::Surgeme, "jigsaws");
    s.segments = vec![
        seg(0, 1500, "G1"),
        seg(1500, 4000, "G5"),
        seg(4000, 9000, "G8"),
    ];
    let mut f = Track::new("force_states", TrackKind::ForceState, "force_states");
    f.segments = vec![seg(100, 800, "idle"), seg(800, 5000, "interaction")];
    a.tracks = vec![s, f];
    let mut b = Annotation::new("trial", hash, SOURCE);
    let mut s = Track::new("surgemes", TrackKind::Surgeme, "jigsaws");
    s.segments = vec![seg(200, 700, "G2"), seg(9000, 15_000, "G3")];
    let mut n = Track::new("notes", TrackKind::Free, "");
    n.segments = vec![seg(300, 400, "needle dropped")];
    b.tracks = vec![s, n];
    [a, b]
}

fn run_ok(c: &mut assert_cmd::Command) {
    let out = c.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// The sources of both versions for `op` under `dir/src`, written by the CLI's own exporters.
fn prepare(dir: &Path, op: &str) {
    std::fs::create_dir_all(dir.join("data")).unwrap();
    std::fs::create_dir_all(dir.join("src")).unwrap();
    let (path, s) = session_in(&dir.join("data"), "trial");
    let x = store::annotation_path(&path, SOURCE);
    for (k, v) in versions(&s.meta.content_hash).iter().enumerate() {
        let _ = std::fs::remove_file(&x);
        store::save(&x, v, 1, 0, 0).unwrap();
        let name = ["A", "B"][k];
        match op {
            "eaf" => run_ok(
                bin()
                    .args(["export", "annotations", "--format", "eaf"])
                    .arg(&x)
                    .arg("--out")
                    .arg(dir.join(format!("src/{name}.eaf"))),
            ),
            "labelstudio" => run_ok(
                bin()
                    .args(["export", "labelstudio"])
                    .arg(dir.join("data"))
                    .arg("--out")
                    .arg(dir.join(format!("src/{name}"))),
            ),
            "mcap" => run_ok(
                bin()
                    .args(["export", "mcap"])
                    .arg(&path)
                    .arg("--out")
                    .arg(dir.join(format!("src/{name}.mcap"))),
            ),
            _ => {}
        }
    }
    std::fs::remove_file(&x).unwrap();
    let _ = std::fs::remove_dir_all(dir.join("data/.backups"));
    if op == "first_look" {
        long_recording(&dir.join("data/long.mcap"));
    }
    if op == "export" {
        // The annotation exported over and over: version A as the target annotator's.
        let mut a = versions(&s.meta.content_hash)[0].clone();
        a.annotator = TARGET.into();
        store::save(&store::annotation_path(&path, TARGET), &a, 1, 0, 0).unwrap();
    }
}

/// Three minutes of a PSM pose at 100 Hz, uncompressed: several 1 MiB chunks, so the first look
/// reads part of it.
fn long_recording(path: &Path) {
    use surgemark::session::mcap::write::{Compression, WriteOptions, write_session};
    use surgemark::session::{Channel, Session, Stream};
    let n = 180 * 100;
    let mut st = Stream::new("/PSM1/measured_cp", "");
    st.timestamps = (0..n as i64).map(|i| T0 + i * 10 * MS).collect();
    for (c, name) in ["pose.position.x", "pose.position.y", "pose.position.z"]
        .iter()
        .enumerate()
    {
        st.channels.push(Channel {
            name: name.to_string(),
            values: (0..n).map(|i| (i as f64 * 0.01 + c as f64).sin()).collect(),
        });
    }
    let mut s = Session::default();
    s.streams.push(st);
    let opts = WriteOptions {
        compression: Compression::None,
        ..WriteOptions::default()
    };
    write_session(&s, path, opts).unwrap();
}

/// The annotation file a path's imports write.
fn target(dir: &Path, op: &str) -> PathBuf {
    store::annotation_path(&session(dir), if op == "mcap" { SOURCE } else { TARGET })
}

/// Run import `k` (version A for even k, B for odd) of `op`, in this process.
fn import(dir: &Path, op: &str, k: u64) {
    let name = ["A", "B"][(k % 2) as usize];
    let r = match op {
        "eaf" => import_eaf(
            &dir.join(format!("src/{name}.eaf")),
            &session(dir),
            TARGET,
            true,
        )
        .map(|_| ()),
        "labelstudio" => import_labelstudio(
            &dir.join(format!("src/{name}/tasks.json")),
            &dir.join("data"),
            TARGET,
            true,
        )
        .map(|_| ()),
        "mcap" => import_mcap(
            &dir.join(format!("src/{name}.mcap")),
            Some(&session(dir)),
            None,
            true,
        )
        .map(|_| ()),
        other => panic!("not an import: {other}"),
    };
    r.unwrap_or_else(|e| panic!("{op} import {k}: {e:#}"));
}

/// The `k`-th edit of the first-look editor: a 0.5 ms G1 at k ms (they never overlap).
fn edit(k: u64) -> Edit {
    let s = T0 + k as i64 * MS;
    Edit::Insert {
        track: "surgemes".into(),
        segment: Segment::new(s, s + MS / 2, "G1"),
    }
}

fn opts(hash: &str) -> OpenOptions<'static> {
    OpenOptions {
        session_hash: hash.into(),
        backups: 3,
        ..OpenOptions::default()
    }
}

#[test]
#[ignore = "the child process of kill_9_during_imports_exports_and_first_look_loses_nothing"]
fn import_crash_child() {
    let (Some(dir), Some(op)) = (std::env::var_os(DIR), std::env::var(OP).ok()) else {
        return;
    };
    let dir = PathBuf::from(dir);
    let out = std::io::stdout();
    let mut out = out.lock();
    writeln!(out, "\nstarted").unwrap();
    out.flush().unwrap();
    match op.as_str() {
        "eaf" | "labelstudio" | "mcap" => {
            for k in 0.. {
                import(&dir, &op, k);
                writeln!(out, "done {k}").unwrap();
                out.flush().unwrap();
            }
        }
        "export" => {
            for k in 0.. {
                export_mcap(&session(&dir), &dir.join("out.mcap"), Some(TARGET), true)
                    .unwrap_or_else(|e| panic!("export {k}: {e:#}"));
                writeln!(out, "done {k}").unwrap();
                out.flush().unwrap();
            }
        }
        "first_look" => {
            let s = load_session(&session(&dir)).unwrap();
            let (mut w, _) =
                Workspace::open(&session(&dir), TARGET, &opts(&s.meta.content_hash)).unwrap();
            loop {
                let k = w.seq() + 1;
                w.apply(edit(k)).unwrap();
                writeln!(out, "ack {}", w.seq()).unwrap();
                out.flush().unwrap();
                // What the TUI does while the edit sits in the journal: a recording loads, first
                // the opening window, then whole.
                let long = dir.join("data/long.mcap");
                let first = load_first(&long, 30_000_000_000)
                    .unwrap()
                    .expect("a long chunked file has a first look");
                assert!(!first.streams.is_empty());
                load_session(&long).unwrap();
                if k % 5 == 0 {
                    w.save().unwrap();
                }
            }
        }
        other => panic!("unknown op {other}"),
    }
}

fn tracks_of(p: &Path) -> Vec<Track> {
    store::load(p, &LoadCheck::default())
        .unwrap_or_else(|e| panic!("{} does not load: {e}", p.display()))
        .annotation
        .tracks
}

fn kill_rounds(dir: &Path, op: &str, seed: u64, mut after_kill: impl FnMut(usize, &[String])) {
    let exe = std::env::current_exe().unwrap();
    let child_test = crate::own_process::test_name(module_path!(), "import_crash_child");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for round in 0..ROUNDS {
        let mut child = Command::new(&exe)
            .args([
                "--ignored",
                "--exact",
                child_test.as_str(),
                "--nocapture",
                "--test-threads=1",
            ])
            .env(DIR, dir)
            .env(OP, op)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel::<String>();
        let reader = std::thread::spawn(move || {
            for l in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        let mut lines = Vec::new();
        let wait_for = |prefix: &str, lines: &mut Vec<String>| loop {
            match rx.recv_timeout(Duration::from_secs(30)) {
                Ok(l) => {
                    let hit = l.starts_with(prefix);
                    lines.push(l);
                    if hit {
                        break;
                    }
                }
                Err(e) => panic!("{op} round {round}: the child said nothing for 30 s ({e})"),
            }
        };
        // Kill points: at start-up (lock, recovery), and mostly in the middle of the work, a random
        // time after the child has finished one step.
        match rng.gen_range(0..100) {
            0..15 => std::thread::sleep(Duration::from_millis(rng.gen_range(0..10))),
            15..30 => wait_for("started", &mut lines),
            _ => {
                wait_for(
                    if op == "first_look" { "ack " } else { "done " },
                    &mut lines,
                );
                std::thread::sleep(Duration::from_millis(rng.gen_range(0..30)));
            }
        }
        child.kill().unwrap();
        let status = child.wait().unwrap();
        let mut err = String::new();
        if let Some(mut e) = child.stderr.take() {
            let _ = std::io::Read::read_to_string(&mut e, &mut err);
        }
        assert!(
            !err.contains("panicked"),
            "{op} round {round}: the child failed (not killed) with {status}:\n{err}"
        );
        reader.join().unwrap();
        let mut rest: Vec<String> = Vec::new();
        while let Ok(l) = rx.try_recv() {
            rest.push(l);
        }
        lines.extend(rest);
        after_kill(round, &lines);
    }
}

/// No `*.tmp` file of an interrupted atomic write is left next to the annotation once it is opened again.
fn no_temps(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .unwrap()
        .filter(|e| {
            let n = e
                .as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .into_owned();
            n.ends_with(".tmp") && n.contains("annotation")
        })
        .count()
}

fn importer(op: &str, seed: u64) {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    prepare(d, op);
    let hash = load_session(&session(d)).unwrap().meta.content_hash;
    let t = target(d, op);
    // The two states an import can leave: what importing A gives and what importing B gives.
    import(d, op, 0);
    let a = tracks_of(&t);
    import(d, op, 1);
    let b = tracks_of(&t);
    assert_ne!(a, b);
    let (mut done, mut rounds_with_imports) = (0usize, 0usize);
    kill_rounds(d, op, seed, |round, lines| {
        let finished: Vec<u64> = lines
            .iter()
            .filter_map(|l| l.strip_prefix("done ")?.parse().ok())
            .collect();
        done += finished.len();
        rounds_with_imports += usize::from(!finished.is_empty());
        // The file holds a whole version.
        let on_disk = tracks_of(&t);
        assert!(
            on_disk == a || on_disk == b,
            "{op} round {round}: the file holds neither version: {on_disk:?}"
        );
        // So does what an editor (or the next import) recovers from file + journal.
        let (w, r) = Workspace::open(
            &session(d),
            store::annotator_of(&t).as_deref().unwrap(),
            &opts(&hash),
        )
        .unwrap_or_else(|e| panic!("{op} round {round}: reopening fails: {e}"));
        let recovered = &w.annotation().tracks;
        assert!(
            *recovered == a || *recovered == b,
            "{op} round {round}: the journal replays half an import: {recovered:?}"
        );
        for warn in &r.warnings {
            assert!(
                matches!(warn, store::Warning::JournalTail { .. }),
                "{op} round {round}: {warn}"
            );
        }
        drop(w);
        for (_, p) in store::backups(&t) {
            let bt = tracks_of(&p);
            assert!(
                bt == a || bt == b,
                "{op} round {round}: backup {}",
                p.display()
            );
        }
        assert_eq!(no_temps(&d.join("data")), 0, "{op} round {round}");
    });
    assert!(
        // A guard that the kills landed among imports, not a property: on a loaded machine a
        // round finishes about one import before its kill, so half the rounds is the floor.
        rounds_with_imports >= ROUNDS / 2 && done >= ROUNDS / 2,
        "{op}: only {rounds_with_imports} rounds with {done} imports: the test did not exercise importing"
    );
    eprintln!("{op}: {ROUNDS} kills, {done} imports finished between them");
}

#[test]
fn kill_9_during_imports_exports_and_first_look_loses_nothing() {
    for (k, op) in ["eaf", "labelstudio", "mcap"].iter().enumerate() {
        importer(op, 2026 + k as u64);
    }

    // export mcap: the annotation is only read, so it stays byte for byte; the copy is written to a
    // temporary file and renamed, so out.mcap is absent or whole, with the annotation inside.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    prepare(d, "export");
    let ann = store::annotation_path(&session(d), TARGET);
    let before = std::fs::read(&ann).unwrap();
    let want = tracks_of(&ann);
    let mut done = 0usize;
    kill_rounds(d, "export", 7, |round, lines| {
        done += lines.iter().filter(|l| l.starts_with("done ")).count();
        assert_eq!(std::fs::read(&ann).unwrap(), before, "export round {round}");
        let out = d.join("out.mcap");
        if done > 0 {
            assert!(
                out.exists(),
                "export round {round}: a finished export vanished"
            );
        }
        if out.exists() {
            let s = load_session(&out)
                .unwrap_or_else(|e| panic!("export round {round}: out.mcap is torn: {e}"));
            assert_eq!(s.embedded_annotations.len(), 1, "export round {round}");
            assert_eq!(s.embedded_annotations[0].annotation.tracks, want);
            assert_eq!(s.streams.len(), 1);
        }
    });
    assert!(done >= ROUNDS, "only {done} exports finished");

    // First look: an editor with journalled edits loads recordings; every acknowledged edit survives.
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    prepare(d, "first_look");
    let hash = load_session(&session(d)).unwrap().meta.content_hash;
    let (mut last_ack, mut edits) = (0u64, 0u64);
    kill_rounds(d, "first_look", 11, |round, lines| {
        for l in lines {
            if let Some(v) = l.strip_prefix("ack ") {
                last_ack = v.parse().unwrap();
            }
        }
        let (w, r) = Workspace::open(&session(d), TARGET, &opts(&hash))
            .unwrap_or_else(|e| panic!("first look round {round}: reopening fails: {e}"));
        assert!(
            w.seq() >= last_ack && w.seq() <= last_ack + 1,
            "first look round {round}: recovered {} for acknowledged {last_ack}",
            w.seq()
        );
        let segs = &w.annotation().track("surgemes").unwrap().segments;
        let want: Vec<Segment> = (1..=w.seq())
            .map(|k| match edit(k) {
                Edit::Insert { segment, .. } => segment,
                _ => unreachable!(),
            })
            .collect();
        assert_eq!(segs, &want, "first look round {round}");
        for warn in &r.warnings {
            assert!(matches!(warn, store::Warning::JournalTail { .. }), "{warn}");
        }
        last_ack = w.seq();
        edits = w.seq();
    });
    assert!(edits > ROUNDS as u64, "only {edits} edits");
    eprintln!("first look: {ROUNDS} kills, {edits} edits recovered");
}
