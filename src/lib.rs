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

// --- executor and clocks ---
mod clock;
mod exec;
pub use clock::{
    Clock, ClockError, DmaLatencyGuard, RealClock, RealClockConfig, RtReport, RtSession, RtSetup,
    SchedPolicy, SimClock, SimClockHandle, WaitMode, monotonic_ns,
};
pub use exec::{
    ClockReport, ClockTick, ExecConfig, ExecConfigError, ExecError, Executor, MAX_TASKS,
    OverrunPolicy, Percentiles, Schedule, StopReason, StopWhen, System, TaskClockReport, TaskId,
    TaskSpec, TaskWallReport, TickTiming, TimingReport, WallReport, WallTick,
};
mod jitter;
#[cfg(feature = "plot")]
mod jitterplot;
pub use jitter::{
    EmptyLoad, HistogramBucket, Hog, HogReport, JitterError, JitterLoad, JitterOptions,
    JitterProgress, JitterReport, JitterTasks, LateTick, Load, format_duration, parse_duration,
    run_jitter, run_jitter_with,
};
#[cfg(feature = "plot")]
pub use jitterplot::write_jitter_plot;

// --- bus ---
mod bus;
mod vbus;
pub use bus::{BusError, CanBus, Received};
pub use vbus::{Endpoint, EndpointCounters, EndpointId, VirtualBus, VirtualBusConfig};
// wire codecs for SLCAN and cannelloni
mod cannelloni;
mod slcan;
pub use cannelloni::{
    CANNELLONI_DEFAULT_PORT, CANNELLONI_EFF_FLAG, CANNELLONI_ERR_FLAG, CANNELLONI_FD_FLAG,
    CANNELLONI_FD_MAX_LEN, CANNELLONI_HEADER_LEN, CANNELLONI_MAX_CLASSIC_FRAME_LEN,
    CANNELLONI_MAX_UDP_PAYLOAD, CANNELLONI_OP_DATA, CANNELLONI_RTR_FLAG, CANNELLONI_TCP_HANDSHAKE,
    CANNELLONI_VERSION, CannelloniBatcher, CannelloniConfig, CannelloniConfigError,
    CannelloniEncoder, CannelloniError, CannelloniFlush, CannelloniFrames, CannelloniPacket,
    CannelloniReceiver, CannelloniRxStatus, CannelloniStreamDecoder, CannelloniStreamStatus,
    cannelloni_can_id, cannelloni_encode_frame, cannelloni_encode_packet, cannelloni_frame_len,
    cannelloni_udp_payload_len,
};
pub use slcan::{
    SLCAN_ADAPTER_REPLY_QUEUE, SLCAN_ADAPTER_TX_QUEUE, SLCAN_CLIENT_RX_QUEUE,
    SLCAN_CLIENT_TX_QUEUE, SLCAN_LINE_CAPACITY, SLCAN_MAX_FRAME_LEN, SLCAN_TIMESTAMP_WRAP_MS,
    SlcanAckStyle, SlcanAdapter, SlcanAdapterConfig, SlcanAdapterState, SlcanAdapterStatus,
    SlcanBitrateCode, SlcanClient, SlcanClientConfig, SlcanClientState, SlcanClientStatus,
    SlcanConfigError, SlcanCustomTiming, SlcanError, SlcanFrame, SlcanLineEnd, SlcanLineReader,
    SlcanReceived, SlcanS7, SlcanStatusFlags, SlcanTiming, slcan_decode_frame, slcan_encode_frame,
    slcan_encoded_len, slcan_timestamp_ms,
};
// real backends
mod bridge;
mod bus_spec;
mod cannelloni_bus;
mod serial_link;
mod slcan_bus;
mod socketcan_bus;
pub use bridge::{
    CanBusState, IoConfig, LinkCounters, LinkState, LinkStatus, LinkStatusHandle, RingBus,
    TransportError, TxWake,
};
pub use bus_spec::{
    BusOptions, BusSpec, BusSpecError, IFACE_NAME_MAX, RealBus, SLCAN_DEFAULT_TTY_BAUD,
    SLCAN_MAX_TTY_BAUD, SLCAN_MIN_TTY_BAUD, open_bus,
};
pub use cannelloni_bus::{CannelloniBusConfig, open_cannelloni};
pub use serial_link::{
    ByteIo, BytePipe, SERIAL_RING_BYTES, SERIAL_TX_POLL_US, SerialLink, SerialLinkCounters,
    SerialLinkState, SerialTarget,
};
pub use slcan_bus::{
    SlcanBusConfig, SlcanEndpoint, SlcanServer, open_slcan_serial, open_slcan_tcp,
};
pub use socketcan_bus::{CanIdFilter, SocketCanBus, SocketCanConfig};

