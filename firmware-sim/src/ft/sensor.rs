//! The imperfections every emulated force-torque sensor shares: noise, bias, drift,
//! saturation, and a fixed sample rate.
//!
//! Both sensor firmwares ([`NetCanOem`](crate::ft::netcanoem::NetCanOem) on CAN,
//! [`Ft300`](crate::ft::ft300::Ft300) on serial) take the true wrench from the plant, run it
//! through a [`Model`] at their sample rate and encode what comes out. The model is, per axis `i` and per sample `k`:
//!
//! ```text
//! d[k]   = a * d[k-1] + sigma_d * sqrt(1 - a^2) * n_d      a = exp(-dt / tau), d[0] = 0
//! raw[k] = true[k] + bias + d[k] + sigma_n * n_w
//! out[k] = clamp(raw[k], -limit, +limit)                   saturated = |raw[k]| > limit
//! ```
//!
//! `n_w` and `n_d` are independent standard normal draws, `dt` is the sample period and the
//! drift `d` is a first-order Gauss-Markov process: it starts at zero (a freshly tared
//! sensor), wanders with stationary standard deviation `sigma_d` and forgets its past with
//! time constant `tau`. Draws come from the caller-seeded [`Rng`] in a fixed order (six
//! noise draws, then six drift draws, axes in `[fx fy fz tx ty tz]` order), so a seed fixes
//! the whole output sequence.

use nalgebra::{Vector3, Vector6};

use crate::{Rng, SimTime, Wrench};

/// Why a sensor or sensor-firmware configuration was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// A field is outside its documented bounds.
    #[error(
        "sensor config field `{field}` = {value} is out of bounds: expected {bounds}; fix the value or remove the field to use the default"
    )]
    OutOfBounds {
        /// Dotted name of the field, as written in the config file.
        field: &'static str,
        /// The offending value, formatted.
        value: String,
        /// The accepted range, in words.
        bounds: &'static str,
    },
    /// The calibration matrix cannot be inverted, so no gauge reading reproduces a wrench.
    #[error(
        "sensor config field `calibration.matrix` is singular or badly conditioned (smallest/largest singular value {ratio:e}, need > 1e-6): use a matrix with full rank"
    )]
    CalibrationNotInvertible {
        /// Ratio of the smallest to the largest singular value.
        ratio: f64,
    },
}

impl ConfigError {
    pub(crate) fn out_of_bounds(
        field: &'static str,
        value: impl core::fmt::Debug,
        bounds: &'static str,
    ) -> Self {
        ConfigError::OutOfBounds {
            field,
            value: format!("{value:?}"),
            bounds,
        }
    }
}

/// Imperfections of a force-torque sensor (see the module docs for the model).
///
/// Axis arrays are `[x, y, z]` in the sensor frame. The defaults describe a 300 N / 30 N m
/// class sensor sampled at 1 kHz with a tenth of a newton of noise and slow drift.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Internal sample rate (Hz). Default 1000. Bounds: finite, `> 0` and `<= 100_000`.
    /// The sample period is rounded to whole nanoseconds.
    pub sample_rate_hz: f64,
    /// Standard deviation of the white noise on each force axis (N). Default `[0.1; 3]`.
    /// Bounds: each finite, `0..=50`.
    pub noise_std_force_n: [f64; 3],
    /// Standard deviation of the white noise on each moment axis (N m). Default `[0.003; 3]`.
    /// Bounds: each finite, `0..=5`.
    pub noise_std_torque_nm: [f64; 3],
    /// Constant offset added to each force axis (N). Default `[0; 3]`. Bounds: each finite,
    /// `-100..=100`.
    pub bias_force_n: [f64; 3],
    /// Constant offset added to each moment axis (N m). Default `[0; 3]`. Bounds: each finite,
    /// `-10..=10`.
    pub bias_torque_nm: [f64; 3],
    /// Stationary standard deviation of the force drift (N). Default `[0.05; 3]`. Bounds:
    /// each finite, `0..=50`. Zero disables drift on that axis.
    pub drift_std_force_n: [f64; 3],
    /// Stationary standard deviation of the moment drift (N m). Default `[0.002; 3]`.
    /// Bounds: each finite, `0..=5`.
    pub drift_std_torque_nm: [f64; 3],
    /// Correlation time of the drift (s). Default 30. Bounds: finite, `0.001..=1e6`.
    pub drift_time_constant_s: f64,
    /// Symmetric saturation limit of each force axis (N): readings clip at `±limit`.
    /// Default `[300; 3]`. Bounds: each finite, `> 0` and `<= 100_000`.
    pub saturation_force_n: [f64; 3],
    /// Symmetric saturation limit of each moment axis (N m). Default `[30; 3]`. Bounds: each
    /// finite, `> 0` and `<= 10_000`.
    pub saturation_torque_nm: [f64; 3],
}

