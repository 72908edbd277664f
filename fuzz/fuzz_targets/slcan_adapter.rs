//! cargo fuzz target `slcan_adapter`: see `hilbench_fuzz::slcan_adapter`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::slcan_adapter(data);
});
