//! Simulation testing: `hilbench explore`. Each seed draws a perturbed scenario and a random
//! fault schedule, runs it on the simulated clock with the safety invariants of
//! [`crate::session::invariants`] checked on every tick, and a seed that breaks one is shrunk
//! to a smaller case that still breaks it, written as a scenario TOML that `hilbench run
//! FILE --invariants` reproduces.
//!
//! A seed is the whole case: [`draw`] is a pure function of the base scenario, the seed and
//! the [`Config`], and the run is deterministic, so seed N is the same case on every machine
//! and every shard of a batch.
//!
//! # The perturbation
//!
//! Drawn from property 1's envelope (`tests/closed_loop_props.rs`, which builds its cases with
//! [`grasp`] too):
//!
//! - the start tilt about tool x in [-15, 30] deg and about tool y in [-30, 30] deg, from the
//!   base scenario's start position (a tilt the arm cannot reach from there is drawn again,
//!   up to 8 times, then the scenario's own tilt is kept);
//! - the surface under the tool, 10-30 mm below the lowest point of the plate's rim: a plane,
//!   a sphere of radius 0.07-0.3 m, a cylinder on its side of radius 0.05-0.15 m at any yaw,
//!   or a superquadric with half extents 0.08-0.2 m (x, y) and 0.03-0.1 m (z, kept to a top
//!   radius of at least two plate radii), exponents 0.1-1, any yaw;
//! - the sensor's noise and drift at 0-1x the scenario's (below 0.1x the frozen-sensor check
//!   is turned off, as in the property tests: a quiet sensor repeats itself at rest);
//! - the policy's force gains B_f at 0.75-1x the scenario's;
//! - the F/T sensor: the scenario's, or (one seed in four) the other one of NETCANOEM and
//!   FT 300.
//!
//! The policy's targets, the supervisor, the arm, the run's length and its acceptance criteria
//! are the base scenario's, except that first contact on a drawn surface may take up to
//! [`ENVELOPE_CONTACT_WITHIN_S`], as in property 1. A seed is judged on the invariants; the
//! criteria it fails are reported beside it (faults may make a run fail them by design).
//!
//! # The fault schedule
//!
//! Zero to [`Config::max_faults`] faults, each one of the built-in matrix's cells
//! ([`crate::session::faults::matrix`]) that fits the sensor, with its expectation removed
//! (a seed is judged on the invariants, not on the grasp) and its timing drawn again: half
//! start at a run time in the first 80 % of the run, half at 0-1.5 s after contact, alignment
//! or the gate closing; a duration, count or probability is scaled by 2^u, u in [-2, 2].
//!
//! # Shrinking
//!
//! A violation is shrunk greedily, each step kept when the smaller case still breaks the same
//! invariant: drop each fault; halve each fault's duration and count, drop its probability
//! and burst; put each perturbed value back to the base scenario's. At most
//! [`SHRINK_BUDGET`] runs.

use std::panic::AssertUnwindSafe;
use std::path::PathBuf;

use firmware_sim::arm::chain::Chain;
use firmware_sim::fault::{FaultSpec, Trigger};
use firmware_sim::plant::surface::Shape;
use firmware_sim::util::rng::Rng;
use nalgebra::{Vector3, Vector6};
use serde::Serialize;

use crate::control::controller::FtSensorKind;
use crate::control::law::ControlLaw;
use crate::session::bench::{RunOptions, run, run_with_law};
use crate::session::invariants::InvariantReport;
use crate::session::scenario::{LoadedScenario, Scenario};

/// The radius of the sensor plate (m): the surfaces are placed below its rim.
pub const PLATE_RADIUS_M: f64 = 0.035;

/// The smallest radius of curvature a curved top of the envelope has: two plate radii.
pub const MIN_TOP_RADIUS_M: f64 = 2.0 * PLATE_RADIUS_M;

/// Below this fraction of the scenario's sensor noise the frozen-sensor check is turned off
/// (property tests' `at_the_edge_a_quiet_sensor_trips_the_frozen_check`).
pub const FROZEN_CHECK_MIN_NOISE: f64 = 0.1;

/// First contact within this (s) on a drawn surface, as property 1 asks: the base
/// scenario's own limit is kept when it is longer.
pub const ENVELOPE_CONTACT_WITHIN_S: f64 = 3.5;
/// Draws of the perturbation before a seed whose tilted start the arm cannot reach keeps the
/// scenario's own start tilt.
const TILT_DRAWS: usize = 8;
/// The most runs a shrink takes.
pub const SHRINK_BUDGET: usize = 200;

