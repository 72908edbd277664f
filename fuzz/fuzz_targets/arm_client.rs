//! cargo fuzz target `arm_client`: see `hilbench_fuzz::arm_client`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::arm_client(data);
});
