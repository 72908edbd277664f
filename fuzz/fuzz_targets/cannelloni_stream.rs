//! cargo fuzz target `cannelloni_stream`: see `hilbench_fuzz::cannelloni_stream`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::cannelloni_stream(data);
});