/// The random stream of the draw (the rig's streams use their own).
const DRAW_STREAM: u64 = 0x6578_706c_6f72_6531; // "exploree1"

/// A surface of the envelope.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum SurfaceDraw {
    /// A plane.
    Plane,
    /// A sphere.
    Sphere {
        /// Radius (m).
        radius_m: f64,
    },
    /// A cylinder lying on its side, its axis turned by `yaw_rad` about base z.
    Cylinder {
        /// Radius (m).
        radius_m: f64,
        /// Yaw of the axis (rad).
        yaw_rad: f64,
    },
    /// A superquadric.
    Superquadric {
        /// Half extent along x (m).
        a: f64,
        /// Half extent along y (m).
        b: f64,
        /// Half height (m).
        c: f64,
        /// Exponent 1.
        e1: f64,
        /// Exponent 2.
        e2: f64,
        /// Yaw (rad).
        yaw_rad: f64,
    },
}

/// The perturbed values of one case; `None` keeps the base scenario's.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Perturbation {
    /// Start tilt about tool x, then tool y (deg).
    pub tilt_deg: Option<[f64; 2]>,
    /// The surface and its clearance below the plate's rim (m).
    pub surface: Option<(SurfaceDraw, f64)>,
    /// The sensor's noise and drift, as a fraction of the scenario's.
    pub noise: Option<f64>,
    /// The policy's force gains B_f, as a fraction of the scenario's.
    pub gain: Option<f64>,
    /// The F/T sensor.
    pub sensor: Option<FtSensorKind>,
}

/// What [`draw`] draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Config {
    /// The most faults a seed's schedule has (it has 0 to this many).
    pub max_faults: usize,
    /// Draw the perturbation (false: every seed runs the base scenario with its faults).
    pub perturb: bool,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            max_faults: 3,
            perturb: true,
        }
    }
}

/// One seed's case.
#[derive(Debug, Clone, PartialEq)]
pub struct Case {
    /// The seed (also the scenario's seed).
    pub seed: u64,
    /// The perturbation.
    pub perturbation: Perturbation,
    /// The fault schedule.
    pub faults: Vec<FaultSpec>,
}

/// The grasping scenario `base` with the start tilt, surface, noise and gain of property 1's
/// envelope: the surface is placed under the tool at the start, `gap_m` below the lowest
/// point of the plate's rim. Also what the property tests build their cases with.
pub fn grasp(base: &Scenario, p: &Perturbation) -> Result<Scenario, String> {
    let mut sc = base.clone();
    if let Some(t) = p.tilt_deg {
        sc.start.tilt_deg = t;
    }
    if let Some((s, gap_m)) = &p.surface {
        place_surface(&mut sc, s, *gap_m)?;
    }
    if let Some(noise) = p.noise {
        let s = &mut sc.sensor;
        s.noise_std_force_n = s.noise_std_force_n.map(|x| x * noise);
        s.noise_std_torque_nm = s.noise_std_torque_nm.map(|x| x * noise);
        s.drift_std_force_n = s.drift_std_force_n.map(|x| x * noise);
        s.drift_std_torque_nm = s.drift_std_torque_nm.map(|x| x * noise);
        if noise < FROZEN_CHECK_MIN_NOISE {
            // A quiet sensor repeats its reading at rest, bit for bit, as only a frozen real
            // one does: the frozen check is for sensors as noisy as real ones.
            sc.supervisor.ft_frozen_samples = 0;
        }
    }
    if let Some(gain) = p.gain {
        sc.policy.b_f_linear = sc.policy.b_f_linear.map(|x| x * gain);
        sc.policy.b_f_angular = sc.policy.b_f_angular.map(|x| x * gain);
    }
    if let Some(k) = p.sensor {
        sc.controller.sensor = k;
    }
    Ok(sc)
}

