//! The kinematics interface the arm firmware uses, and the damped-least-squares inverse.

use nalgebra::{Isometry3, Matrix6, Vector6};

/// Forward kinematics and the geometric Jacobian of a 6-joint serial arm.
pub trait Kinematics {
    /// Tool pose in the base frame, and the geometric Jacobian in the base frame: rows
    /// `[v_x v_y v_z w_x w_y w_z]` (linear first), reference point at the tool origin, so
    /// `twist_base = J * qdot`.
    fn fk_jacobian(&self, q: &Vector6<f64>) -> (Isometry3<f64>, Matrix6<f64>);

    /// Tool pose in the base frame.
    fn fk(&self, q: &Vector6<f64>) -> Isometry3<f64> {
        self.fk_jacobian(q).0
    }
}

/// Result of a damped-least-squares inversion (paper eq. 4, damped).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DlsSolution {
    /// Joint velocities (rad/s) that best realise the requested twist.
    pub qdot_radps: Vector6<f64>,
    /// Smallest singular value of the Jacobian.
    pub sigma_min: f64,
    /// Damping actually applied (lambda, same unit as the singular values).
    pub damping: f64,
    /// True when `sigma_min` fell below the singular-region threshold and damping was applied.
    pub near_singular: bool,
}

/// Damped least squares: `qdot = J^T (J J^T + lambda^2 I)^-1 * twist`, the same as
/// `(J^T J + lambda^2 I)^-1 J^T twist` and, through the SVD `J = U S V^T`,
/// `sum_i sigma_i / (sigma_i^2 + lambda^2) * v_i u_i^T twist`.
///
/// The damping follows Maciejewski and Klein: zero while the smallest singular value is at or
/// above `sigma_threshold`, rising smoothly to `lambda_max` as it reaches zero
/// (`lambda^2 = (1 - (sigma_min / sigma_threshold)^2) lambda_max^2`), so away from
/// singularities the result equals the exact inverse (paper eq. 4 with `J^+ = J^-1` for a
/// square, full-rank 6x6 Jacobian) and near one the joint speeds stay bounded.
///
/// # How it is computed
///
/// An SVD of a 6x6 matrix costs several microseconds, too much for a 10 ms DSP cycle that the
/// bench runs at thousands of times real time, so the usual path avoids it:
///
/// 1. `A = J^T J` and its Cholesky factor `A = L L^T`;
/// 2. `sigma_min^2`, the smallest eigenvalue of `A`, by shifted inverse iteration (started
///    from the LINPACK condition-estimator vector, which is rich in the weakest direction)
///    inside a bracket that is proven at every step: the Rayleigh quotient `x^T A x` of the
///    unit iterate is never below the smallest eigenvalue, and a shift `s` for which
///    `A - s I` has a Cholesky factor is never above it. The shift tried next is the Rayleigh
///    quotient minus the residual `|A x - (x^T A x) x|`; once it succeeds the convergence is
///    superlinear. It stops when the bracket is narrower than `1e-10 x^T A x` (plus rounding,
///    `16 eps trace(A)`), typically after 3 to 6 steps on the Mico, and takes the Rayleigh
///    quotient, so `sigma_min` is within about 1e-9 relative of the exact value;
/// 3. the damped system `(A + lambda^2 I) qdot = J^T twist` by Cholesky when `lambda > 0`;
///    undamped, `A qdot = J^T twist` with one step of iterative refinement on the residual
///    `twist - J qdot`, which restores the accuracy of a direct solve of `J qdot = twist`.
///
/// Squaring `J` costs precision in its smallest singular values, so the fast path only runs
/// while `sigma_min^2 >= 1e-6 trace(A)` (a condition number of at least 1000, at most
/// 2450); below that, and whenever a step fails (`A` not positive definite, no convergence
/// in 48 steps, as can happen when the two smallest singular values nearly coincide, or a
/// non-finite result), the SVD is used instead. The fast path agrees with an independent
/// reference (the singular values, and the damped problem solved by QR) to within 2e-9
/// relative in `sigma_min` and 1e-9 in `qdot` (tested on Mico Jacobians and on matrices with
/// set singular values).
pub fn dls(
    j: &Matrix6<f64>,
    twist: &Vector6<f64>,
    sigma_threshold: f64,
    lambda_max: f64,
) -> DlsSolution {
    dls_fast(j, twist, sigma_threshold, lambda_max)
        .unwrap_or_else(|| dls_svd(j, twist, sigma_threshold, lambda_max))
}

