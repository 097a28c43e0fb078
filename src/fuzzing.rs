//! Entry points of the coverage-guided fuzz targets (`fuzz/`, `docs/fuzzing.md`) and of the corpus replay test
//! (`tests/fuzz_corpus_replay.rs`).
//!
//! Each entry takes arbitrary bytes and drives one parser the way surgemark uses it on a file someone else wrote
//! or edited by hand. An entry must return — an error is a fine outcome — for every input; a panic, a hang or an
//! allocation beyond [`ALLOCATION_LIMIT`] is a finding. The entries live in the library (not in `fuzz/`) so that
//! CI replays the corpora through the very same code with a plain `cargo test`.

use crate::annotate::history::History;
use crate::annotate::jigsaws::{FrameClock, Transcription};
use crate::annotate::journal::{self, JournalOp};
use crate::annotate::model::Annotation;
use crate::annotate::store::{self, LoadCheck, default_tracks};
use crate::annotate::vocab::Vocabularies;
use crate::annotate::{eaf, labelstudio};
use crate::keymap::Keymap;
use crate::session::groups::find_groups;
use crate::session::jigsaws::{parse_kinematics, parse_meta};
use crate::session::mcap::cdr::{Columns, Program};
use crate::session::mcap::json::{JsonState, check_schema};
use crate::session::mcap::ros2msg::parse_schema;
use crate::session::mcap::{Source, read_mcap, write};
use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

/// What one input may make a parser allocate at most (peak live heap bytes above the level before the call):
/// `per_byte` times the input's length plus `fixed`. Checked by the fuzz targets' and the replay test's counting
/// allocator.
#[derive(Debug, Clone, Copy)]
pub struct AllocationLimit {
    pub per_byte: usize,
    pub fixed: usize,
}

/// The limit every target is held to: 64 bytes per input byte plus 64 MiB. A column store of f64 channels
/// decoded from a dense binary message may well be several times its input (every 1-byte CDR value becomes an
/// 8-byte f64 plus its timestamp); a parser trusting a length field it read is not bounded by any multiple.
pub const ALLOCATION_LIMIT: AllocationLimit = AllocationLimit {
    per_byte: 64,
    fixed: 64 << 20,
};

impl AllocationLimit {
    pub fn bytes_for(&self, input_len: usize) -> usize {
        input_len
            .saturating_mul(self.per_byte)
            .saturating_add(self.fixed)
    }
}

/// Heap bytes live now (allocations through [`CountingAlloc`]).
static LIVE: AtomicUsize = AtomicUsize::new(0);
/// An allocation that would take [`LIVE`] above this fails (`usize::MAX`: no limit).
static CEILING: AtomicUsize = AtomicUsize::new(usize::MAX);

/// The system allocator, counting live bytes so that [`run_limited`] can hold a call to [`ALLOCATION_LIMIT`].
/// The fuzz targets and the replay test install it as their `#[global_allocator]`. An allocation over the
/// limit returns null, which Rust turns into "memory allocation of N bytes failed" and an abort: a crash the
/// fuzzer records with its input.
pub struct CountingAlloc;

impl CountingAlloc {
    fn admit(size: usize) -> bool {
        let live = LIVE.fetch_add(size, Ordering::Relaxed).saturating_add(size);
        if live > CEILING.load(Ordering::Relaxed) {
            LIVE.fetch_sub(size, Ordering::Relaxed);
            false
        } else {
            true
        }
    }
}

// SAFETY: every call is forwarded to `System` with the caller's layout; the counter only decides whether to
// forward an allocation at all (returning null, which the GlobalAlloc contract allows).
unsafe impl GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if !Self::admit(layout.size()) {
            return std::ptr::null_mut();
        }
        // SAFETY: forwarded with the caller's (non-zero-size) layout.
        let p = unsafe { System.alloc(layout) };
        if p.is_null() {
            LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if !Self::admit(layout.size()) {
            return std::ptr::null_mut();
        }
        // SAFETY: as in `alloc`.
        let p = unsafe { System.alloc_zeroed(layout) };
        if p.is_null() {
            LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by `System` with `layout` (every allocation goes through this type).
        unsafe { System.dealloc(ptr, layout) };
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let old = layout.size();
        if new_size > old && !Self::admit(new_size - old) {
            return std::ptr::null_mut();
        }
        // SAFETY: `ptr` / `layout` come from this allocator; the caller guarantees `new_size` is valid.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if p.is_null() {
            if new_size > old {
                LIVE.fetch_sub(new_size - old, Ordering::Relaxed);
            }
        } else if new_size < old {
            LIVE.fetch_sub(old - new_size, Ordering::Relaxed);
        }
        p
    }
}