/// Puts surface `s` under the tool's start pose, `gap_m` below the plate's lowest rim point.
fn place_surface(sc: &mut Scenario, s: &SurfaceDraw, gap_m: f64) -> Result<(), String> {
    let q = sc.initial_q()?;
    let pose = Chain::mico().fk(&Vector6::from(q));
    let p = pose.translation.vector;
    let tilt = (pose.rotation * Vector3::z()).angle(&-Vector3::z());
    let below = gap_m + PLATE_RADIUS_M * tilt.sin();
    let (shape, depth, rpy) = match *s {
        SurfaceDraw::Plane => (Shape::Plane, 0.0, [0.0; 3]),
        SurfaceDraw::Sphere { radius_m } => (Shape::Sphere { radius_m }, radius_m, [0.0; 3]),
        SurfaceDraw::Cylinder { radius_m, yaw_rad } => (
            Shape::Cylinder {
                radius_m,
                half_height_m: 0.15,
            },
            radius_m,
            [0.0, std::f64::consts::FRAC_PI_2, yaw_rad],
        ),
        SurfaceDraw::Superquadric {
            a,
            b,
            c,
            e1,
            e2,
            yaw_rad,
        } => (
            Shape::Superquadric {
                half_extents_m: [a, b, c],
                e1,
                e2,
            },
            c,
            [0.0, 0.0, yaw_rad],
        ),
    };
    sc.surface.shape = shape;
    sc.surface.pose.position_m = [p.x, p.y, p.z - below - depth];
    sc.surface.pose.rpy_rad = rpy;
    Ok(())
}

/// The largest half height `c` that keeps a superquadric's top radius (about
/// `min(a, b)^2 / c`, exact for the ellipsoid) at [`MIN_TOP_RADIUS_M`] or more.
pub fn top_limited_c(a: f64, b: f64) -> f64 {
    a.min(b).powi(2) / MIN_TOP_RADIUS_M
}

fn draw_surface(rng: &mut Rng) -> SurfaceDraw {
    let yaw = |rng: &mut Rng| rng.uniform_range(-3.1, 3.1);
    match rng.next_u64() % 4 {
        0 => SurfaceDraw::Plane,
        1 => SurfaceDraw::Sphere {
            radius_m: rng.uniform_range(0.07, 0.3),
        },
        2 => SurfaceDraw::Cylinder {
            radius_m: rng.uniform_range(0.05, 0.15),
            yaw_rad: yaw(rng),
        },
        _ => {
            let a = rng.uniform_range(0.08, 0.2);
            let b = rng.uniform_range(0.08, 0.2);
            let c = rng.uniform_range(0.03, 0.1).min(top_limited_c(a, b));
            SurfaceDraw::Superquadric {
                a,
                b,
                c,
                e1: rng.uniform_range(0.1, 1.0),
                e2: rng.uniform_range(0.1, 1.0),
                yaw_rad: yaw(rng),
            }
        }
    }
}

/// Scales `v` by 2^u, u uniform in [-2, 2].
fn scaled(rng: &mut Rng, v: f64) -> f64 {
    v * 2f64.powf(rng.uniform_range(-2.0, 2.0))
}

/// Seed `seed`'s case on `base`: its perturbation and fault schedule (module docs).
pub fn draw(base: &Scenario, seed: u64, cfg: &Config) -> Case {
    let mut rng = Rng::fork(seed, DRAW_STREAM);
    let perturbation = if cfg.perturb {
        let other = match base.controller.sensor {
            FtSensorKind::Netcanoem => FtSensorKind::Ft300,
            FtSensorKind::Ft300 => FtSensorKind::Netcanoem,
        };
        let mut p = Perturbation::default();
        for attempt in 1..=TILT_DRAWS {
            p = Perturbation {
                tilt_deg: Some([
                    rng.uniform_range(-15.0, 30.0),
                    rng.uniform_range(-30.0, 30.0),
                ]),
                surface: Some((draw_surface(&mut rng), rng.uniform_range(0.010, 0.030))),
                noise: Some(rng.uniform()),
                gain: Some(rng.uniform_range(0.75, 1.0)),
                sensor: (rng.next_u64() % 4 == 0).then_some(other),
            };
            if grasp(base, &p).is_ok() {
                break;
            }
            // The tilted start is out of the arm's reach from this scenario's start
            // position: draw again; after TILT_DRAWS tries keep the scenario's tilt.
            if attempt == TILT_DRAWS {
                p.tilt_deg = None;
            }
        }
        p
    } else {
        Perturbation::default()
    };
    let sensor = perturbation.sensor.unwrap_or(base.controller.sensor);
    let ft300 = sensor == FtSensorKind::Ft300;
    let mut for_matrix = base.clone();
    for_matrix.controller.sensor = sensor;
    let templates: Vec<FaultSpec> = crate::session::faults::matrix(&for_matrix)
        .into_iter()
        .filter(|c| c.ft300 == ft300 || !c.ft300)
        .map(|c| c.spec)
        .filter(|s| s.validate(ft300).is_ok())
        .collect();
    let n = if cfg.max_faults == 0 || templates.is_empty() {
        0
    } else {
        (rng.next_u64() % (cfg.max_faults as u64 + 1)) as usize
    };
    let events = [Trigger::Contact, Trigger::Aligned, Trigger::Gated];
    let faults = (0..n)
        .map(|i| {
            let mut s = templates[(rng.next_u64() % templates.len() as u64) as usize].clone();
            s.expect = None;
            s.expect_fault = None;
            s.name = s.name.map(|n| format!("{n}-{}", i + 1));
            if rng.next_u64() % 2 == 0 {
                s.on = None;
                s.at_s = Some(round_ms(rng.uniform_range(0.0, 0.8 * base.duration_s)));
            } else {
                s.on = Some(events[(rng.next_u64() % 3) as usize]);
                s.at_s = Some(round_ms(rng.uniform_range(0.0, 1.5)));
            }
            s.duration_s = s
                .duration_s
                .map(|d| round_ms(scaled(&mut rng, d).clamp(0.001, 3600.0)));
            s.count = s
                .count
                .map(|c| (scaled(&mut rng, c as f64).round() as u64).max(1));
            s.probability = s
                .probability
                .map(|p| (scaled(&mut rng, p) * 1e4).round().clamp(1.0, 1e4) / 1e4);
            s
        })
        .collect();
    Case {
        seed,
        perturbation,
        faults,
    }
}

