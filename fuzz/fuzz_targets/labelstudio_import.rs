#![no_main]
//! Fuzz target `labelstudio_import`: [`surgemark::fuzzing::labelstudio_import`] under the allocation limit (docs/fuzzing.md).

#[global_allocator]
static ALLOC: surgemark::fuzzing::CountingAlloc = surgemark::fuzzing::CountingAlloc;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    surgemark::fuzzing::run_limited(surgemark::fuzzing::labelstudio_import, data);
});