impl Default for Config {
    fn default() -> Self {
        Config {
            sample_rate_hz: 1000.0,
            noise_std_force_n: [0.1; 3],
            noise_std_torque_nm: [0.003; 3],
            bias_force_n: [0.0; 3],
            bias_torque_nm: [0.0; 3],
            drift_std_force_n: [0.05; 3],
            drift_std_torque_nm: [0.002; 3],
            drift_time_constant_s: 30.0,
            saturation_force_n: [300.0; 3],
            saturation_torque_nm: [30.0; 3],
        }
    }
}

/// The range a field (or each of its axes) must lie in: finite, above `lo` (or equal when
/// `lo_inclusive`), at most `hi`; `text` says so in words for the error.
struct Bounds {
    lo: f64,
    lo_inclusive: bool,
    hi: f64,
    text: &'static str,
}

const RATE_HZ: Bounds = Bounds {
    lo: 0.0,
    lo_inclusive: false,
    hi: 100_000.0,
    text: "finite, > 0 and <= 100000 Hz",
};
const STD_FORCE_N: Bounds = Bounds {
    lo: 0.0,
    lo_inclusive: true,
    hi: 50.0,
    text: "each finite, 0..=50 N",
};
const STD_TORQUE_NM: Bounds = Bounds {
    lo: 0.0,
    lo_inclusive: true,
    hi: 5.0,
    text: "each finite, 0..=5 N m",
};
const BIAS_FORCE_N: Bounds = Bounds {
    lo: -100.0,
    lo_inclusive: true,
    hi: 100.0,
    text: "each finite, -100..=100 N",
};
const BIAS_TORQUE_NM: Bounds = Bounds {
    lo: -10.0,
    lo_inclusive: true,
    hi: 10.0,
    text: "each finite, -10..=10 N m",
};
const DRIFT_TAU_S: Bounds = Bounds {
    lo: 0.001,
    lo_inclusive: true,
    hi: 1e6,
    text: "finite, 0.001..=1e6 s",
};
const SATURATION_FORCE_N: Bounds = Bounds {
    lo: 0.0,
    lo_inclusive: false,
    hi: 100_000.0,
    text: "each finite, > 0 and <= 100000 N",
};
const SATURATION_TORQUE_NM: Bounds = Bounds {
    lo: 0.0,
    lo_inclusive: false,
    hi: 10_000.0,
    text: "each finite, > 0 and <= 10000 N m",
};

impl Bounds {
    fn contains(&self, v: f64) -> bool {
        let lo_ok = if self.lo_inclusive {
            v >= self.lo
        } else {
            v > self.lo
        };
        v.is_finite() && lo_ok && v <= self.hi
    }
}

fn check_range(field: &'static str, v: f64, b: &Bounds) -> Result<(), ConfigError> {
    if b.contains(v) {
        Ok(())
    } else {
        Err(ConfigError::out_of_bounds(field, v, b.text))
    }
}

fn check_axes(field: &'static str, v: &[f64; 3], b: &Bounds) -> Result<(), ConfigError> {
    if v.iter().all(|&x| b.contains(x)) {
        Ok(())
    } else {
        Err(ConfigError::out_of_bounds(field, v, b.text))
    }
}

