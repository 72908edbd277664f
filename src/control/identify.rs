//! Identification of the arm's velocity response: a first-order-plus-dead-time model fitted to
//! a commanded step and the twist the arm executed.
//!
//! The paper identifies the Mico in velocity mode by commanding a step on each tool axis and
//! comparing it with the executed velocity (its Fig. 2). The bench's arm model is such a
//! system: each joint velocity follows its target with a first-order lag (`tau`, 50 ms by
//! default), and a command waits in the FIFO for the next 10 ms DSP cycle. Seen from the
//! controller, a command sent at `t0` moves the tool as
//!
//! ```text
//! y(t) = K u                                   t <  t0 + L
//! y(t) = K (u + du (1 - exp(-(t - t0 - L) / tau)))   t >= t0 + L
//! ```
//!
//! for a change `du` of the held input `u`, with gain `K` (1 for an arm that executes what it is
//! told), dead time `L` (transport to the arm plus the wait for its DSP cycle) and time constant
//! `tau`. [`fit_fopdt`] finds `K`, `L` and `tau` by least squares; [`find_steps`] finds the
//! steps in a recorded command, and [`fit_steps`] fits each one.
//!
//! # How the fit works
//!
//! For a given `(L, tau)` the model is linear in `K`, so `K` and the residual follow in closed
//! form (`K = sum(y b) / sum(b^2)` with `b` the unit-gain response). That leaves two parameters:
//! a grid over the bounds (51 dead times by 61 log-spaced time constants) picks a start, and a
//! Nelder-Mead simplex in `(L, ln tau)`, kept inside the bounds, refines it. Everything is
//! deterministic and allocation-free after the inputs are given.

use serde::Serialize;

use crate::control::open_loop::Axis;

/// A first-order-plus-dead-time model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Fopdt {
    /// Steady-state gain (output per unit input; dimensionless for a velocity command).
    pub gain: f64,
    /// Dead time `L` (s).
    pub dead_time_s: f64,
    /// Time constant `tau` (s).
    pub time_constant_s: f64,
}

/// A held input as its changes: the level before the first change, then `(time, change)`.
#[derive(Debug, Clone, PartialEq)]
struct Edges {
    initial: f64,
    changes: Vec<(f64, f64)>,
}

impl Edges {
    /// The changes of the zero-order-hold series `input` (`u_k` holds from `t_k` to
    /// `t_{k+1}`; before `t_0` the level is `u_0`, at rest).
    fn of(input: &[(f64, f64)]) -> Edges {
        let initial = input.first().map_or(0.0, |p| p.1);
        let mut level = initial;
        let mut changes = Vec::new();
        for &(t, u) in input {
            if u != level {
                changes.push((t, u - level));
                level = u;
            }
        }
        Edges { initial, changes }
    }

    /// The unit-gain response at `t` for dead time `l` and time constant `tau`.
    fn unit_response(&self, t: f64, l: f64, tau: f64) -> f64 {
        let mut y = self.initial;
        for &(t0, du) in &self.changes {
            let s = t - t0 - l;
            if s > 0.0 {
                y += du * (1.0 - (-s / tau).exp());
            }
        }
        y
    }
}

impl Fopdt {
    /// The model's output at `t` for the held input `input` (see [`fit_fopdt`]).
    pub fn response(&self, input: &[(f64, f64)], t: f64) -> f64 {
        self.gain * Edges::of(input).unit_response(t, self.dead_time_s, self.time_constant_s)
    }
}

/// The search range of [`fit_fopdt`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FitBounds {
    /// Largest dead time tried (s); the smallest is 0.
    pub max_dead_time_s: f64,
    /// Smallest time constant tried (s), above 0.
    pub min_time_constant_s: f64,
    /// Largest time constant tried (s).
    pub max_time_constant_s: f64,
}

impl Default for FitBounds {
    /// Dead time 0-250 ms, time constant 1 ms-2 s: a wide margin around the arm's 10 ms and
    /// 50 ms.
    fn default() -> Self {
        FitBounds {
            max_dead_time_s: 0.25,
            min_time_constant_s: 1e-3,
            max_time_constant_s: 2.0,
        }
    }
}

/// A fitted model and how well it fits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Fit {
    /// The model.
    #[serde(flatten)]
    pub model: Fopdt,
    /// Root mean square of `y - model` over the samples (the output's unit).
    pub rms_residual: f64,
    /// Output samples fitted.
    pub samples: usize,
}

