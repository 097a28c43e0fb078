#![no_main]
//! Fuzz target `bag_read`: [`surgemark::fuzzing::bag_read`] under the allocation limit (docs/fuzzing.md).

#[global_allocator]
static ALLOC: surgemark::fuzzing::CountingAlloc = surgemark::fuzzing::CountingAlloc;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    surgemark::fuzzing::run_limited(surgemark::fuzzing::bag_read, data);
});
