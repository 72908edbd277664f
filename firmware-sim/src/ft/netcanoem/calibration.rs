//! Calibrations: the matrix and counts per unit that turn gauge readings into a wrench.

use nalgebra::{Matrix6, Vector6};

use super::Error;
use crate::Wrench;
use crate::ft::sensor;

/// One calibration: the 6x6 matrix and the counts per unit (see the module docs).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Calibration {
    /// Rows Fx Fy Fz Tx Ty Tz, columns SG0..SG5: output counts per gauge count. Default: a
    /// diagonally dominant matrix with 10000 on the force and 1000 on the torque diagonal
    /// and up to 2 % cross-coupling, so ±30000 gauge counts span about ±300 N and ±30 N m.
    /// Bounds: every entry finite with magnitude `<= 1e9`; the matrix must have full rank
    /// (smallest/largest singular value `> 1e-6`).
    pub matrix: [[f32; 6]; 6],
    /// Output counts per newton. Default 1_000_000. Bounds: `1..=u32::MAX`.
    pub counts_per_force: u32,
    /// Output counts per newton-metre. Default 1_000_000. Bounds: `1..=u32::MAX`.
    pub counts_per_torque: u32,
}

impl Default for Calibration {
    fn default() -> Self {
        Calibration {
            matrix: [
                [10000.0, 120.0, -85.0, 40.0, -210.0, 15.0],
                [-95.0, 10050.0, 60.0, 180.0, -30.0, -70.0],
                [35.0, -40.0, 9900.0, -25.0, 55.0, 90.0],
                [4.0, -12.0, 3.0, 1000.0, 9.0, -6.0],
                [11.0, 2.5, -7.0, -8.0, 1010.0, 5.0],
                [-3.0, 6.0, 8.5, 4.0, -2.0, 995.0],
            ],
            counts_per_force: 1_000_000,
            counts_per_torque: 1_000_000,
        }
    }
}

impl Calibration {
    /// The matrix in `f64`.
    pub fn matrix_f64(&self) -> Matrix6<f64> {
        Matrix6::from_fn(|r, c| f64::from(self.matrix[r][c]))
    }

    /// Checks the documented bounds; returns the inverse of the matrix.
    pub fn validate(&self) -> Result<Matrix6<f64>, sensor::ConfigError> {
        if self
            .matrix
            .iter()
            .flatten()
            .any(|x| !x.is_finite() || x.abs() > 1e9)
        {
            return Err(sensor::ConfigError::out_of_bounds(
                "calibration.matrix",
                self.matrix,
                "every entry finite with magnitude <= 1e9",
            ));
        }
        if self.counts_per_force == 0 {
            return Err(sensor::ConfigError::out_of_bounds(
                "calibration.counts_per_force",
                self.counts_per_force,
                "1..=4294967295",
            ));
        }
        if self.counts_per_torque == 0 {
            return Err(sensor::ConfigError::out_of_bounds(
                "calibration.counts_per_torque",
                self.counts_per_torque,
                "1..=4294967295",
            ));
        }
        let m = self.matrix_f64();
        let sv = m.singular_values();
        let (lo, hi) = sv.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), &s| {
            (lo.min(s), hi.max(s))
        });
        let ratio = if hi > 0.0 { lo / hi } else { 0.0 };
        match m.try_inverse() {
            Some(inv) if ratio > 1e-6 => Ok(inv),
            _ => Err(sensor::ConfigError::CalibrationNotInvertible { ratio }),
        }
    }
}

/// Host-side conversion of a gauge reading to a wrench:
/// `[F*cpf; T*cpt] = C * (gauges - gauge_bias)`, forces divided by `counts_per_force`,
/// moments by `counts_per_torque`. `gauge_bias` is the host's tare reading (zeros for none).
/// Pure; errors only when a counts-per-unit value is zero.
pub fn wrench_from_gauges(
    gauges: &[i16; 6],
    gauge_bias: &[f64; 6],
    calibration: &Calibration,
) -> Result<Wrench, Error> {
    if calibration.counts_per_force == 0 || calibration.counts_per_torque == 0 {
        return Err(Error::ZeroCountsPerUnit);
    }
    let sg = Vector6::from_fn(|i, _| f64::from(gauges[i]) - gauge_bias[i]);
    let mut counts = calibration.matrix_f64() * sg;
    let cpf = f64::from(calibration.counts_per_force);
    let cpt = f64::from(calibration.counts_per_torque);
    for i in 0..3 {
        counts[i] /= cpf;
        counts[i + 3] /= cpt;
    }
    Ok(Wrench::from_vector(&counts))
}
