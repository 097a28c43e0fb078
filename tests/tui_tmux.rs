//! End to end: the real binary in tmux on a session written as MCAP. Mark segments by keys, quit, check the
//! saved annotation file; and kill -9 it mid-editing, restart, and check that the journal restored every edit.
//!
//! Skips (with a message) when tmux is not installed; CI installs it. Each test has its own tmux server
//! (`-L <unique socket>`), polls `capture-pane` with timeouts instead of sleeping, and kills its server at the end.

use crate::tui_support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use surgemark::annotate::SURGEME_TRACK;
use surgemark::annotate::store::{self, LoadCheck};
use surgemark::session::mcap::write::{WriteOptions, write_session};

fn tmux_available() -> bool {
    Command::new("tmux")
        .arg("-V")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// A private tmux server, killed when dropped.
struct Tmux {
    socket: String,
}

impl Tmux {
    fn new(name: &str) -> Tmux {
        Tmux {
            socket: format!("surgemark-{name}-{}", std::process::id()),
        }
    }

    fn cmd(&self, args: &[&str]) -> std::process::Output {
        Command::new("tmux")
            .arg("-L")
            .arg(&self.socket)
            .args(args)
            .output()
            .expect("tmux runs")
    }

    /// Start a shell in a 120×40 window with a clean environment for surgemark.
    fn start(&self, session: &str, home: &Path) {
        let out = self.cmd(&[
            "-f",
            "/dev/null",
            "new-session",
            "-d",
            "-x",
            "120",
            "-y",
            "40",
            "-s",
            session,
            "-e",
            &format!("HOME={}", home.display()),
            "-e",
            &format!("XDG_CONFIG_HOME={}", home.join("config").display()),
            "-e",
            "NO_COLOR=",
            "sh",
        ]);
        assert!(
            out.status.success(),
            "tmux new-session: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// Type a literal string.
    fn type_text(&self, session: &str, text: &str) {
        assert!(
            self.cmd(&["send-keys", "-t", session, "-l", text])
                .status
                .success()
        );
    }

    /// Press named keys (tmux key names: Enter, Escape, S-Right, Home, C-s ...).
    fn keys(&self, session: &str, keys: &[&str]) {
        for k in keys {
            assert!(
                self.cmd(&["send-keys", "-t", session, k]).status.success(),
                "send {k}"
            );
        }
    }

    /// Press named keys with one tmux command, so that they reach the program in one read, as over a slow link.
    fn keys_at_once(&self, session: &str, keys: &[&str]) {
        let mut args = vec!["send-keys", "-t", session];
        args.extend_from_slice(keys);
        assert!(self.cmd(&args).status.success(), "send {keys:?}");
    }

    fn capture(&self, session: &str) -> String {
        String::from_utf8_lossy(&self.cmd(&["capture-pane", "-p", "-t", session]).stdout)
            .into_owned()
    }

    /// Poll the screen until `needle` shows, or fail with the last screen after `timeout`.
    fn wait_for_any(&self, session: &str, needles: &[&str], timeout: Duration) -> String {
        let start = Instant::now();
        loop {
            let screen = self.capture(session);
            if needles.iter().any(|n| screen.contains(n)) {
                return screen;
            }
            if start.elapsed() > timeout {
                panic!("timed out waiting for one of {needles:?}; screen:\n{screen}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn wait_for(&self, session: &str, needle: &str, timeout: Duration) -> String {
        let start = Instant::now();
        loop {
            let screen = self.capture(session);
            if screen.contains(needle) {
                return screen;
            }
            if start.elapsed() > timeout {
                panic!("timed out waiting for {needle:?}; screen:\n{screen}");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = self.cmd(&["kill-server"]);
    }
}

const TIMEOUT: Duration = Duration::from_secs(30);
/// Shown once a session is loaded (the time axis).
const LOADED: &str = "time s┼";
/// The mode tag once Escape has left template mode. crossterm (0.28 and 0.29 alike) reads an Escape that
/// arrives in one read with the next key's escape sequence as Escape followed by plain keys (under tmux's
/// default terminal Escape+End becomes Escape, `[`, `4`, `~`); `tui::escape` reassembles them, and
/// `escape_and_a_key_sequence_in_one_read_are_two_keys` checks it. The tests still wait for the tag so that a
/// key is never sent before the mode it is meant for.
const ESCAPED: &str = " NORMAL ";

/// Write a one-minute suturing trial (PSM1/PSM2 positions at 30 Hz) as MCAP.
fn write_trial(dir: &Path, id: &str) -> PathBuf {
    let s = tui_support::session(id, Some("suturing"), 60.0, 30.0, false);
    let path = dir.join(format!("{id}.mcap"));
    write_session(&s, &path, WriteOptions::default()).expect("write the MCAP");
    path
}

/// The shell command that runs surgemark on `session` and then prints its exit status.
fn open_command(session: &Path, annotator: &str, pidfile: &Path, extra: &str) -> String {
    format!(
        "sh -c 'echo $$ > {pid}; exec {bin} open {file} --annotator {annotator} {extra}'; echo EXITED:$?",
        pid = pidfile.display(),
        bin = env!("CARGO_BIN_EXE_surgemark"),
        file = session.display(),
    )
}

/// Start tmux session `name`, open `file` in the TUI as `annotator` in its pane "main", and wait until it has
/// loaded (the time axis is drawn).
fn open_loaded(name: &str, dir: &Path, file: &Path, annotator: &str) -> Tmux {
    let t = Tmux::new(name);
    t.start("main", dir);
    t.type_text("main", &open_command(file, annotator, &dir.join("pid"), ""));
    t.keys("main", &["Enter"]);
    t.wait_for("main", LOADED, TIMEOUT);
    t
}

/// Whether tmux is missing (then the test says it is skipped and returns).
fn skip_without_tmux() -> bool {
    let missing = !tmux_available();
    if missing {
        eprintln!(
            "SKIPPED: tmux is not installed (CI installs it; apt-get install tmux to run this test)"
        );
    }
    missing
}

/// V opens the video pane; the screen once `title` shows and the frame is drawn in more than 300 half-blocks
/// (tmux may be captured while the title is drawn and the picture not yet, so the count is waited for too).
fn open_video_pane(t: &Tmux, title: &str) -> String {
    t.keys("main", &["V"]);
    let start = Instant::now();
    loop {
        let screen = t.wait_for("main", title, TIMEOUT);
        let blocks = screen.matches(['▀', '▄']).count();
        if blocks > 300 {
            return screen;
        }
        assert!(
            start.elapsed() < TIMEOUT,
            "{blocks} half-blocks after {TIMEOUT:?}:\n{screen}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// From the first frame, playback until one of `frames` shows in the pane's title, then Escape and q.
fn play_from_start_and_quit(t: &Tmux, frames: &[&str]) {
    t.keys("main", &["Home"]);
    t.wait_for("main", "· #0 · 0.00 s", TIMEOUT);
    t.keys("main", &["p"]);
    let s = t.wait_for_any("main", frames, TIMEOUT);
    assert!(s.contains("PLAYBACK"), "{s}");
    t.keys("main", &["Escape"]);
    t.wait_for("main", ESCAPED, TIMEOUT);
    t.keys("main", &["q"]);
    t.wait_for("main", "EXITED:0", TIMEOUT);
}

/// `rel` (a path in the repository) copied into `dir`.
fn copy_in(dir: &Path, rel: &str) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join(rel);
    let file = dir.join(src.file_name().expect("a file name"));
    std::fs::copy(&src, &file).unwrap();
    file
}

fn segments(path: &Path) -> Vec<(i64, i64, String)> {
    let l = store::load(
        path,
        &LoadCheck {
            session_hash: None,
            vocabularies: None,
        },
    )
    .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    l.annotation
        .track(SURGEME_TRACK)
        .expect("surgeme track")
        .segments
        .iter()
        .map(|s| (s.start_ns, s.end_ns, s.label.clone()))
        .collect()
}

#[test]
fn mark_segments_in_template_mode_quit_and_find_them_saved() {
    if skip_without_tmux() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let file = write_trial(dir.path(), "Suturing_E2E");
    let t = open_loaded("mark", dir.path(), &file, "e2e");

    // Template mode: a mark at the start, then one every ten columns: G2 G3 G6 G4.
    t.keys("main", &["t"]);
    t.wait_for("main", "TEMPLATE suturing", TIMEOUT);
    t.keys("main", &["Home", "Enter"]);
    for (k, next) in ["G3 2/16", "G6 3/16", "G4 4/16", "G2 5/16"]
        .iter()
        .enumerate()
    {
        t.keys("main", &["S-Right", "Enter"]);
        let screen = t.wait_for("main", next, TIMEOUT);
        assert!(screen.contains("marked"), "mark {k}:\n{screen}");
    }
    // Leave template mode, add a segment by begin/end marks with a label key, undo and redo it.
    t.keys("main", &["Escape"]);
    t.wait_for("main", ESCAPED, TIMEOUT);
    t.keys("main", &["End", "S-Left", "S-Left"]);
    t.type_text("main", "[");
    t.keys("main", &["S-Right"]);
    t.type_text("main", "8]");
    t.wait_for("main", "added G8", TIMEOUT);
    t.type_text("main", "u");
    t.wait_for("main", "undone", TIMEOUT);
    t.keys("main", &["C-r"]);
    t.wait_for("main", "redone", TIMEOUT);
    t.type_text("main", "q");
    // The typed command line itself contains "EXITED:", and it is back on screen as soon as the terminal is
    // restored, before the process has exited: wait for the status line the shell prints after the exit.
    let screen = t.wait_for_any(
        "main",
        &["EXITED:0", "EXITED:1", "EXITED:2", "EXITED:101"],
        TIMEOUT,
    );
    assert!(screen.contains("EXITED:0"), "{screen}");
    // The terminal was given back: the shell's screen, not the TUI's, is showing.
    assert!(!screen.contains("NORMAL"), "{screen}");

    let saved = segments(&dir.path().join("Suturing_E2E.e2e.annotation.json"));
    let labels: Vec<&str> = saved.iter().map(|s| s.2.as_str()).collect();
    assert_eq!(labels, ["G2", "G3", "G6", "G4", "G8"], "{saved:?}");
    // Template segments are contiguous and of equal length (ten columns each).
    for w in saved[..4].windows(2) {
        assert_eq!(w[0].1, w[1].0);
    }
    let len0 = saved[0].1 - saved[0].0;
    assert!(
        saved[..4].iter().all(|s| (s.1 - s.0 - len0).abs() <= 1),
        "{saved:?}"
    );
    assert!(
        len0 > 4_000_000_000 && len0 < 7_000_000_000,
        "ten columns of a 60 s view: {len0}"
    );
}

#[test]
fn kill_9_mid_editing_then_the_journal_restores_every_edit() {
    if skip_without_tmux() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let file = write_trial(dir.path(), "Suturing_Crash");
    let pidfile = dir.path().join("pid");
    let ann = dir.path().join("Suturing_Crash.crash.annotation.json");
    let t = Tmux::new("crash");
    t.start("first", dir.path());
    // Autosave would only write after ten minutes: everything after Ctrl-s lives in the journal alone.
    t.type_text(
        "first",
        &open_command(&file, "crash", &pidfile, "--save-delay-ms 600000"),
    );
    t.keys("first", &["Enter"]);
    t.wait_for("first", LOADED, TIMEOUT);
    t.keys(
        "first",
        &["t", "Home", "Enter", "S-Right", "Enter", "S-Right", "Enter"],
    );
    t.wait_for("first", "G6 3/16", TIMEOUT);
    t.keys("first", &["C-s"]);
    t.wait_for("first", "● saved", TIMEOUT);
    let before_crash = segments(&ann);
    assert_eq!(before_crash.len(), 2);
    // Three more edits, then an undo and another edit: all only in the journal.
    t.keys(
        "first",
        &["S-Right", "Enter", "S-Right", "Enter", "S-Right", "Enter"],
    );
    t.wait_for("first", "G3 6/16", TIMEOUT);
    t.type_text("first", "u");
    t.wait_for("first", "undone", TIMEOUT);
    t.keys("first", &["Escape"]);
    t.wait_for("first", ESCAPED, TIMEOUT);
    t.keys("first", &["Home", "Right", "Right"]);
    t.type_text("first", "s");
    t.wait_for("first", "split surgemes", TIMEOUT);
    let screen = t.capture("first");
    assert!(
        screen.contains("saving…"),
        "the edits are not in the file yet:\n{screen}"
    );

    let pid = std::fs::read_to_string(&pidfile)
        .unwrap()
        .trim()
        .to_string();
    let killed = Command::new("kill").args(["-9", &pid]).status().unwrap();
    assert!(killed.success());
    t.wait_for("first", "EXITED:137", TIMEOUT);
    assert_eq!(
        segments(&ann),
        before_crash,
        "the file still holds only the saved state"
    );

    // Restart in a fresh terminal: the journal is replayed and the status bar says so.
    t.start("second", dir.path());
    t.type_text("second", &open_command(&file, "crash", &pidfile, ""));
    t.keys("second", &["Enter"]);
    let screen = t.wait_for("second", "restored 5 edits from the journal", TIMEOUT);
    assert!(screen.contains("NORMAL"), "{screen}");
    t.type_text("second", "q");
    t.wait_for("second", "EXITED:0", TIMEOUT);

    let after = segments(&ann);
    let labels: Vec<&str> = after.iter().map(|s| s.2.as_str()).collect();
    // G2 split in two, G3, G6, G4 (the undone fifth mark is gone).
    assert_eq!(labels, ["G2", "G2", "G3", "G6", "G4"], "{after:?}");
    assert_eq!(after[0].1, after[1].0);
    assert_eq!(
        (after[0].0, after[1].1),
        (before_crash[0].0, before_crash[0].1)
    );
}

#[test]
fn escape_and_a_key_sequence_in_one_read_are_two_keys() {
    if skip_without_tmux() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let file = write_trial(dir.path(), "Suturing_Esc");
    let t = open_loaded("esc", dir.path(), &file, "esc");
    // Escape then End (`\x1b[4~` under tmux) in one write, three times: crossterm alone reads each as Escape,
    // `[` (begin mark), `4`, `~`; the input thread must give Escape and End.
    for _ in 0..3 {
        t.keys_at_once("main", &["Escape", "End"]);
        t.keys_at_once("main", &["Escape", "Home"]);
    }
    t.type_text("main", "]");
    let screen = t.wait_for("main", "no begin mark", TIMEOUT);
    assert!(!screen.contains("begin mark at"), "{screen}");
    t.type_text("main", "q");
    let screen = t.wait_for_any(
        "main",
        &["EXITED:0", "EXITED:1", "EXITED:2", "EXITED:101"],
        TIMEOUT,
    );
    assert!(screen.contains("EXITED:0"), "{screen}");
}

/// The video pane in a real terminal (tmux: half-blocks): V opens it on a recording with a camera topic
/// (tests/fixtures/images/long_jpeg.mcap, written by Python `mcap` + Pillow), the frame follows the cursor,
/// playback moves it on, and q quits cleanly.
#[test]
fn the_video_pane_follows_the_cursor_and_playback() {
    if skip_without_tmux() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let file = copy_in(dir.path(), "tests/fixtures/images/long_jpeg.mcap");
    let t = open_loaded("video", dir.path(), &file, "e2e");
    open_video_pane(&t, "/endoscope/left/compressed · #0 · 0.00 s");
    // End: the last frame.
    t.keys("main", &["End"]);
    t.wait_for("main", "· #299 · 9.97 s", TIMEOUT);
    // Playback from the start: the frame number moves on by itself.
    play_from_start_and_quit(
        &t,
        &["· #3", "· #4", "· #5", "· #6", "· #7", "· #8", "· #9"],
    );
}

/// The video pane on a sample session (its simulated endoscope view, /endoscope/left/image_raw/compressed, 10 Hz
/// JPEG): V opens it with the first frame in half-blocks, End shows the last frame, C lists the camera in the
/// cameras picker, playback moves the frame on, and q quits cleanly.
#[test]
fn the_video_pane_shows_a_sample_sessions_simulated_endoscope() {
    if skip_without_tmux() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let file = copy_in(dir.path(), "sample_sessions/suturing/suturing_E1_001.mcap");
    let t = open_loaded("simcam", dir.path(), &file, "e2e");
    let screen = open_video_pane(&t, "· #0 · 0.00 s");
    assert!(screen.contains("/endoscope/left"), "{screen}");
    // The last of its 841 frames (10 Hz over 84.07 s).
    t.keys("main", &["End"]);
    t.wait_for("main", "· #840 · 84.00 s", TIMEOUT);
    // The cameras picker lists the stream with its frames and rate; Esc closes it.
    t.keys("main", &["C"]);
    t.wait_for(
        "main",
        "/endoscope/left/image_raw/compressed 841 frames · 10.0 Hz",
        TIMEOUT,
    );
    t.keys("main", &["Escape"]);
    play_from_start_and_quit(&t, &["· #2 ", "· #3 ", "· #4 ", "· #5 ", "· #6 "]);
}

/// The sample sessions' suturing trials with a manifest of their own, in `dir`.
fn suturing_dataset(dir: &Path) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_sessions");
    let text = std::fs::read_to_string(root.join("manifest.json")).unwrap();
    let mut m: serde_json::Value = serde_json::from_str(&text).unwrap();
    let sessions = m["sessions"].as_array_mut().unwrap();
    sessions.retain(|s| s["task"] == "suturing");
    std::fs::create_dir_all(dir.join("suturing")).unwrap();
    for s in sessions.iter() {
        let mut files = vec![s["file"].as_str().unwrap().to_string()];
        files.extend(
            s["annotations"]
                .as_array()
                .unwrap()
                .iter()
                .map(|a| a.as_str().unwrap().to_string()),
        );
        for f in files {
            std::fs::copy(root.join(&f), dir.join(&f)).unwrap();
        }
    }
    std::fs::write(dir.join("manifest.json"), m.to_string()).unwrap();
    dir.join("suturing").join("suturing_E1_002.mcap")
}

/// The row of the automatic surgeme track on the screen.
fn auto_row(screen: &str) -> String {
    screen
        .lines()
        .find(|l| l.starts_with("surgemes (a"))
        .unwrap_or_else(|| panic!("no automatic track row:\n{screen}"))
        .to_string()
}

/// Labels drawn on a track row (`▏G2 61%` → G2; disagreement marks `×` may follow a label).
fn row_labels(row: &str) -> Vec<String> {
    let mut out: Vec<String> = row
        .split('▏')
        .skip(1)
        .map(|p| {
            p.chars()
                .take_while(|c| c.is_ascii_alphanumeric())
                .collect()
        })
        .collect();
    out.dedup();
    out
}

#[test]
fn taps_complete_the_track_undo_restores_it_and_the_list_suggests_a_session() {
    if skip_without_tmux() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let file = suturing_dataset(dir.path());
    let t = open_loaded("taps", dir.path(), &file, "tapper");
    // R: retrain everything; the held-out automatic tracks follow in their own job.
    t.keys("main", &["R"]);
    let long = Duration::from_secs(240);
    let screen = t.wait_for("main", "held-out automatic tracks", long);
    let free = row_labels(&auto_row(&screen));
    assert!(
        free.len() >= 3,
        "a decoded suturing trial: {free:?}\n{screen}"
    );
    assert!(auto_row(&screen).contains('%'), "confidences: {screen}");
    // g u: the least confident automatic segment.
    t.keys("main", &["g", "u"]);
    t.wait_for("main", "least confident 1/", TIMEOUT);
    // Tap mode: one tap of G2 at the start is one segment over the whole trial, a tap of G3 later a
    // second; the edges come from the model.
    t.keys("main", &["g", "t"]);
    t.wait_for("main", "NORMAL · TAP", TIMEOUT);
    t.keys("main", &["Home", "2"]);
    let s = t.wait_for("main", "1 taps; the model places the edges", TIMEOUT);
    assert_eq!(row_labels(&auto_row(&s)), ["G2"], "{s}");
    // The middle of the trial: from the end, 50 columns back.
    t.keys("main", &["End"]);
    for _ in 0..5 {
        t.keys("main", &["S-Left"]);
    }
    t.keys("main", &["3"]);
    let s = t.wait_for("main", "2 taps;", TIMEOUT);
    assert_eq!(row_labels(&auto_row(&s)), ["G2", "G3"], "{s}");
    // Undo twice: back to no taps, and the job's own track is back.
    t.keys("main", &["u"]);
    t.wait_for("main", "undone", TIMEOUT);
    let s = t.capture("main");
    assert_eq!(row_labels(&auto_row(&s)), ["G2"], "{s}");
    t.keys("main", &["u"]);
    std::thread::sleep(Duration::from_millis(300));
    let s = t.capture("main");
    assert_eq!(row_labels(&auto_row(&s)), free, "{s}");
    let job_row = auto_row(&s);
    // Fix a boundary: out of tap mode, accept the automatic segment under the cursor and move its
    // edge by a coarse step; the automatic track re-decodes around the corrected segment (its
    // neighbour moves with it), and two undos bring the job's own track back, cell for cell.
    t.keys("main", &["g", "t"]);
    t.wait_for("main", "tap mode off", TIMEOUT);
    t.keys("main", &["a"]);
    t.wait_for("main", "into surgemes (u undoes)", TIMEOUT);
    t.keys("main", &["n", ">", ">"]);
    std::thread::sleep(Duration::from_millis(500));
    let s = t.capture("main");
    let fixed = auto_row(&s);
    assert_ne!(
        fixed, job_row,
        "the neighbours follow the corrected edge:\n{s}"
    );
    t.keys("main", &["u", "u", "u"]);
    std::thread::sleep(Duration::from_millis(500));
    let s = t.capture("main");
    assert_eq!(auto_row(&s), job_row, "undo restores the job's track:\n{s}");
    // The session list: state, labelled share, confidence; s sorts by most useful next.
    t.keys("main", &["S"]);
    let s = t.wait_for("main", "· next: suturing_", TIMEOUT);
    assert!(s.contains("automatic") || s.contains("manual"), "{s}");
    t.keys("main", &["s"]);
    t.wait_for("main", "most useful first", TIMEOUT);
    // Escape (back to the session) and q in one read are Alt+q, which is not bound: wait for the mode tag.
    t.keys("main", &["Escape"]);
    t.wait_for("main", ESCAPED, TIMEOUT);
    t.keys("main", &["q"]);
    t.wait_for("main", "EXITED:0", TIMEOUT);
}

#[test]
fn a_folder_without_manifest_gets_one_by_key_then_retrains_and_says_how_it_holds_out() {
    if skip_without_tmux() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("recordings");
    std::fs::create_dir_all(&rec).unwrap();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("sample_sessions/suturing");
    for id in ["suturing_E1_001", "suturing_E1_002", "suturing_I1_001"] {
        for ext in [".mcap", ".simulator.annotation.json"] {
            std::fs::copy(
                src.join(format!("{id}{ext}")),
                rec.join(format!("{id}{ext}")),
            )
            .unwrap();
        }
    }
    let t = Tmux::new("init");
    t.start("main", dir.path());
    t.type_text(
        "main",
        &open_command(&rec, "tester", &dir.path().join("pid"), ""),
    );
    t.keys("main", &["Enter"]);
    t.wait_for("main", "suturing_I1_001", TIMEOUT);
    // R before there is a manifest: the answer says which key makes one.
    t.keys("main", &["Enter"]);
    t.wait_for("main", LOADED, TIMEOUT);
    t.keys("main", &["R"]);
    t.wait_for("main", "I writes one", TIMEOUT);
    assert!(!rec.join("manifest.json").exists());
    t.keys("main", &["I"]);
    t.wait_for("main", "3 sessions, 3 annotated", TIMEOUT);
    assert!(rec.join("manifest.json").is_file());
    t.keys("main", &["R"]);
    t.wait_for(
        "main",
        "held-out automatic tracks",
        Duration::from_secs(240),
    );
    t.keys("main", &["v"]);
    let s = t.wait_for("main", "held out: leave-one-session-out", TIMEOUT);
    assert!(s.contains("(no surgeons in manifest)"), "{s}");
    t.keys("main", &["q"]);
    t.wait_for("main", "EXITED:0", TIMEOUT);
}
