//! cargo fuzz target `rig_frames`: see `hilbench_fuzz::rig_frames`.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    hilbench_fuzz::rig_frames(data);
});
