//! cargo fuzz target `scenario_toml`: see `hilbench_fuzz::scenario_toml`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::scenario_toml(data);
});
