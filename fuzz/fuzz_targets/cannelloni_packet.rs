//! cargo fuzz target `cannelloni_packet`: see `hilbench_fuzz::cannelloni_packet`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::cannelloni_packet(data);
});