/// Why a fit could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FitError {
    /// Too few output samples.
    #[error("{got} output samples, at least {need} are needed to fit three parameters")]
    TooFewSamples {
        /// Samples given.
        got: usize,
        /// Fewest accepted.
        need: usize,
    },
    /// The input never changes, or changes only after the last sample.
    #[error("the input does not change within the samples: there is no response to fit")]
    NoExcitation,
    /// A non-finite time or value, or bounds that are not a range.
    #[error("{0}")]
    Invalid(&'static str),
}

/// Fewest output samples [`fit_fopdt`] accepts.
pub const MIN_SAMPLES: usize = 8;

/// Sum of squares and gain of the best `K` for `(l, tau)`: `(sse, K)`.
fn cost(edges: &Edges, output: &[(f64, f64)], l: f64, tau: f64) -> (f64, f64) {
    let (mut yb, mut bb, mut yy) = (0.0, 0.0, 0.0);
    for &(t, y) in output {
        let b = edges.unit_response(t, l, tau);
        yb += y * b;
        bb += b * b;
        yy += y * y;
    }
    if bb <= 0.0 {
        return (yy, 0.0);
    }
    let k = yb / bb;
    ((yy - k * yb).max(0.0), k)
}

/// Fits a first-order-plus-dead-time model to the response `output` (`(t, y)` samples) of
/// the held input `input` (`(t, u)`: `u` holds from its time to the next sample's; before the
/// first sample the system is at rest at that level). Times in seconds on one clock; the
/// output in the input's unit times the gain.
///
/// The gain, the dead time within `[0, max_dead_time_s]` and the time constant within
/// `[min_time_constant_s, max_time_constant_s]` minimise the sum of squared residuals.
pub fn fit_fopdt(
    input: &[(f64, f64)],
    output: &[(f64, f64)],
    bounds: &FitBounds,
) -> Result<Fit, FitError> {
    if output.len() < MIN_SAMPLES {
        return Err(FitError::TooFewSamples {
            got: output.len(),
            need: MIN_SAMPLES,
        });
    }
    let finite = |s: &[(f64, f64)]| s.iter().all(|(t, v)| t.is_finite() && v.is_finite());
    if !finite(input) || !finite(output) {
        return Err(FitError::Invalid("a time or a value is not finite"));
    }
    let b = bounds;
    if !(b.max_dead_time_s >= 0.0
        && b.min_time_constant_s > 0.0
        && b.max_time_constant_s >= b.min_time_constant_s
        && b.max_time_constant_s.is_finite())
    {
        return Err(FitError::Invalid(
            "the bounds must be 0 <= dead time, 0 < min time constant <= max time constant",
        ));
    }
    let edges = Edges::of(input);
    let last = output.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    if !edges.changes.iter().any(|&(t, _)| t < last) {
        return Err(FitError::NoExcitation);
    }
    let (ln_lo, ln_hi) = (b.min_time_constant_s.ln(), b.max_time_constant_s.ln());
    let clamp = |p: [f64; 2]| [p[0].clamp(0.0, b.max_dead_time_s), p[1].clamp(ln_lo, ln_hi)];
    let f = |p: [f64; 2]| {
        let p = clamp(p);
        cost(&edges, output, p[0], p[1].exp()).0
    };
    // The grid's best point starts the simplex.
    let (nl, nt) = (51, 61);
    let mut best = ([0.0, ln_lo], f64::INFINITY);
    for i in 0..nl {
        for j in 0..nt {
            let p = [
                b.max_dead_time_s * i as f64 / (nl - 1) as f64,
                ln_lo + (ln_hi - ln_lo) * j as f64 / (nt - 1) as f64,
            ];
            let c = f(p);
            if c < best.1 {
                best = (p, c);
            }
        }
    }
    let step = [
        (b.max_dead_time_s / (nl - 1) as f64).max(1e-6),
        ((ln_hi - ln_lo) / (nt - 1) as f64).max(1e-3),
    ];
    let p = clamp(nelder_mead(&f, best.0, step));
    let (sse, gain) = cost(&edges, output, p[0], p[1].exp());
    Ok(Fit {
        model: Fopdt {
            gain,
            dead_time_s: p[0],
            time_constant_s: p[1].exp(),
        },
        rms_residual: (sse / output.len() as f64).sqrt(),
        samples: output.len(),
    })
}

