//! # hilbench
//!
//! The bench side of a hardware-in-the-loop test bench for a force-controlled grasping
//! controller: a deterministic fixed-step [`Executor`] with a simulated and a real-time
//! [`Clock`], a small [`CanBus`] trait with an in-process [`VirtualBus`], the grasping policy of
//! Baghbahari & Behal ([`GraspPolicy`]) with its load-time stability check ([`GainCheck`]),
//! the F/T and arm clients and the safety [`Supervisor`] wired into a [`Controller`], an MCAP
//! [`Recorder`] fed through a wait-free ring, and [`Scenario`] files. The device side (the
//! emulated sensor and arm) is the [`firmware_sim`] crate.
//!
//! ## A primer
//!
//! The controller polls a 6-axis force-torque sensor over CAN every tick, converts its strain
//! gauges to a wrench in the tool frame, and runs the policy: an admittance law in velocity
//! mode that approaches until the contact force reaches `F_dz`, turns the tool along the
//! measured misalignment torques until it lies flat on the surface, and drives it along y with
//! `F_dy` only while the lateral force is small (the gate). The resulting tool-frame twist goes
//! to the arm at 100 Hz, the rate its 10 ms DSP consumes. The supervisor turns any stale or
//! overloaded sensor data, arm fault or non-finite value into a latched fault and a zero
//! command.
//!
//! ## One tick of `hilbench run`
//!
//! ```text
//!  device task:     bus.advance -> Rig.handle_frame(requests, twists) -> Rig.handle_tick
//!                   (arm integrates, contact wrench, sensor samples) -> Rig.poll_transmit
//!  controller task: receive -> F/T client / arm client -> policy -> supervisor
//!                   -> arm client (twist) + F/T client (next request) -> transmit
//!  recording:       every frame and state -> RecordSink (SPSC ring) -> writer thread -> MCAP
//! ```
//!
//! ```
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let loaded = hilbench::Scenario::resolve("bottle")?;
//! let report = hilbench::run(&loaded, &hilbench::RunOptions::default())?;
//! assert!(report.summary.passed);
//! # Ok(())
//! # }
//! ```
#![warn(missing_docs)]

pub use firmware_sim;

pub mod can;
pub mod control;
pub mod jitter;
pub mod record;
pub mod runtime;
pub mod session;

// --- executor and clocks ---
#[cfg(feature = "plot")]
pub use jitter::plot::write_jitter_plot;
pub use jitter::{
    EmptyLoad, HistogramBucket, Hog, HogReport, JitterError, JitterLoad, JitterOptions,
    JitterProgress, JitterReport, JitterTasks, LateTick, Load, format_duration, parse_duration,
    run_jitter, run_jitter_with,
};
pub use runtime::clock::{
    Clock, ClockError, DmaLatencyGuard, RealClock, RealClockConfig, RtReport, RtSession, RtSetup,
    SchedPolicy, SimClock, SimClockHandle, WaitMode, monotonic_ns,
};
pub use runtime::exec::{
    ClockReport, ClockTick, ExecConfig, ExecConfigError, ExecError, Executor, MAX_TASKS,
    OverrunPolicy, Percentiles, Schedule, StopReason, StopWhen, System, TaskClockReport, TaskId,
    TaskSpec, TaskWallReport, TickTiming, TimingReport, WallReport, WallTick,
};