impl Config {
    /// A noiseless, drift-free, unbiased sensor with the default rate and limits; the
    /// reading equals the true wrench up to saturation. Handy in tests.
    pub fn ideal() -> Self {
        Config {
            noise_std_force_n: [0.0; 3],
            noise_std_torque_nm: [0.0; 3],
            drift_std_force_n: [0.0; 3],
            drift_std_torque_nm: [0.0; 3],
            ..Config::default()
        }
    }

    /// Checks every field against its documented bounds.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("sensor.sample_rate_hz", self.sample_rate_hz, &RATE_HZ)?;
        check_axes(
            "sensor.noise_std_force_n",
            &self.noise_std_force_n,
            &STD_FORCE_N,
        )?;
        check_axes(
            "sensor.noise_std_torque_nm",
            &self.noise_std_torque_nm,
            &STD_TORQUE_NM,
        )?;
        check_axes("sensor.bias_force_n", &self.bias_force_n, &BIAS_FORCE_N)?;
        check_axes(
            "sensor.bias_torque_nm",
            &self.bias_torque_nm,
            &BIAS_TORQUE_NM,
        )?;
        check_axes(
            "sensor.drift_std_force_n",
            &self.drift_std_force_n,
            &STD_FORCE_N,
        )?;
        check_axes(
            "sensor.drift_std_torque_nm",
            &self.drift_std_torque_nm,
            &STD_TORQUE_NM,
        )?;
        let tau = self.drift_time_constant_s;
        check_range("sensor.drift_time_constant_s", tau, &DRIFT_TAU_S)?;
        let (f, t) = (&self.saturation_force_n, &self.saturation_torque_nm);
        check_axes("sensor.saturation_force_n", f, &SATURATION_FORCE_N)?;
        check_axes("sensor.saturation_torque_nm", t, &SATURATION_TORQUE_NM)?;
        Ok(())
    }

    /// The sample period in whole nanoseconds (at least 1). Meaningful after `validate`.
    pub fn sample_period_ns(&self) -> u64 {
        let ns = (1e9 / self.sample_rate_hz).round();
        if ns.is_finite() && ns >= 1.0 {
            ns as u64
        } else {
            1
        }
    }
}

/// One output of a [`Model`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// The measured wrench (environment on tool, sensor frame), always finite.
    pub wrench: Wrench,
    /// Per axis `[fx fy fz tx ty tz]`: the reading was clipped at the saturation limit (or
    /// the true value was not finite).
    pub saturated: [bool; 6],
}

impl Sample {
    /// True when any axis saturated.
    pub fn any_saturated(&self) -> bool {
        self.saturated.iter().any(|&s| s)
    }
}

/// A fault of the transducer itself, injected by [`crate::fault`]: what the sensor reports
/// while it lasts, on top of (or instead of) the imperfection model. Every value is in the
/// sensor frame, `[fx fy fz tx ty tz]` in N and N m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ValueFault {
    /// The output freezes at the last sample before the fault, bit for bit.
    Stuck,
    /// A step added to every axis.
    Bias([f64; 6]),
    /// A ramp added to every axis: `rate` per second since the fault began.
    Drift {
        /// Rate of the ramp (N/s, N m/s).
        rate: [f64; 6],
    },
    /// The axes set in the mask read their saturation limit (signed as the true value) and
    /// are flagged saturated.
    Saturate([bool; 6]),
}

/// The sensor imperfection model (see the module docs). Deterministic for a given seed,
/// allocation-free per sample.
#[derive(Debug, Clone)]
pub struct Model {
    config: Config,
    rng: Rng,
    noise_std: Vector6<f64>,
    bias: Vector6<f64>,
    limit: Vector6<f64>,
    drift_a: f64,
    drift_q: Vector6<f64>,
    drift: Vector6<f64>,
    non_finite_inputs: u64,
    /// The injected fault and the samples taken since it began.
    fault: Option<(ValueFault, u64)>,
    /// The previous output, for [`ValueFault::Stuck`].
    last: Sample,
}

