//! The Rig: the one virtual CAN device that emulates the F/T sensor and the arm against a
//! constraint surface.
//!
//! One [`Rig`] holds the plant (the Mico's joints, the surface and the contact model), the
//! arm's velocity-mode firmware and the ATI NETCANOEM sensor firmware, behind the
//! [`Device`] interface. Optionally it also drives a Robotiq FT300 firmware, whose byte
//! stream a host reaches over a serial port instead of CAN.
//!
//! Per tick ([`Device::handle_tick`]), in this order:
//! 1. the arm firmware runs its due DSP cycles and integrates the joints to `now`;
//! 2. forward kinematics gives the tool pose and twist;
//! 3. the contact model turns them into the true wrench on the tool (sensor frame), advancing
//!    its friction state ([`contact::State`], the LuGre bristles) over the time since the
//!    previous tick;
//! 4. the sensor firmwares take that wrench as their load and sample it at their own rate.
//!
//! Frames from the bus ([`Device::handle_frame`]) go to the arm when their id is in the arm's
//! range and to the sensor when in the sensor's; anything else is counted in
//! [`Counters::foreign_frames`]. Every frame either firmware rejects is counted by that
//! firmware ([`firmware::Counters`], [`netcanoem::Status`]).

use crate::arm::chain;
use crate::arm::firmware;
use crate::arm::proto;
use crate::ft::ft300;
use crate::ft::netcanoem;
use crate::ft::sensor;
use crate::plant::contact;
use crate::plant::surface;
use nalgebra::{Isometry3, Vector6};
use serde::{Deserialize, Serialize};

use crate::{CanFrame, Device, Rng, SimTime, Twist};

/// Everything that configures a [`Rig`]; every field has a documented default, so a scenario
/// sets only what it changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// The object the tool touches and where it sits. Default: a horizontal plane (normal
    /// along base +z) 20 mm below the tool at [`chain::MICO_READY_Q`].
    pub surface: surface::Config,
    /// Contact physics. Default: physical mode, 3000 N/m.
    pub contact: contact::Params,
    /// The arm's firmware and its initial joint configuration. Default: [`firmware::Config`]'s
    /// defaults with `q0_rad` = [`chain::MICO_READY_Q`] (tool pointing straight down).
    pub arm: firmware::Config,
    /// The NETCANOEM board (CAN F/T sensor) and its sensor imperfections.
    pub netcanoem: netcanoem::Config,
    /// The optional Robotiq FT300 (serial F/T sensor).
    pub ft300: ft300::Config,
    /// Run the FT300 firmware too (for a host on a serial port). Default false.
    pub ft300_enabled: bool,
}

impl Default for Config {
    fn default() -> Self {
        let ready = chain::Chain::mico().fk(&Vector6::from(chain::MICO_READY_Q));
        let mut surface = surface::Config::default();
        surface.pose.position_m = [
            ready.translation.x,
            ready.translation.y,
            ready.translation.z - 0.020,
        ];
        Config {
            surface,
            contact: contact::Params::default(),
            arm: firmware::Config {
                q0_rad: chain::MICO_READY_Q,
                ..firmware::Config::default()
            },
            netcanoem: netcanoem::Config::default(),
            ft300: ft300::Config::default(),
            ft300_enabled: false,
        }
    }
}

