//! cargo fuzz target `ft300_client`: see `hilbench_fuzz::ft300_client`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::ft300_client(data);
});
