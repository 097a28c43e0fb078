#![no_main]
//! Fuzz target `eaf_import`: [`surgemark::fuzzing::eaf_import`] under the allocation limit (docs/fuzzing.md).

#[global_allocator]
static ALLOC: surgemark::fuzzing::CountingAlloc = surgemark::fuzzing::CountingAlloc;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    surgemark::fuzzing::run_limited(surgemark::fuzzing::eaf_import, data);
});