/// A [`Config`] that cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The surface is invalid.
    #[error("surface: {0}")]
    Surface(#[from] surface::Error),
    /// The contact parameters are invalid.
    #[error("contact: {0}")]
    Contact(#[from] contact::Error),
    /// The arm configuration is invalid.
    #[error("arm: {0}")]
    Arm(#[from] firmware::ConfigError),
    /// A sensor configuration is invalid.
    #[error("sensor: {0}")]
    Sensor(#[from] sensor::ConfigError),
}

/// Ground truth of the plant after the last tick, for recording and acceptance checks. The
/// bench never feeds this back to the controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    /// Time of the last tick.
    pub time: SimTime,
    /// Joint angles (rad).
    pub q_rad: Vector6<f64>,
    /// Joint velocities (rad/s).
    pub qdot_radps: Vector6<f64>,
    /// Tool pose in the base frame.
    pub pose_base: Isometry3<f64>,
    /// Tool twist in the base frame (linear velocity of the tool origin).
    pub twist_base: Twist,
    /// The contact: true wrench (env on tool, sensor frame), depth, normal, misalignment.
    pub contact: contact::Output,
}

/// Counters of the rig itself (the firmwares count their own rejections).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Ticks run.
    pub ticks: u64,
    /// Frames received from the bus.
    pub frames_in: u64,
    /// Frames sent to the bus.
    pub frames_out: u64,
    /// Frames whose id belongs to neither device.
    pub foreign_frames: u64,
}

/// The virtual CAN device: arm + F/T sensor + surface. See the module docs for the tick order.
#[derive(Debug)]
pub struct Rig {
    arm: firmware::Firmware<chain::Chain>,
    ft: netcanoem::NetCanOem,
    ft300: Option<ft300::Ft300>,
    surface: surface::Surface,
    contact: contact::Model,
    /// The contact's friction state, relaxed when the rig is built.
    contact_state: contact::State,
    truth: Truth,
    counters: Counters,
}

/// Random streams of a rig, so each firmware draws independently of the others.
const STREAM_NETCANOEM: u64 = 1;
const STREAM_FT300: u64 = 2;

impl Rig {
    /// Builds the rig with the Mico's kinematics; `seed` drives every random stream in it.
    pub fn new(config: &Config, seed: u64) -> Result<Rig, Error> {
        Rig::with_chain(config, chain::Chain::mico(), seed)
    }

    /// Builds the rig with the given kinematic chain (e.g. one parsed from another URDF).
    pub fn with_chain(config: &Config, chain: chain::Chain, seed: u64) -> Result<Rig, Error> {
        let surface = surface::Surface::from_config(&config.surface)?;
        let contact = contact::Model::new(config.contact)?;
        let arm = firmware::Firmware::new(config.arm.clone(), chain)?;
        let ft = netcanoem::NetCanOem::new(&config.netcanoem, Rng::fork(seed, STREAM_NETCANOEM))?;
        let ft300 = if config.ft300_enabled {
            Some(ft300::Ft300::new(
                &config.ft300,
                Rng::fork(seed, STREAM_FT300),
            )?)
        } else {
            None
        };
        let mut rig = Rig {
            arm,
            ft,
            ft300,
            surface,
            contact,
            contact_state: contact::State::new(),
            truth: Truth {
                time: SimTime::ZERO,
                q_rad: Vector6::zeros(),
                qdot_radps: Vector6::zeros(),
                pose_base: Isometry3::identity(),
                twist_base: Twist::zero(),
                contact: contact::Model::new(contact::Params::default())?.evaluate(
                    &surface::Surface::from_config(&surface::Config::default())?,
                    &Isometry3::identity(),
                    &Twist::zero(),
                ),
            },
            counters: Counters::default(),
        };
        rig.update_plant(SimTime::ZERO);
        Ok(rig)
    }

    /// Samples the plant at `now`: the contact steps its bristles over the time since the
    /// previous sample (0 for the first one, at construction).
    fn update_plant(&mut self, now: SimTime) {
        let (pose_base, twist_base) = self.arm.tool_state();
        let dt_s = now.saturating_since(self.truth.time).as_secs_f64();
        let contact = self.contact.step(
            &mut self.contact_state,
            &self.surface,
            &pose_base,
            &twist_base,
            dt_s,
        );
        self.ft.set_load(&contact.wrench_sensor);
        if let Some(ft300) = &mut self.ft300 {
            ft300.set_load(&contact.wrench_sensor);
        }
        self.truth = Truth {
            time: now,
            q_rad: self.arm.q_rad(),
            qdot_radps: self.arm.qdot_radps(),
            pose_base,
            twist_base,
            contact,
        };
    }

    /// Ground truth after the last tick.
    pub fn truth(&self) -> &Truth {
        &self.truth
    }

    /// The rig's own counters.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The arm firmware (mode, flags, its counters).
    pub fn arm(&self) -> &firmware::Firmware<chain::Chain> {
        &self.arm
    }

    /// The arm firmware, to inject a fault into it ([`crate::fault`]).
    pub fn arm_mut(&mut self) -> &mut firmware::Firmware<chain::Chain> {
        &mut self.arm
    }

    /// Starts (`Some`) or ends (`None`) a transducer fault on every F/T sensor of the rig (the
    /// NETCANOEM and, when enabled, the FT300).
    pub fn set_sensor_fault(&mut self, fault: Option<sensor::ValueFault>) {
        self.ft.set_value_fault(fault);
        if let Some(ft300) = &mut self.ft300 {
            ft300.set_value_fault(fault);
        }
    }

    /// The CAN ids the NETCANOEM answers on now, `(first, last)`: its base id times 16 and the
    /// 15 after it. A SET_BASE_ID moves them at the board's next RESET, and the rig routes
    /// frames to the board by the ids it answers on.
    pub fn ft_ids(&self) -> (u16, u16) {
        let base = u16::from(self.ft.base_id()) << 4;
        (base, base | 0xF)
    }

    /// The arm firmware's counters of accepted and rejected frames.
    pub fn arm_counters(&self) -> &firmware::Counters {
        self.arm.counters()
    }

    /// The NETCANOEM firmware (status word, latest sample).
    pub fn netcanoem(&self) -> &netcanoem::NetCanOem {
        &self.ft
    }

    /// The NETCANOEM firmware's counters of served and rejected requests.
    pub fn netcanoem_status(&self) -> &netcanoem::Status {
        self.ft.status()
    }

    /// The FT300 firmware, when enabled: feed it the host's bytes with
    /// [`ft300::Ft300::handle_rx`] and send what [`ft300::Ft300::poll_tx`] returns. The rig keeps
    /// its load current and ticks it.
    pub fn ft300_mut(&mut self) -> Option<&mut ft300::Ft300> {
        self.ft300.as_mut()
    }

    /// The surface.
    pub fn surface(&self) -> &surface::Surface {
        &self.surface
    }

    /// The contact's friction state (the LuGre bristles) after the last tick. A new rig starts
    /// relaxed, so building the rig again (as the emulator does for a new controller session)
    /// clears it.
    pub fn contact_state(&self) -> &contact::State {
        &self.contact_state
    }
}

impl Device for Rig {
    fn handle_frame(&mut self, now: SimTime, frame: &CanFrame) {
        self.counters.frames_in += 1;
        match frame.standard_id() {
            Some(id) if proto::is_arm_id(id) => self.arm.handle_frame(now, frame),
            Some(id) if id >> 4 == u16::from(self.ft.base_id()) => self.ft.handle_frame(now, frame),
            _ => self.counters.foreign_frames += 1,
        }
    }

    fn handle_tick(&mut self, now: SimTime) {
        self.counters.ticks += 1;
        self.arm.handle_tick(now);
        self.update_plant(now);
        self.ft.handle_tick(now);
        if let Some(ft300) = &mut self.ft300 {
            ft300.handle_tick(now);
        }
    }

    fn poll_transmit(&mut self) -> Option<CanFrame> {
        let f = self.arm.poll_transmit().or_else(|| self.ft.poll_transmit());
        if f.is_some() {
            self.counters.frames_out += 1;
        }
        f
    }
}