/// `v` to the millisecond (TOML files stay readable).
fn round_ms(v: f64) -> f64 {
    (v * 1e3).round() / 1e3
}

/// The case as a scenario, through its TOML so it is checked as a file is; the TOML is what
/// `hilbench run` reruns it from.
pub fn case_scenario(base: &LoadedScenario, case: &Case) -> Result<LoadedScenario, String> {
    let mut sc = grasp(&base.scenario, &case.perturbation)?;
    sc.seed = case.seed;
    sc.faults = case.faults.clone();
    if case.perturbation.surface.is_some() {
        // A surface up to 30 mm below a rim tilted by up to 30 deg is reached later than the
        // base scenario's: the property tests' limit for first contact.
        let c = &mut sc.acceptance.contact_within_s;
        *c = Some(c.map_or(ENVELOPE_CONTACT_WITHIN_S, |v| {
            v.max(ENVELOPE_CONTACT_WITHIN_S)
        }));
    }
    let text = format!(
        "# hilbench explore, seed {} of {}: {} fault(s); rerun with\n#   hilbench run FILE --invariants\n{}",
        case.seed,
        base.origin,
        case.faults.len(),
        sc.to_toml()
    );
    Scenario::from_toml_str(
        &text,
        &format!("{}#explore-seed-{}", base.origin, case.seed),
    )
    .map_err(|e| e.to_string())
}

/// What one case's run found.
#[derive(Debug, Clone, Serialize)]
pub struct CaseResult {
    /// The seed.
    pub seed: u64,
    /// The invariants' findings (a panic is a `no_panic` violation).
    pub invariants: InvariantReport,
    /// The acceptance criteria the run failed, the safety invariants aside (information:
    /// faults may legitimately make a run fail them; a run that could not finish fails
    /// `run`).
    pub criteria_failed: Vec<&'static str>,
    /// Faults of the schedule that started.
    pub faults_started: usize,
    /// Faults in the schedule.
    pub faults: usize,
    /// The supervisor fault that latched (its key), if any.
    pub latched: Option<&'static str>,
}

/// Makes the control law a case runs instead of the scenario's grasping policy (a bench
/// engineer's own law, [`crate::control::law`]); one law per run.
pub type LawFactory = fn() -> Box<dyn ControlLaw>;

