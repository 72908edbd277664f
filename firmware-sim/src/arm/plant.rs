//! The arm's joint-level plant: six joint angles and velocities, the first-order lag of each
//! velocity towards its target, the hard position stops of joints 2 and 3, and the tool pose
//! and twist they give through the kinematic model.
//!
//! The lag is integrated exactly: over a step `dt`, `qdot <- target + (qdot - target)
//! e^(-dt/tau)` and `q` gains the exact integral of that. A remaining difference below 1e-100
//! rad/s is set to zero: left alone it would decay into subnormal numbers after some 15 s at
//! rest, which make every step about ten times slower on x86, and then stick at the smallest
//! one. A joint 2/3 that reaches a stop is held there with its velocity into the stop zeroed.
//!
//! The plant knows nothing of frames, commands or modes: the firmware
//! ([`crate::arm::firmware`]) sets the targets once per DSP cycle and reads the state back.

use nalgebra::{Isometry3, Matrix6, Vector6};

use crate::arm::kinematics::Kinematics;
use crate::{SimTime, Twist};

/// A joint velocity within this of its target (rad/s) is set to the target (module docs).
const LAG_FLUSH_RADPS: f64 = 1e-100;

/// The joints of the arm and the kinematic model that maps them to the tool.
#[derive(Debug)]
pub struct JointPlant<K: Kinematics> {
    kin: K,
    q: Vector6<f64>,
    qdot: Vector6<f64>,
    qdot_target: Vector6<f64>,
    t: SimTime,
    tau_s: f64,
    position_limits: [(usize, [f64; 2]); 2],
    limit_stop_hit: bool,
    /// A joint held on a stop at the given angle (an injected fault: the joint reached its
    /// limit), as (index, angle).
    held: Option<(usize, f64)>,
    /// Pose and Jacobian at the current `q`, once computed (cleared whenever `q` moves), so a
    /// tick evaluates the kinematics once for the DSP cycle, the report and the rig.
    kin_at_q: Option<(Isometry3<f64>, Matrix6<f64>)>,
    /// `(dt_ns, e^(-dt/tau))` of the last integration step: the bench steps by a fixed dt.
    lag_decay: (u64, f64),
}

/// What [`JointPlant::integrate_to`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[must_use]
pub enum Step {
    /// The joint state is finite.
    Ok,
    /// The step gave a non-finite joint state: the angles were put back, the velocities zeroed.
    NonFinite,
}

impl<K: Kinematics> JointPlant<K> {
    /// Joints at rest at `q0_rad`, at time zero. `velocity_time_constant_s` is the lag's
    /// `tau`; `joint2_limits_rad` and `joint3_limits_rad` are the `[lower, upper]` stops
    /// (validated by the caller).
    pub fn new(
        kinematics: K,
        q0_rad: &[f64; 6],
        velocity_time_constant_s: f64,
        joint2_limits_rad: [f64; 2],
        joint3_limits_rad: [f64; 2],
    ) -> Self {
        JointPlant {
            kin: kinematics,
            q: Vector6::from_column_slice(q0_rad),
            qdot: Vector6::zeros(),
            qdot_target: Vector6::zeros(),
            t: SimTime::ZERO,
            tau_s: velocity_time_constant_s,
            position_limits: [(1, joint2_limits_rad), (2, joint3_limits_rad)],
            limit_stop_hit: false,
            held: None,
            kin_at_q: None,
            lag_decay: (0, 1.0),
        }
    }

    /// The kinematic model.
    pub fn kinematics(&self) -> &K {
        &self.kin
    }

    /// Joint angles (rad), unwrapped (continuous joints may leave [0, 2π)).
    pub fn q_rad(&self) -> Vector6<f64> {
        self.q
    }

    /// Joint velocities (rad/s).
    pub fn qdot_radps(&self) -> Vector6<f64> {
        self.qdot
    }

    /// Joint velocity targets (rad/s).
    pub fn qdot_target_radps(&self) -> Vector6<f64> {
        self.qdot_target
    }

    /// Sets the joint velocity targets (rad/s) the velocities lag towards from now on.
    pub fn set_qdot_target_radps(&mut self, qdot_target: Vector6<f64>) {
        self.qdot_target = qdot_target;
    }

    /// The time the joints have been integrated to.
    pub fn time(&self) -> SimTime {
        self.t
    }