/// Most inverse-iteration steps [`dls`] takes before it falls back to the SVD.
const DLS_MAX_ITERATIONS: usize = 48;

/// `lambda^2` and the near-singular flag of the Maciejewski-Klein ramp.
#[inline]
fn damping_ramp(sigma_min: f64, sigma_threshold: f64, lambda_max: f64) -> (f64, bool) {
    if sigma_min < sigma_threshold {
        let r = sigma_min / sigma_threshold;
        ((1.0 - r * r) * lambda_max * lambda_max, true)
    } else {
        (0.0, false)
    }
}

/// A symmetric 6x6 matrix or a lower-triangular factor, rows of plain arrays.
type Mat6 = [[f64; 6]; 6];

/// Lower Cholesky factor of `a - shift I` (lower triangle of `a` read), with the reciprocals
/// of its diagonal; `None` unless positive definite (also for NaN).
#[inline]
#[allow(clippy::needless_range_loop)] // index loops read like the textbook recurrences
fn cholesky(a: &Mat6, shift: f64) -> Option<(Mat6, [f64; 6])> {
    let mut l = [[0.0; 6]; 6];
    let mut inv_d = [0.0; 6];
    for i in 0..6 {
        for k in 0..i {
            let mut s = a[i][k];
            for p in 0..k {
                s -= l[i][p] * l[k][p];
            }
            l[i][k] = s * inv_d[k];
        }
        let mut s = a[i][i] - shift;
        for p in 0..i {
            s -= l[i][p] * l[i][p];
        }
        // `s <= 0` and NaN: not positive definite.
        if s.partial_cmp(&0.0) != Some(core::cmp::Ordering::Greater) {
            return None;
        }
        let d = s.sqrt();
        l[i][i] = d;
        inv_d[i] = 1.0 / d;
    }
    Some((l, inv_d))
}

/// Solves `L L^T x = b`.
#[inline]
fn cholesky_solve(l: &Mat6, inv_d: &[f64; 6], b: &[f64; 6]) -> [f64; 6] {
    let mut y = [0.0; 6];
    for i in 0..6 {
        let mut s = b[i];
        for p in 0..i {
            s -= l[i][p] * y[p];
        }
        y[i] = s * inv_d[i];
    }
    for i in (0..6).rev() {
        let mut s = y[i];
        for p in i + 1..6 {
            s -= l[p][i] * y[p];
        }
        y[i] = s * inv_d[i];
    }
    y
}

#[inline]
fn dot6(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    let mut s = 0.0;
    for i in 0..6 {
        s += a[i] * b[i];
    }
    s
}

/// The columns of `J` as arrays (nalgebra stores column-major), `A = J^T J` and its trace.
#[inline]
fn normal_matrix(j: &Matrix6<f64>) -> (Mat6, Mat6, f64) {
    let mut cols = [[0.0; 6]; 6];
    for (c, col) in cols.iter_mut().enumerate() {
        for (r, x) in col.iter_mut().enumerate() {
            *x = j[(r, c)];
        }
    }
    let mut a = [[0.0; 6]; 6];
    let mut trace = 0.0;
    for i in 0..6 {
        for k in 0..=i {
            let v = dot6(&cols[i], &cols[k]);
            a[i][k] = v;
            a[k][i] = v;
        }
        trace += a[i][i];
    }
    (cols, a, trace)
}

/// The start of the inverse iteration: solve `L z = e` with `e_i = +-1` chosen to make `z`
/// grow (LINPACK's estimator), then `L^T w = z`; `w` is dominated by the eigenvector of the
/// smallest eigenvalue.
#[inline]
fn linpack_start(l: &Mat6, inv_d: &[f64; 6]) -> [f64; 6] {
    let mut x = [0.0; 6];
    for i in 0..6 {
        let mut s = 0.0;
        for p in 0..i {
            s += l[i][p] * x[p];
        }
        let e = if s > 0.0 { -1.0 } else { 1.0 };
        x[i] = (e - s) * inv_d[i];
    }
    for i in (0..6).rev() {
        let mut s = x[i];
        for p in i + 1..6 {
            s -= l[p][i] * x[p];
        }
        x[i] = s * inv_d[i];
    }
    x
}