/// Minimises `f` over two parameters from `start` with an initial simplex of `step` (the
/// standard reflection, expansion, contraction and shrink coefficients 1, 2, 1/2, 1/2), for
/// at most 400 iterations or until the simplex's values agree to 1e-15 of the best.
fn nelder_mead(f: &impl Fn([f64; 2]) -> f64, start: [f64; 2], step: [f64; 2]) -> [f64; 2] {
    let mut s = [
        start,
        [start[0] + step[0], start[1]],
        [start[0], start[1] + step[1]],
    ];
    let mut v = s.map(f);
    let lerp =
        |a: [f64; 2], b: [f64; 2], k: f64| [a[0] + k * (b[0] - a[0]), a[1] + k * (b[1] - a[1])];
    for _ in 0..400 {
        let mut idx = [0, 1, 2];
        idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
        s = idx.map(|i| s[i]);
        v = idx.map(|i| v[i]);
        if (v[2] - v[0]).abs() <= 1e-15 * v[0].abs().max(1e-300) {
            break;
        }
        let centroid = lerp(s[0], s[1], 0.5);
        let reflected = lerp(centroid, s[2], -1.0);
        let fr = f(reflected);
        if fr < v[0] {
            let expanded = lerp(centroid, s[2], -2.0);
            let fe = f(expanded);
            (s[2], v[2]) = if fe < fr {
                (expanded, fe)
            } else {
                (reflected, fr)
            };
        } else if fr < v[1] {
            (s[2], v[2]) = (reflected, fr);
        } else {
            let contracted = if fr < v[2] {
                lerp(centroid, reflected, 0.5)
            } else {
                lerp(centroid, s[2], 0.5)
            };
            let fc = f(contracted);
            if fc < v[2].min(fr) {
                (s[2], v[2]) = (contracted, fc);
            } else {
                for k in 1..3 {
                    s[k] = lerp(s[0], s[k], 0.5);
                    v[k] = f(s[k]);
                }
            }
        }
    }
    let best = (0..3).min_by(|&a, &b| v[a].total_cmp(&v[b])).unwrap_or(0);
    s[best]
}

/// A step found in a recorded command: one axis at a constant value, every other axis zero,
/// from rest and back to rest.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CommandStep {
    /// The axis stepped.
    pub axis: Axis,
    /// When the value was first commanded (s).
    pub start_s: f64,
    /// When zero was commanded again (s).
    pub end_s: f64,
    /// The value (m/s or rad/s).
    pub value: f64,
}

/// The steps in a command series (`(t, [vx vy vz wx wy wz])`, each value held until the next
/// sample, as the arm client sends them): every stretch where exactly one component is
/// non-zero and constant, entered from and left to an all-zero command. A stretch where
/// several components move, or one changes value, is not a step; one still open at the end of
/// the series is not either.
pub fn find_steps(command: &[(f64, [f64; 6])]) -> Vec<CommandStep> {
    let mut steps = Vec::new();
    // `Some(Some(step))`: a candidate step; `Some(None)`: busy with something else, wait for
    // rest; `None`: at rest.
    let mut open: Option<Option<CommandStep>> = None;
    for &(t, v) in command {
        let nonzero: Vec<usize> = (0..6).filter(|&i| v[i] != 0.0).collect();
        open = match (open, nonzero.as_slice()) {
            (Some(Some(s)), []) => {
                steps.push(CommandStep { end_s: t, ..s });
                None
            }
            (_, []) => None,
            (None, [i]) => Some(Some(CommandStep {
                axis: Axis::ALL[*i],
                start_s: t,
                end_s: t,
                value: v[*i],
            })),
            (Some(Some(s)), [i]) if *i == s.axis.index() && v[*i] == s.value => Some(Some(s)),
            _ => Some(None),
        };
    }
    steps
}

/// A fitted step: the command step and the model fitted to the executed response.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepFit {
    /// The step.
    #[serde(flatten)]
    pub step: CommandStep,
    /// The model fitted to the executed velocity on the step's axis.
    #[serde(flatten)]
    pub fit: Fit,
}

/// How much of the rest before a step [`fit_steps`] includes (s).
pub const REST_BEFORE_S: f64 = 0.1;

/// Finds the steps of `command` and fits each one to the `executed` samples on its axis (both
/// `(t, [vx vy vz wx wy wz])` in one frame): from [`REST_BEFORE_S`] before the step (or the
/// end of the previous one) to as long after its end as the step lasted (or the start of the
/// next one), so the rise and the fall back to zero are both fitted. Steps with fewer than
/// [`MIN_SAMPLES`] samples in their window are left out.
pub fn fit_steps(
    command: &[(f64, [f64; 6])],
    executed: &[(f64, [f64; 6])],
    bounds: &FitBounds,
) -> Vec<StepFit> {
    let steps = find_steps(command);
    let mut fits = Vec::with_capacity(steps.len());
    for (k, s) in steps.iter().enumerate() {
        let lo = k
            .checked_sub(1)
            .map_or(f64::NEG_INFINITY, |p| steps[p].end_s)
            .max(s.start_s - REST_BEFORE_S);
        let hi = steps
            .get(k + 1)
            .map_or(f64::INFINITY, |n| n.start_s)
            .min(s.end_s + (s.end_s - s.start_s));
        let input = [(lo, 0.0), (s.start_s, s.value), (s.end_s, 0.0)];
        let output: Vec<(f64, f64)> = executed
            .iter()
            .filter(|(t, _)| (lo..hi).contains(t))
            .map(|(t, v)| (*t, v[s.axis.index()]))
            .collect();
        if let Ok(fit) = fit_fopdt(&input, &output, bounds) {
            fits.push(StepFit { step: *s, fit });
        }
    }
    fits
}

