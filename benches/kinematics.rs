//! Kinematics speed: firmware-sim's [`Chain`] against the `k` crate (openrr) on the same Mico URDF.
//!
//! Groups:
//! - `fk/{ours,k}/<config>`: tool pose only;
//! - `fk_jacobian/{ours,k}/<config>`: tool pose and the geometric Jacobian (base frame, rows
//!   `[v; w]`, reference point at the tool origin, the same quantity in both crates);
//! - `fk_jacobian_dls/ours/<config>`: the above plus the damped-least-squares inverse of one twist,
//!   which is what the arm firmware does every tick.
//!
//! `k` uses its own nalgebra (0.30), so its results are copied into plain `f64` arrays; the `k`
//! routines therefore include that copy and `k`'s own allocations (its Jacobian is a heap
//! `DMatrix`), which are part of what calling `k` costs. Before timing anything the bench checks
//! that both crates give the same pose and Jacobian (within 1e-6) at every configuration used.
//!
//! With `cargo bench --bench kinematics`, after criterion's groups, a short table of medians
//! (timed here in interleaved batches with `Instant`) and the ratio k/ours is printed. With
//! `cargo test --benches` criterion runs each routine once and the table is skipped.

mod common;

use std::f64::consts::PI;
use std::hint::black_box;
use std::time::Instant;

use criterion::{BenchmarkId, Criterion};
use firmware_sim::arm::chain::Chain;
use firmware_sim::arm::chain::MICO_READY_Q;
use firmware_sim::arm::kinematics::Kinematics;
use firmware_sim::arm::kinematics::dls;
use nalgebra::{Isometry3, Matrix6, Rotation3, Vector3, Vector6};

const DEG: f64 = PI / 180.0;

