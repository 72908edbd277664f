//! cargo fuzz target `arm_device`: see `hilbench_fuzz::arm_device`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::arm_device(data);
});