/// What an open-loop run keeps for [`fit_steps`]: the command's changes and every executed
/// twist, in capacity reserved up front, so logging from the tick never allocates. Samples
/// beyond the capacity are counted, not kept.
#[derive(Debug, Clone)]
pub struct ResponseLog {
    command: Vec<(f64, [f64; 6])>,
    executed: Vec<(f64, [f64; 6])>,
    dropped: u64,
}

impl ResponseLog {
    /// Room for `changes` command changes and `samples` executed twists.
    pub fn with_capacity(changes: usize, samples: usize) -> Self {
        ResponseLog {
            command: Vec::with_capacity(changes),
            executed: Vec::with_capacity(samples),
            dropped: 0,
        }
    }

    fn push(v: &mut Vec<(f64, [f64; 6])>, dropped: &mut u64, t_s: f64, x: [f64; 6]) {
        if v.len() < v.capacity() {
            v.push((t_s, x));
        } else {
            *dropped += 1;
        }
    }

    /// A command sent at `t_s`; kept only when it differs from the last one kept (the series
    /// is held between changes).
    pub fn command(&mut self, t_s: f64, twist: [f64; 6]) {
        if self.command.last().is_none_or(|(_, last)| *last != twist) {
            Self::push(&mut self.command, &mut self.dropped, t_s, twist);
        }
    }

    /// A twist the arm executed, as its report arrived at `t_s`.
    pub fn executed(&mut self, t_s: f64, twist: [f64; 6]) {
        Self::push(&mut self.executed, &mut self.dropped, t_s, twist);
    }

    /// The command's changes, `(t, [vx vy vz wx wy wz])`.
    pub fn command_series(&self) -> &[(f64, [f64; 6])] {
        &self.command
    }

    /// The executed twists.
    pub fn executed_series(&self) -> &[(f64, [f64; 6])] {
        &self.executed
    }

