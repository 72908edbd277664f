//! The steady-state tick of the whole bench (simulated clock, full control loop, recording on)
//! allocates nothing: a counting global allocator counts only on the test's own thread (the
//! recorder's writer thread, which serialises off the real-time path, is not counted).

use hilbench::Bench;
use hilbench::RunOptions;
use hilbench::Scenario;
use hilbench::firmware_sim::util::time::SimTime;

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::allocations_in;

#[test]
fn the_steady_state_bench_tick_allocates_nothing_with_recording_on() {
    for name in hilbench::builtin_names() {
        let loaded = Scenario::resolve(name).unwrap();
        let path =
            std::env::temp_dir().join(format!("hilbench-alloc-{}-{name}.mcap", std::process::id()));
        let opts = RunOptions {
            out: Some(path.clone()),
            ..RunOptions::default()
        };
        let mut bench = Bench::simulated(&loaded, &opts).unwrap();
        // Start-up: calibration read, tare, first contact.
        bench.run_until(SimTime::from_millis(1500), None).unwrap();
        let n = allocations_in(|| {
            for _ in 0..3000 {
                bench.step().unwrap();
            }
        });
        assert_eq!(n, 0, "{name}: 3000 ticks allocated {n} times");
        // The counter works: a deliberate allocation is seen.
        assert_eq!(
            allocations_in(|| drop(std::hint::black_box(vec![1u8; 16]))),
            1
        );
        let report = bench.finish("end");
        assert_eq!(report.record_stats.unwrap().dropped_records, 0);
        std::fs::remove_file(path).ok();
    }
}