/// Configurations benchmarked (rad): the ready pose, a generic bent pose, and the arm straight up
/// (a singular configuration, where the inverse is damped).
fn configurations() -> [(&'static str, [f64; 6]); 3] {
    [
        ("ready", MICO_READY_Q),
        ("bent", [0.3, 2.5, 1.9, -0.7, 1.1, 2.2]),
        (
            "upright",
            [180.0 * DEG, 180.0 * DEG, 180.0 * DEG, 0.0, 0.0, 0.0],
        ),
    ]
}

/// A pose as plain arrays: position (m) and row-major rotation matrix.
#[derive(Debug, Clone, Copy)]
struct PlainPose {
    pos_m: [f64; 3],
    rot: [[f64; 3]; 3],
}

/// The `k` model of the same URDF, kept in `k`'s own types.
struct KArm {
    arm: k::SerialChain<f64>,
}

impl KArm {
    fn load() -> KArm {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/hil/urdf/mico.urdf");
        let chain = match k::Chain::<f64>::from_urdf_file(path) {
            Ok(c) => c,
            Err(e) => panic!("k could not load {path}: {e}"),
        };
        let Some(end) = chain.find_link("end_effector") else {
            panic!("k found no end_effector link in {path}");
        };
        let arm = k::SerialChain::from_end(end);
        assert_eq!(arm.dof(), 6, "k's Mico chain should have 6 movable joints");
        KArm { arm }
    }

    /// Tool pose: set the joints, fold the local transforms from the root.
    #[inline]
    fn fk(&self, q: &[f64; 6]) -> [f64; 7] {
        self.arm.set_joint_positions_unchecked(q);
        let t = self.arm.end_transform();
        let v = t.translation.vector;
        let c = t.rotation.coords;
        [v.x, v.y, v.z, c.x, c.y, c.z, c.w]
    }

    /// Tool pose and Jacobian: `k::jacobian` computes the end transform and updates the cached
    /// world transforms itself; the pose is then read from the end node's cache.
    #[inline]
    fn fk_jacobian(&self, q: &[f64; 6]) -> ([f64; 7], [[f64; 6]; 6]) {
        self.arm.set_joint_positions_unchecked(q);
        let j = k::jacobian(&self.arm);
        let mut jac = [[0.0; 6]; 6];
        for (r, row) in jac.iter_mut().enumerate() {
            for (c, x) in row.iter_mut().enumerate() {
                *x = j[(r, c)];
            }
        }
        let pose = match self.arm.iter().last().and_then(|n| n.world_transform()) {
            Some(t) => {
                let v = t.translation.vector;
                let c = t.rotation.coords;
                [v.x, v.y, v.z, c.x, c.y, c.z, c.w]
            }
            None => [f64::NAN; 7],
        };
        (pose, jac)
    }
}

/// `[x y z qi qj qk qw]` -> position and rotation matrix, through our nalgebra.
fn plain_from_k(p: &[f64; 7]) -> PlainPose {
    let q =
        nalgebra::UnitQuaternion::new_normalize(nalgebra::Quaternion::new(p[6], p[3], p[4], p[5]));
    plain_from_ours(&Isometry3::from_parts(
        nalgebra::Translation3::new(p[0], p[1], p[2]),
        q,
    ))
}

fn plain_from_ours(t: &Isometry3<f64>) -> PlainPose {
    let r: Rotation3<f64> = t.rotation.to_rotation_matrix();
    let m = r.matrix();
    PlainPose {
        pos_m: [t.translation.x, t.translation.y, t.translation.z],
        rot: [
            [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
            [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
            [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
        ],
    }
}

/// Panics unless both crates agree on pose and Jacobian at every benchmarked configuration and a
/// few more, so the timings compare the same computation.
fn check_agreement(ours: &Chain, theirs: &KArm) {
    let mut qs: Vec<[f64; 6]> = configurations().iter().map(|c| c.1).collect();
    qs.push([1.0, 1.5, 4.0, 2.0, -1.0, 0.5]);
    qs.push([-2.0, 3.0, 2.0, 0.4, 2.8, -3.0]);
    for q in &qs {
        let qv = Vector6::from(*q);
        let (pose, jac) = ours.fk_jacobian(&qv);
        let a = plain_from_ours(&pose);
        let b = plain_from_k(&theirs.fk(q));
        let (kpose, kjac) = theirs.fk_jacobian(q);
        let c = plain_from_k(&kpose);
        for other in [&b, &c] {
            let dp = Vector3::from(a.pos_m) - Vector3::from(other.pos_m);
            assert!(
                dp.norm() < 1e-6,
                "positions differ by {} m at {q:?}",
                dp.norm()
            );
            for r in 0..3 {
                for col in 0..3 {
                    let d = (a.rot[r][col] - other.rot[r][col]).abs();
                    assert!(d < 1e-6, "rotations differ by {d} at {q:?}");
                }
            }
        }
        for (r, row) in kjac.iter().enumerate() {
            for (col, x) in row.iter().enumerate() {
                let d = (jac[(r, col)] - x).abs();
                assert!(d < 1e-6, "Jacobians differ by {d} at ({r},{col}) for {q:?}");
            }
        }
    }
}

/// A representative twist for the DLS step (m/s, rad/s).
fn twist() -> Vector6<f64> {
    Vector6::new(0.02, -0.01, -0.03, 0.05, 0.0, -0.02)
}

fn ours_fk_jacobian_dls(chain: &Chain, q: &Vector6<f64>) -> Vector6<f64> {
    let (_, j): (Isometry3<f64>, Matrix6<f64>) = chain.fk_jacobian(q);
    dls(&j, &twist(), 0.02, 0.05).qdot_radps
}

fn criterion_groups(c: &mut Criterion, ours: &Chain, theirs: &KArm) {
    let mut g = c.benchmark_group("fk");
    for (name, q) in configurations() {
        let qv = Vector6::from(q);
        g.bench_with_input(BenchmarkId::new("ours", name), &qv, |b, qv| {
            b.iter(|| ours.fk(black_box(qv)))
        });
        g.bench_with_input(BenchmarkId::new("k", name), &q, |b, q| {
            b.iter(|| theirs.fk(black_box(q)))
        });
    }
    g.finish();

    let mut g = c.benchmark_group("fk_jacobian");
    for (name, q) in configurations() {
        let qv = Vector6::from(q);
        g.bench_with_input(BenchmarkId::new("ours", name), &qv, |b, qv| {
            b.iter(|| ours.fk_jacobian(black_box(qv)))
        });
        g.bench_with_input(BenchmarkId::new("k", name), &q, |b, q| {
            b.iter(|| theirs.fk_jacobian(black_box(q)))
        });
    }
    g.finish();

    let mut g = c.benchmark_group("fk_jacobian_dls");
    for (name, q) in configurations() {
        let qv = Vector6::from(q);
        g.bench_with_input(BenchmarkId::new("ours", name), &qv, |b, qv| {
            b.iter(|| ours_fk_jacobian_dls(ours, black_box(qv)))
        });
    }
    g.finish();
}

/// Median time per call (ns) of each routine, sampled in interleaved batches so that a change
/// of machine load hits all routines alike.
fn medians_ns<const N: usize>(routines: [&dyn Fn(); N]) -> [f64; N] {
    const SAMPLES: usize = 101;
    const BATCH: u32 = 2_000;
    let mut times = [[0.0f64; N]; SAMPLES];
    for r in &routines {
        for _ in 0..BATCH {
            r();
        }
    }
    for sample in times.iter_mut() {
        for (t, r) in sample.iter_mut().zip(routines.iter()) {
            let start = Instant::now();
            for _ in 0..BATCH {
                r();
            }
            *t = start.elapsed().as_secs_f64() * 1e9 / f64::from(BATCH);
        }
    }
    std::array::from_fn(|i| {
        let mut column: [f64; SAMPLES] = std::array::from_fn(|s| times[s][i]);
        column.sort_by(f64::total_cmp);
        column[SAMPLES / 2]
    })
}

fn print_table(ours: &Chain, theirs: &KArm) {
    let q = MICO_READY_Q;
    let qv = Vector6::from(q);
    let [fk_ours, fk_k, fkj_ours, fkj_k, dls_ours] = medians_ns([
        &|| {
            black_box(ours.fk(black_box(&qv)));
        },
        &|| {
            black_box(theirs.fk(black_box(&q)));
        },
        &|| {
            black_box(ours.fk_jacobian(black_box(&qv)));
        },
        &|| {
            black_box(theirs.fk_jacobian(black_box(&q)));
        },
        &|| {
            black_box(ours_fk_jacobian_dls(ours, black_box(&qv)));
        },
    ]);
    println!();
    println!("Median time per call at MICO_READY_Q (101 batches of 2000 calls, interleaved):");
    println!(
        "{:<18} {:>10} {:>10} {:>8}",
        "routine", "ours (ns)", "k (ns)", "k/ours"
    );
    println!(
        "{:<18} {:>10.1} {:>10.1} {:>8.1}",
        "fk",
        fk_ours,
        fk_k,
        fk_k / fk_ours
    );
    println!(
        "{:<18} {:>10.1} {:>10.1} {:>8.1}",
        "fk + jacobian",
        fkj_ours,
        fkj_k,
        fkj_k / fkj_ours
    );
    println!(
        "{:<18} {:>10.1} {:>10} {:>8}",
        "fk + jacobian + dls", dls_ours, "-", "-"
    );
}

fn main() {
    let ours = Chain::mico();
    let theirs = KArm::load();
    check_agreement(&ours, &theirs);

    let mut c = common::short_criterion().configure_from_args();
    criterion_groups(&mut c, &ours, &theirs);
    c.final_summary();

    if common::is_bench_run() {
        print_table(&ours, &theirs);
    }
}