    /// Samples that found no room.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// The steps and their fits (see [`fit_steps`]).
    pub fn fit(&self, bounds: &FitBounds) -> Vec<StepFit> {
        fit_steps(&self.command, &self.executed, bounds)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use firmware_sim::util::rng::Rng;

    /// Samples of `model`'s response to `input` every `dt_s` over `[t0, t1)`, with white
    /// noise of standard deviation `noise`.
    fn sampled(
        model: &Fopdt,
        input: &[(f64, f64)],
        (t0, t1, dt_s): (f64, f64, f64),
        noise: f64,
        rng: &mut Rng,
    ) -> Vec<(f64, f64)> {
        let n = ((t1 - t0) / dt_s).round() as usize;
        (0..n)
            .map(|k| {
                let t = t0 + k as f64 * dt_s;
                (t, model.response(input, t) + noise * rng.normal())
            })
            .collect()
    }

    #[test]
    fn the_fit_recovers_known_parameters_from_noisy_samples() {
        let cases = [
            // (gain, dead time, tau, sample period, noise as a fraction of the step)
            (1.0, 0.010, 0.050, 0.010, 0.0),
            (0.97, 0.012, 0.050, 0.010, 0.01),
            (1.02, 0.004, 0.080, 0.001, 0.02),
            (0.8, 0.030, 0.020, 0.002, 0.02),
            (1.0, 0.0, 0.150, 0.005, 0.01),
        ];
        let mut rng = Rng::seed_from_u64(7);
        for (gain, l, tau, dt, noise) in cases {
            let truth = Fopdt {
                gain,
                dead_time_s: l,
                time_constant_s: tau,
            };
            let u = 0.02;
            let input = [(0.0, 0.0), (0.1, u), (0.6, 0.0)];
            let out = sampled(&truth, &input, (0.0, 1.1, dt), noise * u, &mut rng);
            let fit = fit_fopdt(&input, &out, &FitBounds::default()).unwrap();
            let m = fit.model;
            let case = format!("{truth:?} noise {noise}: {fit:?}");
            // Tolerances: exact data is recovered to the optimiser's precision; with noise,
            // a few percent of tau and a fraction of a sample period in L (each sample is
            // independent, so the error shrinks with the number of samples on the edges).
            let (tol_k, tol_l, tol_tau) = if noise == 0.0 {
                (1e-6, 1e-5, 1e-5)
            } else {
                (0.01, 0.3 * dt.max(0.004), 0.06 * tau)
            };
            assert!((m.gain - gain).abs() < tol_k, "gain: {case}");
            assert!((m.dead_time_s - l).abs() < tol_l, "dead time: {case}");
            assert!((m.time_constant_s - tau).abs() < tol_tau, "tau: {case}");
            assert!(
                fit.rms_residual <= noise * u * 1.3 + 1e-9,
                "residual: {case}"
            );
        }
    }

    #[test]
    fn a_fit_without_a_response_to_fit_is_refused() {
        let out: Vec<(f64, f64)> = (0..20).map(|k| (k as f64 * 0.01, 0.0)).collect();
        let b = FitBounds::default();
        assert_eq!(
            fit_fopdt(&[(0.0, 0.0), (5.0, 1.0)], &out, &b),
            Err(FitError::NoExcitation)
        );
        assert!(matches!(
            fit_fopdt(&[(0.0, 0.0), (0.05, 1.0)], &out[..3], &b),
            Err(FitError::TooFewSamples { got: 3, .. })
        ));
        let mut bad = out.clone();
        bad[4].1 = f64::NAN;
        assert!(matches!(
            fit_fopdt(&[(0.0, 0.0), (0.05, 1.0)], &bad, &b),
            Err(FitError::Invalid(_))
        ));
    }

    #[test]
    fn steps_are_found_only_from_rest_on_one_axis_at_one_value() {
        let z = [0.0; 6];
        let on = |i: usize, v: f64| {
            let mut x = z;
            x[i] = v;
            x
        };
        let mut two = on(0, 0.01);
        two[1] = 0.01;
        let cmd = [
            (0.0, z),
            (0.5, on(0, 0.02)),
            (1.0, z),
            (1.5, two),
            (1.7, on(0, 0.01)),
            (2.0, z),
            (2.5, on(5, -0.3)),
            (2.8, on(5, -0.2)),
            (3.0, z),
            (3.5, on(4, 0.1)),
            (4.0, z),
            (4.5, on(2, 0.01)),
        ];
        let steps = find_steps(&cmd);
        let found: Vec<(Axis, f64, f64, f64)> = steps
            .iter()
            .map(|s| (s.axis, s.start_s, s.end_s, s.value))
            .collect();
        assert_eq!(
            found,
            vec![(Axis::Vx, 0.5, 1.0, 0.02), (Axis::Wy, 3.5, 4.0, 0.1)]
        );
    }

    #[test]
    fn each_step_is_fitted_on_its_own_axis_in_its_own_window() {
        let truth = Fopdt {
            gain: 1.0,
            dead_time_s: 0.01,
            time_constant_s: 0.05,
        };
        let mut log = ResponseLog::with_capacity(16, 1000);
        let steps = [(1usize, 0.5, 0.03), (4, 1.5, -0.2)];
        for k in 0..300 {
            let t = k as f64 * 0.01;
            let mut cmd = [0.0; 6];
            let mut exec = [0.0; 6];
            for &(axis, start, value) in &steps {
                let input = [(0.0, 0.0), (start, value), (start + 0.5, 0.0)];
                if (start..start + 0.5).contains(&t) {
                    cmd[axis] = value;
                }
                exec[axis] = truth.response(&input, t);
            }
            log.command(t, cmd);
            log.executed(t, exec);
        }
        assert_eq!(log.command_series().len(), 5, "only the changes are kept");
        let fits = log.fit(&FitBounds::default());
        assert_eq!(fits.len(), 2);
        for (f, &(axis, start, value)) in fits.iter().zip(&steps) {
            assert_eq!(
                (f.step.axis.index(), f.step.start_s, f.step.value),
                (axis, start, value)
            );
            assert!((f.fit.model.time_constant_s - 0.05).abs() < 1e-4, "{f:?}");
            assert!((f.fit.model.dead_time_s - 0.01).abs() < 1e-4, "{f:?}");
        }
        let mut full = ResponseLog::with_capacity(1, 1);
        full.executed(0.0, [0.0; 6]);
        full.executed(0.1, [0.0; 6]);
        assert_eq!((full.executed_series().len(), full.dropped()), (1, 1));
    }
}
