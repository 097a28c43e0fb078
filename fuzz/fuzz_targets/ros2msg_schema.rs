#![no_main]
//! Fuzz target `ros2msg_schema`: [`surgemark::fuzzing::ros2msg_schema`] under the allocation limit (docs/fuzzing.md).

#[global_allocator]
static ALLOC: surgemark::fuzzing::CountingAlloc = surgemark::fuzzing::CountingAlloc;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    surgemark::fuzzing::run_limited(surgemark::fuzzing::ros2msg_schema, data);
});