/// Runs the case `loaded` (from [`case_scenario`]) with the invariants checked, recording to
/// `out` when given, with `law`'s law (`None`: the scenario's policy); a panic is caught and
/// reported as a `no_panic` violation.
pub fn run_case(
    loaded: &LoadedScenario,
    out: Option<PathBuf>,
    law: Option<LawFactory>,
) -> CaseResult {
    let seed = loaded.scenario.seed;
    let faults = loaded.scenario.faults.len();
    let opts = RunOptions {
        out,
        invariants: true,
        no_task_wall_timing: true,
        ..RunOptions::default()
    };
    let ran = std::panic::catch_unwind(AssertUnwindSafe(|| match law {
        None => run(loaded, &opts),
        Some(make) => run_with_law(loaded, &opts, make()),
    }));
    match ran {
        Ok(Ok(report)) => CaseResult {
            seed,
            invariants: report.invariants.unwrap_or_default(),
            criteria_failed: report
                .summary
                .criteria
                .iter()
                .filter(|c| !c.pass && c.name != "safety_invariants")
                .map(|c| c.name)
                .collect(),
            faults_started: report
                .faults
                .iter()
                .filter(|f| f.started_s.is_some())
                .count(),
            faults,
            latched: report.fault.map(|f| f.cause.key()),
        },
        Ok(Err(e)) => not_run(seed, faults, format!("the run could not start: {e}")),
        Err(panic) => not_run(
            seed,
            faults,
            format!("the run panicked: {}", panic_message(panic.as_ref())),
        ),
    }
}

/// The result of a case whose run never finished: a `no_panic` violation with `detail`.
fn not_run(seed: u64, faults: usize, detail: String) -> CaseResult {
    let mut invariants = InvariantReport::default();
    invariants.push("no_panic", 0.0, detail);
    CaseResult {
        seed,
        invariants,
        criteria_failed: vec!["run"],
        faults_started: 0,
        faults,
        latched: None,
    }
}

/// The text of a caught panic's payload (a `&str` or `String` message; anything else says
/// so).
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}

/// Whether `case` still breaks `invariant`.
fn breaks(base: &LoadedScenario, case: &Case, invariant: &str, law: Option<LawFactory>) -> bool {
    case_scenario(base, case).is_ok_and(|l| {
        run_case(&l, None, law)
            .invariants
            .violations
            .iter()
            .any(|v| v.invariant == invariant)
    })
}

/// The smaller cases one shrink step tries, from `case`.
fn candidates(case: &Case) -> Vec<Case> {
    let mut out = Vec::new();
    for i in 0..case.faults.len() {
        let mut c = case.clone();
        c.faults.remove(i);
        out.push(c);
    }
    for i in 0..case.faults.len() {
        let f = &case.faults[i];
        let mut tries: Vec<FaultSpec> = Vec::new();
        if let Some(d) = f.duration_s.filter(|d| *d > 0.002) {
            tries.push(FaultSpec {
                duration_s: Some(round_ms(d / 2.0).max(0.001)),
                ..f.clone()
            });
        }
        if let Some(n) = f.count.filter(|n| *n > 1) {
            tries.push(FaultSpec {
                count: Some(n / 2),
                ..f.clone()
            });
        }
        if f.probability.is_some() {
            tries.push(FaultSpec {
                probability: None,
                ..f.clone()
            });
        }
        if f.burst.is_some() {
            tries.push(FaultSpec {
                burst: None,
                ..f.clone()
            });
        }
        for t in tries {
            let mut c = case.clone();
            c.faults[i] = t;
            out.push(c);
        }
    }
    let p = &case.perturbation;
    let unset: [fn(&mut Perturbation) -> bool; 5] = [
        |p| p.tilt_deg.take().is_some(),
        |p| p.surface.take().is_some(),
        |p| p.noise.take().is_some(),
        |p| p.gain.take().is_some(),
        |p| p.sensor.take().is_some(),
    ];
    for f in unset {
        let mut q = p.clone();
        if f(&mut q) {
            out.push(Case {
                perturbation: q,
                ..case.clone()
            });
        }
    }
    out
}

/// What [`shrink`] found.
#[derive(Debug, Clone)]
pub struct Shrunk {
    /// The smallest case found that still breaks the invariant.
    pub case: Case,
    /// Runs it took.
    pub runs: usize,
    /// Steps that made the case smaller.
    pub steps: usize,
}

/// Shrinks `case`, which breaks `invariant`, to a smaller case that still does (module docs).
pub fn shrink(
    base: &LoadedScenario,
    case: &Case,
    invariant: &str,
    law: Option<LawFactory>,
) -> Shrunk {
    let mut best = case.clone();
    let (mut runs, mut steps) = (0, 0);
    'outer: loop {
        for c in candidates(&best) {
            if runs >= SHRINK_BUDGET {
                break 'outer;
            }
            runs += 1;
            if breaks(base, &c, invariant, law) {
                best = c;
                steps += 1;
                continue 'outer;
            }
        }
        break;
    }
    Shrunk {
        case: best,
        runs,
        steps,
    }
}