/// Run `entry` on `data` with allocations held to [`ALLOCATION_LIMIT`] above what is live now (only effective
/// when [`CountingAlloc`] is the global allocator).
pub fn run_limited(entry: Entry, data: &[u8]) {
    /// Lifts the limit however the call ends (a panic unwinding through the replay test included).
    struct Lift;
    impl Drop for Lift {
        fn drop(&mut self) {
            CEILING.store(usize::MAX, Ordering::Relaxed);
        }
    }
    let live = LIVE.load(Ordering::Relaxed);
    CEILING.store(
        live.saturating_add(ALLOCATION_LIMIT.bytes_for(data.len())),
        Ordering::Relaxed,
    );
    let _lift = Lift;
    entry(data);
}

/// Heap bytes live now through [`CountingAlloc`] (0 when another allocator is installed).
pub fn live_bytes() -> usize {
    LIVE.load(Ordering::Relaxed)
}

/// A fuzz entry point.
pub type Entry = fn(&[u8]);

/// Every target: its name (the `fuzz/fuzz_targets/<name>.rs` binary and the `fuzz/corpus/<name>` folder) and
/// entry.
pub const TARGETS: &[(&str, Entry)] = &[
    ("mcap_read", mcap_read),
    ("bag_read", bag_read),
    ("ros2msg_schema", ros2msg_schema),
    ("cdr_decode", cdr_decode),
    ("json_decode", json_decode),
    ("jigsaws_kinematics", jigsaws_kinematics),
    ("jigsaws_transcription", jigsaws_transcription),
    ("jigsaws_meta", jigsaws_meta),
    ("annotation_json", annotation_json),
    ("journal_replay", journal_replay),
    ("keymap_toml", keymap_toml),
    ("eaf_import", eaf_import),
    ("labelstudio_import", labelstudio_import),
];

/// The entry of target `name`.
pub fn entry(name: &str) -> Option<Entry> {
    TARGETS.iter().find(|(n, _)| *n == name).map(|(_, e)| *e)
}

fn path() -> &'static Path {
    Path::new("fuzz-input")
}

fn text(data: &[u8]) -> Option<&str> {
    std::str::from_utf8(data).ok()
}

/// A whole MCAP file, as `load_session` reads it (summary and chunk index, or a linear scan), then the channel
/// groups found in what was decoded.
pub fn mcap_read(data: &[u8]) {
    if let Ok(out) = read_mcap(
        Source {
            bytes: data,
            map: None,
        },
        &mut |_| {},
    ) {
        let _ = find_groups(&out.streams);
    }
}

/// A whole ROS 1 bag, as `load_session` reads it (its index, or the in-memory reindex of a bag without one),
/// then the channel groups found in what was decoded.
pub fn bag_read(data: &[u8]) {
    if let Ok(out) = crate::session::rosbag::read_bag(
        Source {
            bytes: data,
            map: None,
        },
        &mut |_| {},
    ) {
        let _ = find_groups(&out.streams);
    }
}

/// A `ros2msg` schema: the first line is the root type name, the rest the schema text. A schema that parses
/// is compiled into a CDR decoding program too.
pub fn ros2msg_schema(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let (root, body) = t.split_once('\n').unwrap_or((t, ""));
    if let Ok(schema) = parse_schema(root, body) {
        let _ = Program::compile(&schema);
    }
}

/// A CDR message decoded with a schema. The first byte chooses the schema: one of the five surgemark writes
/// (the types dVRK and rosbag2 recordings carry), or — for any other value — a schema text taken from the
/// input (`root\nschema text\0message bytes`). The rest is the message, decoded twice into one column store
/// (the second run sees the columns the first one made).
pub fn cdr_decode(data: &[u8]) {
    let Some((&sel, rest)) = data.split_first() else {
        return;
    };
    let (root, schema_text, message): (String, String, &[u8]) = match sel % 8 {
        0 => (
            "geometry_msgs/msg/PoseStamped".into(),
            write::pose_stamped_schema(),
            rest,
        ),
        1 => (
            "geometry_msgs/msg/TransformStamped".into(),
            write::transform_stamped_schema(),
            rest,
        ),
        2 => (
            "geometry_msgs/msg/TwistStamped".into(),
            write::twist_stamped_schema(),
            rest,
        ),
        3 => (
            "geometry_msgs/msg/WrenchStamped".into(),
            write::wrench_stamped_schema(),
            rest,
        ),
        4 => (
            "sensor_msgs/msg/JointState".into(),
            write::joint_state_schema(),
            rest,
        ),
        _ => {
            let split = rest.iter().position(|&b| b == 0).unwrap_or(rest.len());
            let Some(head) = text(&rest[..split]) else {
                return;
            };
            let (root, body) = head.split_once('\n').unwrap_or((head, ""));
            (
                root.to_string(),
                body.to_string(),
                rest.get(split + 1..).unwrap_or(&[]),
            )
        }
    };
    let Ok(schema) = parse_schema(&root, &schema_text) else {
        return;
    };
    let Ok(program) = Program::compile(&schema) else {
        return;
    };
    let mut columns = Columns::new();
    let mut map = program.new_colmap(&mut columns);
    let _ = program.decode(message, &mut map, &mut columns);
    let _ = program.decode(message, &mut map, &mut columns);
}