/// The smallest eigenvalue of `A` (factor `l`, `inv_d`), or `None` without convergence.
///
/// Shifted inverse iteration inside a certified bracket (lo, mu] of the smallest eigenvalue:
/// mu is the Rayleigh quotient of the unit iterate (never below it), lo the largest shift for
/// which A - lo I had a Cholesky factor (so every eigenvalue is above it). Each step tries the
/// shift mu - |A x - mu x| (the residual bounds the distance to the nearest eigenvalue), which
/// lies below the smallest eigenvalue once the iterate is near its eigenvector; from then on
/// convergence is superlinear, even when the two smallest eigenvalues are close.
#[inline]
fn smallest_eigenvalue(a: &Mat6, l: &Mat6, inv_d: &[f64; 6], trace: f64) -> Option<f64> {
    let mut x = linpack_start(l, inv_d);
    let (mut fl, mut fd) = (*l, *inv_d);
    let mut lo = 0.0;
    let floor = 16.0 * f64::EPSILON * trace;
    for _ in 0..DLS_MAX_ITERATIONS {
        let n = dot6(&x, &x).sqrt();
        if !(n > 0.0 && n.is_finite()) {
            return None;
        }
        for v in x.iter_mut() {
            *v /= n;
        }
        let mut ax = [0.0; 6];
        for (i, row) in a.iter().enumerate() {
            ax[i] = dot6(row, &x);
        }
        let mu = dot6(&x, &ax);
        if mu - lo <= 1e-10 * mu + floor {
            return Some(mu);
        }
        let mut r2 = 0.0;
        for i in 0..6 {
            let d = ax[i] - mu * x[i];
            r2 += d * d;
        }
        // Not closer than half the tolerance, where rounding would decide the factorisation.
        let shift = mu - r2.sqrt().max(0.5 * (1e-10 * mu + floor));
        if shift > lo {
            if let Some((l2, d2)) = cholesky(a, shift) {
                lo = shift;
                (fl, fd) = (l2, d2);
            }
        }
        x = cholesky_solve(&fl, &fd, &x);
    }
    None
}

/// `A^-1 J^T t` (given `jt_twist = J^T t`) without damping, with one refinement step:
/// `q += A^-1 J^T (t - J q)`.
#[inline]
fn solve_refined(
    cols: &Mat6,
    (l, inv_d): (&Mat6, &[f64; 6]),
    t: &[f64; 6],
    jt_twist: &[f64; 6],
) -> [f64; 6] {
    let mut q = cholesky_solve(l, inv_d, jt_twist);
    let mut resid = [0.0; 6];
    for (r, res) in resid.iter_mut().enumerate() {
        let mut v = t[r];
        for c in 0..6 {
            v -= cols[c][r] * q[c];
        }
        *res = v;
    }
    let mut jt_r = [0.0; 6];
    for (c, col) in cols.iter().enumerate() {
        jt_r[c] = dot6(col, &resid);
    }
    let dq = cholesky_solve(l, inv_d, &jt_r);
    for c in 0..6 {
        q[c] += dq[c];
    }
    q
}

/// The fast path of [`dls`]; `None` where it hands over to the SVD.
fn dls_fast(
    j: &Matrix6<f64>,
    twist: &Vector6<f64>,
    sigma_threshold: f64,
    lambda_max: f64,
) -> Option<DlsSolution> {
    let (cols, a, trace) = normal_matrix(j);
    let (l, inv_d) = cholesky(&a, 0.0)?;
    let mu = smallest_eigenvalue(&a, &l, &inv_d, trace)?;
    if mu.is_nan() || mu < 1e-6 * trace {
        return None;
    }
    let sigma_min = mu.sqrt();
    let (lambda2, near) = damping_ramp(sigma_min, sigma_threshold, lambda_max);
    let t = [twist[0], twist[1], twist[2], twist[3], twist[4], twist[5]];
    let mut jt_twist = [0.0; 6];
    for (c, col) in cols.iter().enumerate() {
        jt_twist[c] = dot6(col, &t);
    }
    let qdot = if lambda2 > 0.0 {
        let (ld, inv_dd) = cholesky(&a, -lambda2)?;
        cholesky_solve(&ld, &inv_dd, &jt_twist)
    } else {
        solve_refined(&cols, (&l, &inv_d), &t, &jt_twist)
    };
    let qdot = Vector6::from(qdot);
    if !qdot.iter().all(|v| v.is_finite()) {
        return None;
    }
    Some(DlsSolution {
        qdot_radps: qdot,
        sigma_min,
        damping: lambda2.sqrt(),
        near_singular: near,
    })
}