// --- policy and controller ---
mod gains;
mod policy;
pub use gains::{GainCheck, GainError, GainReport};
pub use policy::{
    GATE_LEAK_TARGET, GraspPolicy, PolicyAxis, PolicyError, PolicyFault, PolicyOutput,
    PolicyParams, WRENCH_CLAMP,
};

// F/T clients
mod ft300client;
mod ftclient;
pub use ft300client::{Ft300Client, Ft300ClientConfig, Ft300ClientCounters};
pub use ftclient::{
    FtClientCounters, FtClientError, FtClientState, FtMeasurement, FtStartupStep, FtToolTransform,
    NetCanOemClient, NetCanOemClientConfig, NetCanOemIdentity, NetCanOemStatusNames,
};

// arm client and supervisor
mod armclient;
mod supervisor;
pub use armclient::{ArmClient, ArmClientConfig, ArmClientCounters, ArmClientError, ArmState};
pub use supervisor::{
    ArmInput, Fault, FaultCause, FtInput, Supervisor, SupervisorConfig, SupervisorError, Verdict,
    ZeroReason,
};

// --- recording ---
mod record;
pub use record::{
    Backpressure, CanRecord, ChunkSpan, ContactRecord, EventKind, EventRecord, FrameId,
    JointStateRecord, OutputPlan, PARTIAL_SUFFIX, PolicyTermsRecord, PoseRecord,
    RECORDED_TASKS_MAX, RECOVERY_METADATA, Record, RecordCompression, RecordError, RecordSink,
    RecordStats, Recorder, RecorderHandle, RecorderOptions, RecorderStatus, RecordingTail,
    Recovery, RunMetadata, TRAILER_METADATA, TimingRecord, Topic, TwistRecord, WrenchRecord,
    WriterFailure, partial_path, prepare_output, recover_recording, scan_recording,
};

// --- scenarios ---
mod bench;
mod controller;
mod split;
pub use bench::{
    Bench, BenchError, ControlLoad, RunOptions, RunReport, STOP_WINDOW_S, TASK_WALL_HISTOGRAM_KEY,
    WAKE_LATENCY_HISTOGRAM_KEY, control_load, default_recording_path, run,
};
pub use controller::{
    Controller, ControllerConfig, ControllerCounters, ControllerError, ControllerTick, FtSensorKind,
};
pub use split::{
    CONTACT_FORCE_N, ControlOptions, EmulateCounters, EmulateOptions, EmulateReport, Emulator,
    EmulatorEndpoint, FT300_BAUD, STARTUP_TIMEOUT_S, SplitError, control,
};
mod scenario;
mod summary;
mod tomlpos;
pub use scenario::{
    Acceptance, BusParams, DEFAULT_SCENARIO, LoadedScenario, Scenario, ScenarioError, StartConfig,
    builtin_names,
};
pub use summary::{
    CriterionResult, FINAL_WINDOW_S, GATED_BELOW, Observation, RunCounts, Summary, SummaryBuilder,
};

// end of re-exports