// --- bus ---
pub use can::virtual_bus::{Endpoint, EndpointCounters, EndpointId, VirtualBus, VirtualBusConfig};
pub use can::{BusError, CanBus, Received};
// wire codecs for SLCAN and cannelloni
pub use can::cannelloni::{
    CANNELLONI_DEFAULT_PORT, CANNELLONI_EFF_FLAG, CANNELLONI_ERR_FLAG, CANNELLONI_FD_FLAG,
    CANNELLONI_FD_MAX_LEN, CANNELLONI_HEADER_LEN, CANNELLONI_MAX_CLASSIC_FRAME_LEN,
    CANNELLONI_MAX_UDP_PAYLOAD, CANNELLONI_OP_DATA, CANNELLONI_RTR_FLAG, CANNELLONI_TCP_HANDSHAKE,
    CANNELLONI_VERSION, CannelloniBatcher, CannelloniConfig, CannelloniConfigError,
    CannelloniEncoder, CannelloniError, CannelloniFlush, CannelloniFrames, CannelloniPacket,
    CannelloniReceiver, CannelloniRxStatus, CannelloniStreamDecoder, CannelloniStreamStatus,
    cannelloni_can_id, cannelloni_encode_frame, cannelloni_encode_packet, cannelloni_frame_len,
    cannelloni_udp_payload_len,
};
pub use can::slcan::{
    SLCAN_ADAPTER_REPLY_QUEUE, SLCAN_ADAPTER_TX_QUEUE, SLCAN_CLIENT_RX_QUEUE,
    SLCAN_CLIENT_TX_QUEUE, SLCAN_LINE_CAPACITY, SLCAN_MAX_FRAME_LEN, SLCAN_TIMESTAMP_WRAP_MS,
    SlcanAckStyle, SlcanAdapter, SlcanAdapterConfig, SlcanAdapterState, SlcanAdapterStatus,
    SlcanBitrateCode, SlcanClient, SlcanClientConfig, SlcanClientState, SlcanClientStatus,
    SlcanConfigError, SlcanCustomTiming, SlcanError, SlcanFrame, SlcanLineEnd, SlcanLineReader,
    SlcanReceived, SlcanS7, SlcanStatusFlags, SlcanTiming, slcan_decode_frame, slcan_encode_frame,
    slcan_encoded_len, slcan_timestamp_ms,
};
// real backends
pub use can::bridge::{
    CanBusState, IoConfig, LinkCounters, LinkState, LinkStatus, LinkStatusHandle, RingBus,
    TransportError, TxWake,
};
pub use can::cannelloni::transport::{CannelloniBusConfig, open_cannelloni};
pub use can::serial::{
    ByteIo, BytePipe, SERIAL_RING_BYTES, SERIAL_TX_POLL_US, SerialLink, SerialLinkCounters,
    SerialLinkState, SerialTarget,
};
pub use can::slcan::transport::{
    SlcanBusConfig, SlcanEndpoint, SlcanServer, open_slcan_serial, open_slcan_tcp,
};
pub use can::socketcan::{CanIdFilter, SocketCanBus, SocketCanConfig};
pub use can::spec::{
    BusOptions, BusSpec, BusSpecError, IFACE_NAME_MAX, RealBus, SLCAN_DEFAULT_TTY_BAUD,
    SLCAN_MAX_TTY_BAUD, SLCAN_MIN_TTY_BAUD, open_bus,
};

// --- policy and controller ---
pub use control::gains::{GainCheck, GainError, GainReport};
pub use control::policy::{
    GATE_LEAK_TARGET, GraspPolicy, PolicyAxis, PolicyError, PolicyFault, PolicyOutput,
    PolicyParams, WRENCH_CLAMP,
};

// F/T clients
pub use control::clients::ft300::{Ft300Client, Ft300ClientConfig, Ft300ClientCounters};
pub use control::clients::netcanoem::{
    FtClientCounters, FtClientError, FtClientState, FtMeasurement, FtStartupStep, FtToolTransform,
    NetCanOemClient, NetCanOemClientConfig, NetCanOemIdentity, NetCanOemStatusNames,
};

// arm client and supervisor
pub use control::clients::arm::{
    ArmClient, ArmClientConfig, ArmClientCounters, ArmClientError, ArmState,
};
pub use control::supervisor::{
    ArmInput, Fault, FaultCause, FtInput, Supervisor, SupervisorConfig, SupervisorError, Verdict,
    ZeroReason,
};

// --- recording ---
pub use record::{
    Backpressure, CanRecord, ContactRecord, EventKind, EventRecord, FrameId, JointStateRecord,
    PolicyTermsRecord, PoseRecord, RECORDED_TASKS_MAX, Record, RecordCompression, RecordError,
    RecordSink, RecordStats, Recorder, RecorderHandle, RecorderOptions, RunMetadata,
    TRAILER_METADATA, TimingRecord, Topic, TwistRecord, WrenchRecord,
};

// --- scenarios ---
pub use control::controller::{
    Controller, ControllerConfig, ControllerCounters, ControllerError, ControllerTick, FtSensorKind,
};
pub use session::bench::{
    Bench, BenchError, ControlLoad, RunOptions, RunReport, STOP_WINDOW_S, TASK_WALL_HISTOGRAM_KEY,
    WAKE_LATENCY_HISTOGRAM_KEY, control_load, default_recording_path, run,
};
pub use session::control::{ControlOptions, control};
pub use session::emulate::{
    EmulateCounters, EmulateOptions, EmulateReport, Emulator, EmulatorEndpoint,
};
pub use session::scenario::{
    Acceptance, BusParams, DEFAULT_SCENARIO, LoadedScenario, Scenario, ScenarioError, StartConfig,
    builtin_names,
};
pub use session::split::{CONTACT_FORCE_N, FT300_BAUD, STARTUP_TIMEOUT_S, SplitError};
pub use session::summary::{
    CriterionResult, FINAL_WINDOW_S, GATED_BELOW, Observation, RunCounts, Summary, SummaryBuilder,
};

// end of re-exports
