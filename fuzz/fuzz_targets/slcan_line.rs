//! cargo fuzz target `slcan_line`: see `hilbench_fuzz::slcan_line`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::slcan_line(data);
});
