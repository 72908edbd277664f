//! cargo fuzz target `netcanoem_device`: see `hilbench_fuzz::netcanoem_device`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::netcanoem_device(data);
});
