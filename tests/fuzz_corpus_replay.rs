//! Replays the fuzz corpora (`fuzz/corpus/<target>/`, the minimised inputs of the coverage-guided runs) and the
//! regression inputs of past findings (`fuzz/regressions/<target>/`) through the same entry points and the same
//! allocation limit as the fuzz targets (docs/fuzzing.md). A panic, or an allocation over the limit (an abort),
//! fails the test.

use crate::own_process;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use surgemark::fuzzing::{self, ALLOCATION_LIMIT, CountingAlloc, TARGETS};

/// The allocator of the whole test binary: it only counts until `run_limited` sets a limit. The counter and the
/// limit are process-wide, so each test that sets one runs in a process of its own ([`own_process`]), where no
/// other test's allocations count against the limit (or are refused by it).
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

fn inputs(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| rd.filter_map(|e| e.ok()).map(|e| e.path()).collect())
        .unwrap_or_default();
    v.retain(|p| p.is_file());
    v.sort();
    v
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fuzz")
}

#[test]
fn every_corpus_and_regression_input_runs_without_panic_within_the_allocation_limit() {
    const TEST: &str =
        "every_corpus_and_regression_input_runs_without_panic_within_the_allocation_limit";
    if !own_process::is_child(module_path!(), TEST) {
        return own_process::run(module_path!(), TEST, &[]);
    }
    let mut total = 0;
    for (name, entry) in TARGETS {
        let corpus = inputs(&root().join("corpus").join(name));
        assert!(
            !corpus.is_empty(),
            "fuzz/corpus/{name} is empty: every target keeps its minimised corpus"
        );
        let regressions = inputs(&root().join("regressions").join(name));
        for p in corpus.iter().chain(&regressions) {
            let data = std::fs::read(p).unwrap();
            let r = std::panic::catch_unwind(|| fuzzing::run_limited(*entry, &data));
            assert!(r.is_ok(), "{name}: {} panicked", p.display());
            total += 1;
        }
    }
    assert!(total > TARGETS.len());
}

/// Every target named in `TARGETS` has its fuzz binary, and every binary is a target: the two lists cannot drift.
#[test]
fn every_target_has_a_fuzz_binary_and_every_binary_a_target() {
    let mut bins: Vec<String> = inputs(&root().join("fuzz_targets"))
        .iter()
        .filter_map(|p| Some(p.file_stem()?.to_string_lossy().into_owned()))
        .collect();
    bins.sort();
    let mut names: Vec<String> = TARGETS.iter().map(|(n, _)| n.to_string()).collect();
    names.sort();
    assert_eq!(bins, names);
}

static REFUSED: AtomicBool = AtomicBool::new(false);
static ADMITTED: AtomicBool = AtomicBool::new(false);

/// The limit bites: inside `run_limited` an allocation over the limit for the input's length gets null (which a
/// `Vec` turns into an abort, the fuzzer's crash), one under it succeeds; outside, the same size is allowed.
#[test]
fn an_allocation_over_the_limit_fails_inside_run_limited_only() {
    const TEST: &str = "an_allocation_over_the_limit_fails_inside_run_limited_only";
    if !own_process::is_child(module_path!(), TEST) {
        return own_process::run(module_path!(), TEST, &[]);
    }
    fn probe(data: &[u8]) {
        let over =
            std::alloc::Layout::from_size_align(ALLOCATION_LIMIT.bytes_for(data.len()) + 4096, 8)
                .unwrap();
        // SAFETY: non-zero size; the pointer is freed with the same layout when not null.
        let p = unsafe { std::alloc::alloc(over) };
        REFUSED.store(p.is_null(), Ordering::SeqCst);
        if !p.is_null() {
            unsafe { std::alloc::dealloc(p, over) };
        }
        let under = std::alloc::Layout::from_size_align(1 << 20, 8).unwrap();
        let q = unsafe { std::alloc::alloc(under) };
        ADMITTED.store(!q.is_null(), Ordering::SeqCst);
        if !q.is_null() {
            unsafe { std::alloc::dealloc(q, under) };
        }
    }
    let input = vec![0u8; 1000];
    fuzzing::run_limited(probe, &input);
    assert!(
        REFUSED.load(Ordering::SeqCst),
        "an allocation over the limit was granted"
    );
    assert!(
        ADMITTED.load(Ordering::SeqCst),
        "a 1 MiB allocation was refused"
    );
    // The counter is process-wide and the test harness's threads may allocate and free meanwhile, so a
    // difference of two readings can be off; the live total holds at least this allocation whatever they do.
    let big = vec![1u8; ALLOCATION_LIMIT.bytes_for(input.len()) + 4096];
    assert!(
        fuzzing::live_bytes() >= big.len(),
        "the counter does not count"
    );
    drop(big);
}
