//! cargo fuzz target `ft300_stream`: see `hilbench_fuzz::ft300_stream`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::ft300_stream(data);
});