fn join(a: &[f64; 3], b: &[f64; 3]) -> Vector6<f64> {
    Vector6::new(a[0], a[1], a[2], b[0], b[1], b[2])
}

impl Model {
    /// A model for `config` drawing from `rng`; fails when the config is out of bounds.
    pub fn new(config: &Config, rng: Rng) -> Result<Self, ConfigError> {
        config.validate()?;
        let dt_s = config.sample_period_ns() as f64 * 1e-9;
        let a = (-dt_s / config.drift_time_constant_s).exp();
        let q_scale = (1.0 - a * a).max(0.0).sqrt();
        Ok(Model {
            config: config.clone(),
            rng,
            noise_std: join(&config.noise_std_force_n, &config.noise_std_torque_nm),
            bias: join(&config.bias_force_n, &config.bias_torque_nm),
            limit: join(&config.saturation_force_n, &config.saturation_torque_nm),
            drift_a: a,
            drift_q: join(&config.drift_std_force_n, &config.drift_std_torque_nm) * q_scale,
            drift: Vector6::zeros(),
            non_finite_inputs: 0,
            fault: None,
            last: Sample::default(),
        })
    }

    /// Starts (`Some`) or ends (`None`) an injected transducer fault. Setting the fault that
    /// is already active keeps its clock (a drift keeps ramping).
    pub fn set_fault(&mut self, fault: Option<ValueFault>) {
        match (fault, self.fault) {
            (Some(f), Some((g, _))) if f == g => {}
            (f, _) => self.fault = f.map(|f| (f, 0)),
        }
    }

    /// The injected fault, if any.
    pub fn fault(&self) -> Option<ValueFault> {
        self.fault.map(|(f, _)| f)
    }

    /// The configuration the model was built from.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The sample period in nanoseconds.
    pub fn sample_period_ns(&self) -> u64 {
        self.config.sample_period_ns()
    }

    /// The current drift offset `[fx fy fz tx ty tz]` (N, N m).
    pub fn drift(&self) -> Wrench {
        Wrench::from_vector(&self.drift)
    }

    /// How many non-finite true-wrench components were fed in (each read as zero load and
    /// flagged saturated).
    pub fn non_finite_inputs(&self) -> u64 {
        self.non_finite_inputs
    }

    /// Takes one sample of `true_wrench_sensor` (environment on tool, sensor frame) and
    /// advances the drift by one sample period.
    pub fn sample(&mut self, true_wrench_sensor: &Wrench) -> Sample {
        let truth = true_wrench_sensor.to_vector();
        let mut noise = Vector6::zeros();
        for n in noise.iter_mut() {
            *n = self.rng.normal();
        }
        let mut drift_draw = Vector6::zeros();
        for n in drift_draw.iter_mut() {
            *n = self.rng.normal();
        }
        self.drift = self.drift * self.drift_a + self.drift_q.component_mul(&drift_draw);
        let mut out = Vector6::zeros();
        let mut saturated = [false; 6];
        for i in 0..6 {
            let t = if truth[i].is_finite() {
                truth[i]
            } else {
                self.non_finite_inputs += 1;
                saturated[i] = true;
                0.0
            };
            let raw = t + self.bias[i] + self.drift[i] + self.noise_std[i] * noise[i];
            let lim = self.limit[i];
            if raw.abs() > lim {
                saturated[i] = true;
            }
            out[i] = raw.clamp(-lim, lim);
        }
        let mut sample = Sample {
            wrench: Wrench {
                force_n: Vector3::new(out[0], out[1], out[2]),
                torque_nm: Vector3::new(out[3], out[4], out[5]),
            },
            saturated,
        };
        if let Some((fault, n)) = &mut self.fault {
            let dt_s = self.config.sample_period_ns() as f64 * 1e-9;
            sample = apply_fault(*fault, *n, dt_s, &self.limit, &self.last, sample);
            *n += 1;
        }
        self.last = sample;
        sample
    }
}