/// [`dls`] through the SVD: the reference, and the path for near-singular or invalid input.
fn dls_svd(
    j: &Matrix6<f64>,
    twist: &Vector6<f64>,
    sigma_threshold: f64,
    lambda_max: f64,
) -> DlsSolution {
    let svd = j.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return DlsSolution {
            qdot_radps: Vector6::zeros(),
            sigma_min: 0.0,
            damping: lambda_max,
            near_singular: true,
        };
    };
    let sigma_min = svd
        .singular_values
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let (lambda2, near) = damping_ramp(sigma_min, sigma_threshold, lambda_max);
    let ut_x = u.transpose() * twist;
    let mut scaled = Vector6::zeros();
    for i in 0..6 {
        let s = svd.singular_values[i];
        let denom = s * s + lambda2;
        scaled[i] = if denom > 0.0 {
            s / denom * ut_x[i]
        } else {
            0.0
        };
    }
    let qdot = v_t.transpose() * scaled;
    DlsSolution {
        qdot_radps: qdot,
        sigma_min,
        damping: lambda2.sqrt(),
        near_singular: near,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Rng;
    use crate::arm::chain;

    /// The damped least-squares solution by an independent route: the singular values alone
    /// for `sigma_min`, and the least-squares problem `[J; lambda I] qdot = [twist; 0]` by
    /// Householder QR (undamped: LU of `J`), which never squares `J`. Not the SVD's vectors:
    /// for a Jacobian with a triple singular value nalgebra 0.35's SVD gave an undamped
    /// solution with a twist residual of 4e-4 (the fast path and LU: 5e-16).
    fn reference(j: &Matrix6<f64>, twist: &Vector6<f64>, th: f64, lmax: f64) -> DlsSolution {
        let sigma_min = j.singular_values().min();
        let (lambda2, near) = damping_ramp(sigma_min, th, lmax);
        let qdot = if lambda2 > 0.0 {
            let mut m = nalgebra::SMatrix::<f64, 12, 6>::zeros();
            m.fixed_view_mut::<6, 6>(0, 0).copy_from(j);
            m.fixed_view_mut::<6, 6>(6, 0)
                .copy_from(&(Matrix6::identity() * lambda2.sqrt()));
            let mut b = nalgebra::SVector::<f64, 12>::zeros();
            b.fixed_rows_mut::<6>(0).copy_from(twist);
            let qr = m.qr();
            let qtb: Vector6<f64> = qr.q().transpose() * b;
            qr.r().solve_upper_triangular(&qtb).expect("full rank")
        } else {
            j.lu().solve(twist).expect("invertible")
        };
        DlsSolution {
            qdot_radps: qdot,
            sigma_min,
            damping: lambda2.sqrt(),
            near_singular: near,
        }
    }

    /// Checks the fast path against [`reference`] on one input; returns whether it was taken
    /// (when not, `dls` must be the SVD path).
    fn agrees_with_reference(j: &Matrix6<f64>, twist: &Vector6<f64>, th: f64, lmax: f64) -> bool {
        let Some(fast) = dls_fast(j, twist, th, lmax) else {
            assert_eq!(dls(j, twist, th, lmax), dls_svd(j, twist, th, lmax));
            return false;
        };
        let exact = reference(j, twist, th, lmax);
        let ctx = format!(
            "sv = {:?}, twist = {twist:?}, th = {th}, lmax = {lmax}",
            j.singular_values()
        );
        let rel = (fast.sigma_min - exact.sigma_min).abs() / exact.sigma_min;
        assert!(
            rel < 2e-9,
            "sigma_min {} vs {}: {ctx}",
            fast.sigma_min,
            exact.sigma_min
        );
        if (exact.sigma_min - th).abs() > 1e-8 * th {
            assert_eq!(fast.near_singular, exact.near_singular, "{ctx}");
        }
        assert!(
            (fast.damping - exact.damping).abs() <= 1e-4 * lmax + 1e-12,
            "damping {} vs {}: {ctx}",
            fast.damping,
            exact.damping
        );
        let err = (fast.qdot_radps - exact.qdot_radps).norm();
        assert!(
            err <= 1e-9 * exact.qdot_radps.norm() + 1e-15,
            "qdot {:?} vs {:?}: {ctx}",
            fast.qdot_radps,
            exact.qdot_radps
        );
        true
    }

    fn random_twist(rng: &mut Rng) -> Vector6<f64> {
        Vector6::from_fn(|_, _| rng.uniform_range(-0.2, 0.2))
    }

    /// A random orthogonal matrix (Q of the QR of a random matrix).
    fn random_orthogonal(rng: &mut Rng) -> Matrix6<f64> {
        Matrix6::from_fn(|_, _| rng.normal()).qr().q()
    }

    #[test]
    fn fast_dls_matches_the_reference_on_mico_jacobians() {
        let chain = chain::Chain::mico();
        let mut rng = Rng::seed_from_u64(11);
        let mut fast = 0;
        let n = 2000;
        for k in 0..n {
            let q = Vector6::from_fn(|i, _| match i {
                1 => rng.uniform_range(0.9, 5.4),
                2 => rng.uniform_range(0.6, 5.6),
                _ => rng.uniform_range(-6.3, 6.3),
            });
            let (_, j) = chain.fk_jacobian(&q);
            // The default threshold, and ones that put many poses in the damped region.
            let th = [0.04, 0.1, 0.3, 0.0][k % 4];
            if agrees_with_reference(&j, &random_twist(&mut rng), th, 0.04) {
                fast += 1;
            }
        }
        // Only configurations within a condition number of ~2400 of a singularity leave it.
        assert!(fast > n * 95 / 100, "fast path taken {fast} of {n} times");
    }

    #[test]
    fn fast_dls_matches_the_reference_for_set_singular_values() {
        let mut rng = Rng::seed_from_u64(12);
        // (singular values, whether the fast path must be taken: None = either)
        let spectra: [([f64; 6], Option<bool>); 7] = [
            ([1.0, 0.8, 0.5, 0.3, 0.1, 0.05], Some(true)),
            ([1.0, 1.0, 1.0, 1.0, 1.0, 1.0], Some(true)),
            ([2.0, 0.5, 0.5, 0.05, 0.05, 0.05], Some(true)),
            // the two smallest nearly equal: plain inverse iteration would crawl
            ([1.0, 0.7, 0.4, 0.2, 0.03 * (1.0 + 1e-7), 0.03], None),
            ([1.0, 0.7, 0.4, 0.2, 0.0301, 0.03], None),
            // condition numbers beyond the fast path's range
            ([1.0, 0.5, 0.2, 0.1, 0.05, 1e-3], Some(false)),
            ([1.0, 0.5, 0.2, 0.1, 0.05, 1e-9], Some(false)),
        ];
        for (s, expect_fast) in spectra {
            let mut fast = 0;
            for _ in 0..50 {
                let j = random_orthogonal(&mut rng)
                    * Matrix6::from_diagonal(&Vector6::from(s))
                    * random_orthogonal(&mut rng);
                let twist = random_twist(&mut rng);
                for th in [0.0, 0.02, 0.04, 0.1] {
                    for lmax in [0.04, 0.0] {
                        fast += usize::from(agrees_with_reference(&j, &twist, th, lmax));
                    }
                }
            }
            match expect_fast {
                Some(true) => assert_eq!(fast, 400, "{s:?}"),
                Some(false) => assert_eq!(fast, 0, "{s:?}"),
                None => assert!(fast > 200, "{s:?}: fast path taken {fast} of 400 times"),
            }
        }
    }

    #[test]
    fn near_singular_and_invalid_jacobians_take_the_svd() {
        let mut j = Matrix6::identity();
        j[(5, 5)] = 1e-5; // condition number 1e5
        let twist = Vector6::repeat(0.1);
        assert!(dls_fast(&j, &twist, 0.04, 0.04).is_none());
        assert_eq!(dls(&j, &twist, 0.04, 0.04), dls_svd(&j, &twist, 0.04, 0.04));
        j[(5, 5)] = 0.0;
        assert!(dls_fast(&j, &twist, 0.04, 0.04).is_none());
        j[(2, 3)] = f64::NAN;
        assert!(dls_fast(&j, &twist, 0.04, 0.04).is_none());
    }

    #[test]
    fn dls_is_the_exact_inverse_away_from_singularities() {
        let j = Matrix6::from_fn(|r, c| {
            if r == c {
                2.0
            } else {
                0.1 * (r as f64 - c as f64)
            }
        });
        let twist = Vector6::new(0.1, -0.2, 0.3, 0.01, 0.02, -0.03);
        let s = dls(&j, &twist, 1e-3, 0.05);
        assert!(!s.near_singular);
        assert!((j * s.qdot_radps - twist).norm() < 1e-12);
    }

    #[test]
    fn dls_bounds_joint_speed_at_a_singularity() {
        let mut j = Matrix6::identity();
        j[(5, 5)] = 0.0; // the last joint cannot produce w_z
        let twist = Vector6::new(0.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        let s = dls(&j, &twist, 0.05, 0.05);
        assert!(s.near_singular);
        assert!(s.qdot_radps.iter().all(|x| x.is_finite()));
        assert!(s.qdot_radps.norm() < 1e-9, "{:?}", s.qdot_radps);
    }
}