/// Foxglove-style JSON: the first byte chooses between a `jsonschema` schema check and a message flattened
/// into columns (twice, so the second run meets the columns and types of the first).
pub fn json_decode(data: &[u8]) {
    let Some((&sel, rest)) = data.split_first() else {
        return;
    };
    if sel % 4 == 0 {
        let _ = check_schema(rest);
    } else {
        let mut state = JsonState::new();
        let mut columns = Columns::new();
        let _ = state.decode(rest, &mut columns);
        let _ = state.decode(rest, &mut columns);
    }
}

/// A JIGSAWS `kinematics/AllGestures/<Trial>.txt`.
pub fn jigsaws_kinematics(data: &[u8]) {
    if let Some(t) = text(data) {
        let _ = parse_kinematics(t, path());
    }
}

/// A JIGSAWS `transcriptions/<Trial>.txt`: parsed, checked against 1000 kinematics frames, turned into
/// segments at 30 Hz, and written back.
pub fn jigsaws_transcription(data: &[u8]) {
    let Some(t) = text(data) else { return };
    if let Ok(tr) = Transcription::parse(t, path()) {
        let _ = tr.check_frames(1000, path());
        let _ = tr.to_segments(FrameClock::Rate(30.0), path());
        let _ = tr.write();
    }
}

/// A JIGSAWS `meta_file_<Task>.txt`.
pub fn jigsaws_meta(data: &[u8]) {
    if let Some(t) = text(data) {
        let _ = parse_meta(t, path());
    }
}

/// An annotation file (`*.annotation.json`), checked against the built-in vocabularies and a session hash,
/// then written back and parsed again.
pub fn annotation_json(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let vocabularies = Vocabularies::builtin();
    let check = LoadCheck {
        session_hash: Some("0123456789abcdef"),
        vocabularies: Some(&vocabularies),
    };
    if let Ok(loaded) = store::parse(t, path(), &check) {
        let again = store::to_json(&loaded.annotation, loaded.generation, loaded.journal_seq);
        let _ = store::parse(&again, path(), &check);
    }
}

/// An edit journal (`*.journal`), its entries replayed on a new annotation with the default tracks the way
/// `Workspace::open` replays them after a crash (edits, undo, redo; the replay stops at the first entry that
/// does not apply).
pub fn journal_replay(data: &[u8]) {
    let contents = journal::parse(data);
    let mut annotation = Annotation::new("fuzz", "0123456789abcdef", "fuzz");
    annotation.tracks = default_tracks();
    let mut history = History::new();
    for e in &contents.entries {
        let ok = match &e.op {
            JournalOp::Edit { edit } => history.apply(&mut annotation, edit.clone()).is_ok(),
            JournalOp::Undo => history.undo(&mut annotation).is_some(),
            JournalOp::Redo => history.redo(&mut annotation).is_some(),
        };
        if !ok {
            break;
        }
    }
    let _ = store::to_json(&annotation, 1, 0);
}

/// A keymap file (TOML).
pub fn keymap_toml(data: &[u8]) {
    if let Some(t) = text(data) {
        let _ = Keymap::from_str(t, "fuzz-input.toml");
    }
}

/// An ELAN `.eaf` document imported onto a 60 s session starting at 1 s (ns), against the built-in vocabularies.
pub fn eaf_import(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let vocabularies = Vocabularies::builtin();
    let opts = eaf::ImportOptions {
        origin_ns: 1_000_000_000,
        end_ns: 61_000_000_000,
        session_hash: Some("0123456789abcdef"),
        vocabularies: Some(&vocabularies),
    };
    let _ = eaf::parse(t, path(), &opts);
}

/// A Label Studio JSON export, each task's tracks built on a 60 s session starting at 1 s (ns), against the
/// built-in vocabularies.
pub fn labelstudio_import(data: &[u8]) {
    let Some(t) = text(data) else { return };
    let vocabularies = Vocabularies::builtin();
    if let Ok(tasks) = labelstudio::parse(t, path()) {
        for task in &tasks {
            let mut warnings = Vec::new();
            let _ = labelstudio::tracks_of(
                task,
                path(),
                labelstudio::Clock {
                    origin_ns: 1_000_000_000,
                    end_ns: 61_000_000_000,
                },
                Some(&vocabularies),
                &mut warnings,
            );
        }
    }
}
