//! Crash test: a child process edits and saves an annotation in a loop and is killed with SIGKILL at random
//! moments, 200 times. After every kill the annotation file parses and holds exactly the state of one of the
//! child's saves (the last acknowledged one or a newer one), and journal replay restores a state at least as new as
//! the last edit the child acknowledged (it prints `ack <seq>` after the journal fsync, `saved <seq>` after a save).
//!
//! The child is this test binary itself, run with `--ignored --exact annotate_crash::crash_child` and
//! `SURGEMARK_CRASH_DIR` set.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use surgemark::annotate::edit::{self, nearest_boundary};
use surgemark::annotate::store::{self, LoadCheck, OpenOptions, Workspace};
use surgemark::annotate::{Annotation, Edit, Neighbour, Segment};

const ENV: &str = "SURGEMARK_CRASH_DIR";
const ANNOTATOR: &str = "crash";
const TRACKS: [&str; 2] = ["surgemes", "force_states"];
const LABELS: [&str; 5] = ["G1", "G2", "G3", "idle", "free_motion"];

/// The k-th edit the child makes (1-based), a deterministic function of k and the current state: candidates are
/// drawn from an RNG seeded with k until one applies.
fn edit_for(k: u64, a: &Annotation) -> Edit {
    let mut rng = ChaCha8Rng::seed_from_u64(k);
    loop {
        let track = TRACKS[rng.gen_range(0..TRACKS.len())].to_string();
        let n = a.track(&track).map_or(0, |t| t.segments.len());
        let t_ns = rng.gen_range(0..10_000i64);
        let label = LABELS[rng.gen_range(0..LABELS.len())].to_string();
        let e = match rng.gen_range(0..if n > 25 { 9 } else { 7 }) {
            0 | 1 => Edit::Insert {
                track,
                segment: Segment::new(t_ns, t_ns + rng.gen_range(1..2_000), label),
            },
            2 => Edit::Split { track, at_ns: t_ns },
            3 => {
                let at_ns = a
                    .track(&track)
                    .and_then(|t| nearest_boundary(t, t_ns))
                    .unwrap_or(0);
                Edit::MoveBoundary {
                    track,
                    at_ns,
                    to_ns: at_ns + rng.gen_range(-300..300),
                }
            }
            4 => Edit::Relabel {
                track,
                index: rng.gen_range(0..n.max(1)),
                label,
            },
            5 => Edit::Merge {
                track,
                index: rng.gen_range(0..n.max(1)),
                with: if rng.r#gen() {
                    Neighbour::Previous
                } else {
                    Neighbour::Next
                },
            },
            _ => Edit::Delete {
                track,
                index: rng.gen_range(0..n.max(1)),
            },
        };
        if edit::plan(a, &e).is_ok() {
            return e;
        }
    }
}

fn session(dir: &Path) -> PathBuf {
    dir.join("Suturing_B001.mcap")
}

fn opts() -> OpenOptions<'static> {
    OpenOptions {
        session_hash: "feedface".into(),
        backups: 3,
        ..OpenOptions::default()
    }
}

#[test]
#[ignore = "the child process of kill_9_never_loses_a_saved_file_or_an_acknowledged_edit"]
fn crash_child() {
    let Some(dir) = std::env::var_os(ENV) else {
        return;
    };
    let (mut w, _) =
        Workspace::open(&session(Path::new(&dir)), ANNOTATOR, &opts()).expect("child opens");
    let out = std::io::stdout();
    let mut out = out.lock();
    // libtest has printed "test annotate_crash::crash_child ... " without a newline: start a fresh line.
    writeln!(out, "\nopen {}", w.seq()).expect("stdout");
    out.flush().expect("stdout");
    loop {
        let k = w.seq() + 1;
        let e = edit_for(k, w.annotation());
        w.apply(e)
            .expect("the planned edit applies and is journalled");
        writeln!(out, "ack {}", w.seq()).expect("stdout");
        out.flush().expect("stdout");
        if k % 4 == 0 {
            let s = w.save().expect("save");
            writeln!(out, "saved {}", s.journal_seq).expect("stdout");
            out.flush().expect("stdout");
        }
    }
}

/// Expected states: `states[n]` is the annotation after the child's first n edits.
struct Model {
    states: Vec<Annotation>,
}

impl Model {
    fn state(&mut self, n: u64) -> &Annotation {
        while self.states.len() as u64 <= n {
            let k = self.states.len() as u64;
            let mut a = self.states[k as usize - 1].clone();
            let e = edit_for(k, &a);
            edit::apply(&mut a, &e).expect("model edit applies");
            self.states.push(a);
        }
        &self.states[n as usize]
    }
}

