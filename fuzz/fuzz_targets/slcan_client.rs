//! cargo fuzz target `slcan_client`: see `hilbench_fuzz::slcan_client`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::slcan_client(data);
});