/// `sample` as the fault `fault` makes it, `n` samples after the fault began.
fn apply_fault(
    fault: ValueFault,
    n: u64,
    dt_s: f64,
    limit: &Vector6<f64>,
    last: &Sample,
    sample: Sample,
) -> Sample {
    let mut v = sample.wrench.to_vector();
    let mut saturated = sample.saturated;
    let add = |v: &mut Vector6<f64>, sat: &mut [bool; 6], d: [f64; 6]| {
        for i in 0..6 {
            let raw = v[i] + d[i];
            if raw.abs() > limit[i] {
                sat[i] = true;
            }
            v[i] = raw.clamp(-limit[i], limit[i]);
        }
    };
    match fault {
        ValueFault::Stuck => return *last,
        ValueFault::Bias(b) => add(&mut v, &mut saturated, b),
        ValueFault::Drift { rate } => {
            let t = (n + 1) as f64 * dt_s;
            add(&mut v, &mut saturated, rate.map(|r| r * t));
        }
        ValueFault::Saturate(mask) => {
            for i in 0..6 {
                if mask[i] {
                    v[i] = if v[i] < 0.0 { -limit[i] } else { limit[i] };
                    saturated[i] = true;
                }
            }
        }
    }
    Sample {
        wrench: Wrench::from_vector(&v),
        saturated,
    }
}

/// A fixed-rate sample clock: how many samples fall due when time moves to `now`.
///
/// The first sample is due at time zero. When time jumps far ahead, at most
/// [`SampleClock::MAX_CATCH_UP`] samples are reported and the schedule skips forward (the
/// skipped count is kept), so a long pause costs bounded work.
#[derive(Debug, Clone)]
pub(crate) struct SampleClock {
    period_ns: u64,
    next_ns: u64,
    skipped: u64,
}

impl SampleClock {
    pub(crate) const MAX_CATCH_UP: u64 = 64;

    pub(crate) fn new(period_ns: u64) -> Self {
        SampleClock {
            period_ns: period_ns.max(1),
            next_ns: 0,
            skipped: 0,
        }
    }

    /// Number of samples due at or before `now`; the schedule moves past `now`.
    pub(crate) fn due(&mut self, now: SimTime) -> u64 {
        let now_ns = now.as_nanos();
        if now_ns < self.next_ns {
            return 0;
        }
        let due = ((now_ns - self.next_ns) / self.period_ns).saturating_add(1);
        let run = due.min(Self::MAX_CATCH_UP);
        self.skipped += due - run;
        self.next_ns = self
            .next_ns
            .saturating_add(due.saturating_mul(self.period_ns));
        run
    }