#[test]
fn kill_9_never_loses_a_saved_file_or_an_acknowledged_edit() {
    let dir = tempfile::tempdir().unwrap();
    let exe = std::env::current_exe().unwrap();
    let child_test = crate::own_process::test_name(module_path!(), "crash_child");
    let path = store::annotation_path(&session(dir.path()), ANNOTATOR);
    let mut initial = Annotation::new("Suturing_B001", "feedface", ANNOTATOR);
    initial.tracks = store::default_tracks();
    let mut model = Model {
        states: vec![initial],
    };
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let (mut last_ack, mut last_saved, mut recovered_seq) = (0u64, 0u64, 0u64);
    let mut saw_edits_after_open = 0;
    let started = Instant::now();
    const KILLS: usize = 200;
    for round in 0..KILLS {
        let mut child = Command::new(&exe)
            .args([
                "--ignored",
                "--exact",
                child_test.as_str(),
                "--nocapture",
                "--test-threads=1",
            ])
            .env(ENV, dir.path())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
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
        // Wait for a line starting with `prefix` (the child is slow to start on a loaded machine).
        let wait_for = |prefix: &str, lines: &mut Vec<String>| loop {
            match rx.recv_timeout(Duration::from_secs(20)) {
                Ok(l) => {
                    let hit = l.starts_with(prefix);
                    lines.push(l);
                    if hit {
                        break;
                    }
                }
                Err(e) => panic!("round {round}: the child said nothing for 20 s ({e})"),
            }
        };
        // Kill points: during start-up and recovery; right after open (in the first append); mostly while editing
        // and saving, a random time after the first acknowledged edit.
        match rng.gen_range(0..100) {
            0..15 => std::thread::sleep(Duration::from_millis(rng.gen_range(0..10))),
            15..30 => wait_for("open ", &mut lines),
            _ => {
                wait_for("ack ", &mut lines);
                std::thread::sleep(Duration::from_millis(rng.gen_range(0..40)));
            }
        }
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();
        reader.join().unwrap();
        lines.extend(rx.try_iter());
        let mut acks_this_round = 0;
        for l in &lines {
            if let Some(v) = l.strip_prefix("ack ") {
                last_ack = v.parse().unwrap();
                acks_this_round += 1;
            } else if let Some(v) = l.strip_prefix("saved ") {
                last_saved = v.parse().unwrap();
            } else if let Some(v) = l.strip_prefix("open ") {
                let opened: u64 = v.parse().unwrap();
                assert_eq!(
                    opened, recovered_seq,
                    "round {round}: the child recovered what the parent did"
                );
            }
        }
        if acks_this_round > 0 {
            saw_edits_after_open += 1;
        }

        // The file parses and holds exactly the state of some save, no older than the last acknowledged save.
        if path.exists() {
            let l = store::load(&path, &LoadCheck::default()).unwrap_or_else(|e| {
                panic!("round {round}: the annotation file does not load: {e}")
            });
            assert!(
                l.journal_seq >= last_saved,
                "round {round}: file at {} < saved {last_saved}",
                l.journal_seq
            );
            assert_eq!(
                &l.annotation,
                model.state(l.journal_seq),
                "round {round}: file content is not a saved state"
            );
        } else {
            assert_eq!(last_saved, 0, "round {round}: the file vanished");
        }
        // Journal replay restores at least every acknowledged edit, and exactly the child's state at that point.
        let (w, r) = Workspace::open(&session(dir.path()), ANNOTATOR, &opts())
            .unwrap_or_else(|e| panic!("round {round}: reopening fails: {e}"));
        assert!(
            w.seq() >= last_ack,
            "round {round}: recovered {} < acknowledged {last_ack}",
            w.seq()
        );
        assert!(
            w.seq() <= last_ack + 1,
            "round {round}: more than one unacknowledged edit"
        );
        assert_eq!(
            w.annotation(),
            model.state(w.seq()),
            "round {round}: recovered state differs"
        );
        for warn in &r.warnings {
            // A torn last journal line is expected after a kill mid-append; nothing else is.
            assert!(
                matches!(warn, store::Warning::JournalTail { .. }),
                "round {round}: {warn}"
            );
        }
        recovered_seq = w.seq();
        last_ack = recovered_seq;
    }
    // The test must actually have exercised editing, saving and recovery.
    assert!(
        saw_edits_after_open >= KILLS * 6 / 10,
        "only {saw_edits_after_open} rounds got to edit"
    );
    assert!(
        last_saved > 0 && recovered_seq > 100,
        "saved {last_saved}, edits {recovered_seq}"
    );
    let backups = store::backups(&path);
    assert_eq!(backups.len(), 3);
    // Interrupted writes leave no temp files once the workspace has been opened again.
    let temps = std::fs::read_dir(dir.path())
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .ends_with(".tmp")
        })
        .count();
    assert_eq!(temps, 0);
    eprintln!(
        "{KILLS} kills, {recovered_seq} edits, last save {last_saved}, {:.1} s",
        started.elapsed().as_secs_f64()
    );
}