    /// The position stops of joints 2 and 3: `(joint index, [lower, upper])` (rad).
    pub fn position_limits(&self) -> [(usize, [f64; 2]); 2] {
        self.position_limits
    }

    /// True when a joint hit a position stop since the last call.
    pub fn take_limit_stop_hit(&mut self) -> bool {
        core::mem::take(&mut self.limit_stop_hit)
    }

    /// Tool pose in the base frame (at most one forward-kinematics evaluation).
    pub fn tool_pose_base(&self) -> Isometry3<f64> {
        match &self.kin_at_q {
            Some((pose, _)) => *pose,
            None => self.kin.fk(&self.q),
        }
    }

    /// Tool pose and twist (`J(q) qdot`) in the base frame from at most one evaluation of the
    /// kinematics (none after [`JointPlant::kin_now`] at the current angles).
    pub fn tool_state(&self) -> (Isometry3<f64>, Twist) {
        let (pose, j) = match &self.kin_at_q {
            Some(kin) => *kin,
            None => self.kin.fk_jacobian(&self.q),
        };
        (pose, Twist::from_vector(&(j * self.qdot)))
    }

    /// Pose and Jacobian at the current angles, computed at most once per joint state.
    pub fn kin_now(&mut self) -> (Isometry3<f64>, Matrix6<f64>) {
        match self.kin_at_q {
            Some(kin) => kin,
            None => {
                let kin = self.kin.fk_jacobian(&self.q);
                self.kin_at_q = Some(kin);
                kin
            }
        }
    }

    /// Advances the joints from [`JointPlant::time`] to `t` with the current targets (no
    /// step when `t` is not later).
    pub fn integrate_to(&mut self, t: SimTime) -> Step {
        let dt_ns = t.as_nanos().saturating_sub(self.t.as_nanos());
        if dt_ns == 0 {
            return Step::Ok;
        }
        self.t = t;
        self.kin_at_q = None;
        let dt = dt_ns as f64 * 1e-9;
        let tau = self.tau_s;
        let e = if self.lag_decay.0 == dt_ns {
            self.lag_decay.1
        } else {
            let e = (-dt / tau).exp();
            self.lag_decay = (dt_ns, e);
            e
        };
        let q_prev = self.q;
        for i in 0..6 {
            let tgt = self.qdot_target[i];
            let d0 = self.qdot[i] - tgt;
            let d = d0 * e;
            // The lag never reaches zero by itself: flush it once meaningless, before the
            // plant's arithmetic decays into subnormal numbers (up to 100 times slower).
            self.qdot[i] = if d.abs() < LAG_FLUSH_RADPS {
                tgt
            } else {
                tgt + d
            };
            self.q[i] += tgt * dt + d0 * tau * (1.0 - e);
        }
        self.stop_at_limits();
        if !(self.q.iter().all(|x| x.is_finite()) && self.qdot.iter().all(|x| x.is_finite())) {
            self.q = q_prev;
            self.qdot = Vector6::zeros();
            return Step::NonFinite;
        }
        Step::Ok
    }

    /// The velocity lag's time constant (s).
    pub fn time_constant_s(&self) -> f64 {
        self.tau_s
    }

    /// Changes the velocity lag's time constant (s; an injected slow response). Values that
    /// are not finite and positive are ignored.
    pub fn set_time_constant_s(&mut self, tau_s: f64) {
        if tau_s.is_finite() && tau_s > 0.0 {
            self.tau_s = tau_s;
            self.lag_decay = (0, 1.0);
        }
    }

    /// Holds joint `index` (0-based) on a stop at its present angle (`Some`), as if it had
    /// reached its position limit there, or lets it go (`None`). An index above 5 is ignored.
    pub fn hold_joint(&mut self, index: Option<usize>) {
        self.held = index.filter(|&i| i < 6).map(|i| (i, self.q[i]));
        self.kin_at_q = None;
    }

    fn stop_at_limits(&mut self) {
        if let Some((i, angle)) = self.held {
            self.q[i] = angle;
            self.qdot[i] = 0.0;
            self.limit_stop_hit = true;
        }
        for (i, lim) in self.position_limits {
            if self.q[i] > lim[1] {
                self.q[i] = lim[1];
                self.qdot[i] = self.qdot[i].min(0.0);
                self.limit_stop_hit = true;
            } else if self.q[i] < lim[0] {
                self.q[i] = lim[0];
                self.qdot[i] = self.qdot[i].max(0.0);
                self.limit_stop_hit = true;
            }
        }
    }
}
