//! cargo fuzz target `netcanoem_client`: see `hilbench_fuzz::netcanoem_client`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::netcanoem_client(data);
});
