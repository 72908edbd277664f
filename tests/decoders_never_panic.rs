//! Every decoder of untrusted bytes, fed arbitrary bytes, must not panic and must keep the
//! invariants its fuzz target asserts.
//!
//! The bodies are the fuzz targets' own: `fuzz/src/bodies.rs` is included here with `#[path]`,
//! so this test and `cargo fuzz run TARGET` (the `fuzz/` crate, nightly) run the same code, and
//! the root crate does not depend on the fuzz crate (which needs nightly and libFuzzer). Each
//! decoder gets one proptest, whose inputs are arbitrary bytes or a committed seed from
//! `fuzz/corpus/TARGET/` with a random splice, and one test that replays its seeds and checks
//! that they get past the decoder's first checks (so the seeds, and the bodies, exercise what
//! they are meant to).

#[path = "../fuzz/src/bodies.rs"]
mod bodies;

use std::path::PathBuf;

use proptest::collection::vec;
use proptest::prelude::*;

/// The seed files of `target`, sorted by name: `(name, bytes)`.
fn seeds(target: &str) -> Vec<(String, Vec<u8>)> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(target);
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|entry| {
            let path = entry.expect("a directory entry").path();
            let name = path
                .file_name()
                .expect("a file name")
                .to_string_lossy()
                .into_owned();
            (name, std::fs::read(&path).expect("a readable seed"))
        })
        .collect();
    out.sort();
    assert!(!out.is_empty(), "{} has no seeds", dir.display());
    out
}

/// Arbitrary bytes (up to `max`), or one of `target`'s seeds with up to 16 bytes replaced by up
/// to 16 arbitrary ones at a random place.
fn input(target: &str, max: usize) -> impl Strategy<Value = Vec<u8>> + use<> {
    let seeds: Vec<Vec<u8>> = seeds(target).into_iter().map(|(_, s)| s).collect();
    let n = seeds.len();
    let mutated = (
        0..n,
        any::<prop::sample::Index>(),
        0usize..16,
        vec(any::<u8>(), 0..16),
    )
        .prop_map(move |(k, at, cut, bytes)| {
            let mut s = seeds[k].clone();
            let start = at.index(s.len() + 1);
            let end = (start + cut).min(s.len());
            s.splice(start..end, bytes);
            s
        });
    prop_oneof![vec(any::<u8>(), 0..max), mutated]
}

/// Runs every seed of `target` through `body`; each named seed must reach at least its count.
fn replay(target: &str, body: fn(&[u8]) -> u64, expected: &[(&str, u64)]) {
    let seeds = seeds(target);
    for (name, bytes) in &seeds {
        let reached = body(bytes);
        if let Some((_, min)) = expected.iter().find(|(n, _)| n == name) {
            assert!(
                reached >= *min,
                "{target}/{name} reached {reached}, expected at least {min}"
            );
        }
    }
    for (name, _) in expected {
        assert!(
            seeds.iter().any(|(n, _)| n == name),
            "{target} has no seed {name}"
        );
    }
}

macro_rules! decoder {
    ($target:ident, max = $max:expr, cases = $cases:expr, seeds = [$(($seed:expr, $min:expr)),* $(,)?]) => {
        mod $target {
            use super::*;

            proptest! {
                #![proptest_config(ProptestConfig::with_cases($cases))]
                #[test]
                fn never_panics(data in input(stringify!($target), $max)) {
                    bodies::$target(&data);
                }
            }

            #[test]
            fn seeds_get_past_the_checks() {
                replay(stringify!($target), bodies::$target, &[$(($seed, $min)),*]);
            }
        }
    };
}

decoder!(
    slcan_line,
    max = 512,
    cases = 512,
    seeds = [("session", 7), ("line-0", 1)]
);
decoder!(
    slcan_adapter,
    max = 512,
    cases = 512,
    seeds = [("python-can-and-slcand", 1)]
);
decoder!(
    slcan_client,
    max = 512,
    cases = 512,
    seeds = [("open-send-receive", 3)]
);
decoder!(
    cannelloni_packet,
    max = 512,
    cases = 512,
    seeds = [("one-frame", 1), ("mixed", 4)]
);
decoder!(
    cannelloni_stream,
    max = 512,
    cases = 512,
    seeds = [("handshake-and-frames", 4), ("frames-only", 3)]
);
decoder!(
    ft300_stream,
    max = 512,
    cases = 512,
    seeds = [("two-frames", 2), ("garbage-then-frames", 2)]
);
decoder!(
    ft300_device,
    max = 512,
    cases = 256,
    seeds = [
        ("modbus-reads", 3),
        ("stream-and-jam", 2),
        ("exceptions", 2)
    ]
);
decoder!(
    ft300_client,
    max = 512,
    cases = 256,
    seeds = [("startup-and-stream", 4), ("echo-lost", 1)]
);
decoder!(
    netcanoem_device,
    max = 512,
    cases = 256,
    seeds = [("every-request", 15), ("base-id-and-reset", 3)]
);
decoder!(
    netcanoem_client,
    max = 512,
    cases = 256,
    seeds = [("startup-tare-samples", 3)]
);
decoder!(
    arm_device,
    max = 512,
    cases = 128,
    seeds = [("twists-stop-disable-enable", 43)]
);
decoder!(
    arm_client,
    max = 512,
    cases = 128,
    seeds = [("reports-and-twists", 6)]
);
decoder!(
    rig_frames,
    max = 512,
    cases = 64,
    seeds = [("descend-to-contact", 1)]
);
decoder!(
    scenario_toml,
    max = 512,
    cases = 64,
    seeds = [("bottle", 1), ("slide", 1), ("step", 1)]
);