    /// Samples skipped because time jumped ahead by more than `MAX_CATCH_UP` periods.
    pub(crate) fn skipped(&self) -> u64 {
        self.skipped
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn w(f: [f64; 3], t: [f64; 3]) -> Wrench {
        Wrench {
            force_n: Vector3::from(f),
            torque_nm: Vector3::from(t),
        }
    }

    #[test]
    fn ideal_sensor_reads_the_true_wrench() {
        let mut m = Model::new(&Config::ideal(), Rng::seed_from_u64(1)).unwrap();
        let truth = w([1.0, -2.0, 3.5], [0.1, -0.2, 0.3]);
        let s = m.sample(&truth);
        assert_eq!(s.wrench, truth);
        assert!(!s.any_saturated());
    }

    #[test]
    fn bias_is_added_to_every_sample() {
        let cfg = Config {
            bias_force_n: [1.0, 2.0, 3.0],
            bias_torque_nm: [-0.1, 0.0, 0.2],
            ..Config::ideal()
        };
        let mut m = Model::new(&cfg, Rng::seed_from_u64(1)).unwrap();
        for _ in 0..3 {
            let s = m.sample(&Wrench::zero());
            assert_eq!(s.wrench, w([1.0, 2.0, 3.0], [-0.1, 0.0, 0.2]));
        }
    }

    #[test]
    fn saturation_clips_and_flags_only_the_offending_axes() {
        let mut m = Model::new(&Config::ideal(), Rng::seed_from_u64(1)).unwrap();
        let s = m.sample(&w([500.0, 0.0, -1e9], [0.0, f64::NAN, -31.0]));
        assert_eq!(s.wrench, w([300.0, 0.0, -300.0], [0.0, 0.0, -30.0]));
        assert_eq!(s.saturated, [true, false, true, false, true, true]);
        assert_eq!(m.non_finite_inputs(), 1);
        assert!(s.wrench.is_finite());
    }

    #[test]
    fn infinite_input_reads_zero_and_is_flagged() {
        let mut m = Model::new(&Config::ideal(), Rng::seed_from_u64(1)).unwrap();
        let s = m.sample(&w([f64::INFINITY, 0.0, 0.0], [0.0; 3]));
        assert!(s.saturated[0]);
        assert!(s.wrench.is_finite());
    }

    #[test]
    fn noise_has_the_configured_standard_deviation() {
        let cfg = Config {
            noise_std_force_n: [0.5, 0.0, 0.0],
            drift_std_force_n: [0.0; 3],
            drift_std_torque_nm: [0.0; 3],
            ..Config::default()
        };
        let mut m = Model::new(&cfg, Rng::seed_from_u64(9)).unwrap();
        let n = 20_000;
        let xs: Vec<f64> = (0..n)
            .map(|_| m.sample(&Wrench::zero()).wrench.force_n.x)
            .collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!(mean.abs() < 0.02, "mean {mean}");
        assert!((std - 0.5).abs() < 0.02, "std {std}");
    }

    #[test]
    fn drift_starts_at_zero_and_wanders_with_the_stationary_std() {
        let cfg = Config {
            noise_std_force_n: [0.0; 3],
            noise_std_torque_nm: [0.0; 3],
            drift_std_force_n: [1.0, 0.0, 0.0],
            drift_std_torque_nm: [0.0; 3],
            drift_time_constant_s: 0.01, // 10 samples at 1 kHz: decorrelates fast
            ..Config::default()
        };
        let mut m = Model::new(&cfg, Rng::seed_from_u64(3)).unwrap();
        assert_eq!(m.drift(), Wrench::zero());
        let n = 50_000;
        let xs: Vec<f64> = (0..n)
            .map(|_| m.sample(&Wrench::zero()).wrench.force_n.x)
            .collect();
        let tail = &xs[1000..];
        let mean = tail.iter().sum::<f64>() / tail.len() as f64;
        let std = (tail.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / tail.len() as f64).sqrt();
        assert!(mean.abs() < 0.1, "mean {mean}");
        assert!((std - 1.0).abs() < 0.1, "std {std}");
        // correlated: successive samples are close compared to the spread
        let step: f64 = tail.windows(2).map(|p| (p[1] - p[0]).abs()).sum::<f64>() / n as f64;
        assert!(step < 0.5, "step {step}");
        assert!(
            xs[0].abs() < 3.0 * (1.0 - (-0.2f64).exp()).sqrt(),
            "first {}",
            xs[0]
        );
    }

    #[test]
    fn same_seed_gives_the_same_samples() {
        let cfg = Config::default();
        let mut a = Model::new(&cfg, Rng::seed_from_u64(5)).unwrap();
        let mut b = Model::new(&cfg, Rng::seed_from_u64(5)).unwrap();
        let mut c = Model::new(&cfg, Rng::seed_from_u64(6)).unwrap();
        let truth = w([1.0, 2.0, 3.0], [0.0; 3]);
        let sa: Vec<_> = (0..10).map(|_| a.sample(&truth)).collect();
        let sb: Vec<_> = (0..10).map(|_| b.sample(&truth)).collect();
        let sc: Vec<_> = (0..10).map(|_| c.sample(&truth)).collect();
        assert_eq!(sa, sb);
        assert_ne!(sa, sc);
    }

    #[test]
    fn invalid_configs_are_rejected_naming_the_field() {
        let d = Config::default;
        let cases: Vec<(Config, &str)> = vec![
            (
                Config {
                    sample_rate_hz: 0.0,
                    ..d()
                },
                "sensor.sample_rate_hz",
            ),
            (
                Config {
                    sample_rate_hz: f64::NAN,
                    ..d()
                },
                "sensor.sample_rate_hz",
            ),
            (
                Config {
                    sample_rate_hz: 1e6,
                    ..d()
                },
                "sensor.sample_rate_hz",
            ),
            (
                Config {
                    noise_std_force_n: [0.0, -0.1, 0.0],
                    ..d()
                },
                "sensor.noise_std_force_n",
            ),
            (
                Config {
                    noise_std_torque_nm: [f64::INFINITY, 0.0, 0.0],
                    ..d()
                },
                "sensor.noise_std_torque_nm",
            ),
            (
                Config {
                    bias_force_n: [101.0, 0.0, 0.0],
                    ..d()
                },
                "sensor.bias_force_n",
            ),
            (
                Config {
                    bias_torque_nm: [0.0, 0.0, -11.0],
                    ..d()
                },
                "sensor.bias_torque_nm",
            ),
            (
                Config {
                    drift_std_force_n: [0.0, 0.0, 51.0],
                    ..d()
                },
                "sensor.drift_std_force_n",
            ),
            (
                Config {
                    drift_std_torque_nm: [-1.0, 0.0, 0.0],
                    ..d()
                },
                "sensor.drift_std_torque_nm",
            ),
            (
                Config {
                    drift_time_constant_s: 0.0,
                    ..d()
                },
                "sensor.drift_time_constant_s",
            ),
            (
                Config {
                    saturation_force_n: [300.0, 0.0, 300.0],
                    ..d()
                },
                "sensor.saturation_force_n",
            ),
            (
                Config {
                    saturation_torque_nm: [30.0, 30.0, f64::NAN],
                    ..d()
                },
                "sensor.saturation_torque_nm",
            ),
        ];
        for (cfg, field) in cases {
            match cfg.validate() {
                Err(ConfigError::OutOfBounds { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: expected OutOfBounds, got {other:?}"),
            }
            assert!(Model::new(&cfg, Rng::seed_from_u64(0)).is_err());
        }
        assert!(Config::default().validate().is_ok());
        assert!(Config::ideal().validate().is_ok());
    }

    #[test]
    fn config_deserialises_with_defaults_and_rejects_unknown_fields() {
        let cfg: Config = toml::from_str("sample_rate_hz = 100.0").unwrap();
        assert_eq!(cfg.sample_rate_hz, 100.0);
        assert_eq!(cfg.saturation_force_n, [300.0; 3]);
        assert!(toml::from_str::<Config>("sample_rate = 100.0").is_err());
    }

    #[test]
    fn sample_clock_counts_due_samples_and_bounds_catch_up() {
        let mut c = SampleClock::new(1_000_000);
        assert_eq!(c.due(SimTime::ZERO), 1);
        assert_eq!(c.due(SimTime::from_micros(999)), 0);
        assert_eq!(c.due(SimTime::from_millis(1)), 1);
        assert_eq!(c.due(SimTime::from_millis(4)), 3);
        assert_eq!(c.due(SimTime::from_millis(1000)), SampleClock::MAX_CATCH_UP);
        assert_eq!(c.skipped(), 996 - SampleClock::MAX_CATCH_UP);
        assert_eq!(c.due(SimTime::from_millis(1000)), 0);
        assert_eq!(c.due(SimTime::from_millis(1001)), 1);
        let mut far = SampleClock::new(1);
        assert_eq!(far.due(SimTime(u64::MAX)), SampleClock::MAX_CATCH_UP);
        assert!(
            far.due(SimTime(u64::MAX)) <= 1,
            "the end of time does not loop"
        );
    }
}
