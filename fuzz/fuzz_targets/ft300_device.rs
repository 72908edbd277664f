//! cargo fuzz target `ft300_device`: see `hilbench_fuzz::ft300_device`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::ft300_device(data);
});
