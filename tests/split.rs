//! Split-process operation end to end: the [`Emulator`] and [`control`] on two threads of
//! this process, over the transports that work on any Linux kernel (SLCAN over TCP and over a
//! pty, cannelloni over loopback UDP, the FT 300 over a pty), and their failure modes; then
//! the `hilbench emulate` / `hilbench control` command line's errors and signal handling.
//!
//! Every run is on the real-time clock with no real-time set-up (no SCHED_FIFO, no pinning),
//! on a machine other builds share. The scenario is the built-in bottle, its acceptance
//! criteria unchanged, made to tolerate that machine:
//! - the executor's overrun policy at `log_only`, and the staleness timeouts of the
//!   supervisor, the NETCANOEM client, the arm client and the arm's own watchdog at half a
//!   second, so a stall shows up as overruns and late samples, never as a halt or a
//!   spurious fault;
//! - a 50-sample NETCANOEM tare instead of 200: the client polls one READ_SG at a time, so
//!   the tare lasts 200 bus round trips, and on a loaded machine those stretch it enough
//!   (first contact at 1.54 s seen over SLCAN TCP) to miss `contact_within_s` (1.5 s);
//! - cannelloni without batching delay (see [`unbatched`]).
//!
//! The assertions are on verdicts, counters and recordings, never on wall-clock times.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use hilbench::{
    BusOptions, BusSpec, ControlOptions, EmulateOptions, EmulateReport, Emulator, EmulatorEndpoint,
    FaultCause, LoadedScenario, RealClockConfig, RtSetup, RunOptions, RunReport, Scenario,
    SerialTarget, SplitError, TRAILER_METADATA, control,
};
use serde_json::Value;

/// The FT 300 stream's frame header (`0x20 0x4E`) and length (bytes).
const FT300_HEADER: [u8; 2] = [0x20, 0x4E];
const FT300_FRAME_LEN: usize = 16;

/// How long a helper waits for something that should happen at once (a port to open, a child
/// to start); only a bound against hanging, never asserted.
const PATIENCE: Duration = Duration::from_secs(30);

/// The built-in bottle, made to survive a shared, loaded machine (see the crate docs).
fn scenario() -> LoadedScenario {
    let text = Scenario::resolve("bottle").unwrap().text;
    let watchdog = "watchdog_timeout_s = 0.1";
    assert!(text.contains(watchdog), "bottle.toml changed: {watchdog}");
    let mut text = text.replace(watchdog, "watchdog_timeout_s = 0.5");
    text.push_str(
        "\n[executor]\noverrun = \"log_only\"\n\
         \n[supervisor]\nft_timeout_s = 0.5\narm_timeout_s = 0.5\n\
         \n[controller.ft]\nstale_timeout_ms = 500\ntare_samples = 50\n\
         \n[controller.arm]\nstatus_timeout_s = 0.5\n",
    );
    let loaded = Scenario::from_toml_str(&text, "split-test-bottle.toml").unwrap();
    assert_eq!(
        loaded.scenario.executor.overrun,
        hilbench::OverrunPolicy::LogOnly
    );
    loaded
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hilbench-split-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    let _ = std::fs::remove_file(&path);
    path
}

/// Two UDP ports free on loopback just now (bound and released).
fn free_udp_ports() -> (u16, u16) {
    let a = UdpSocket::bind("127.0.0.1:0").unwrap();
    let b = UdpSocket::bind("127.0.0.1:0").unwrap();
    (
        a.local_addr().unwrap().port(),
        b.local_addr().unwrap().port(),
    )
}

/// Bus options for cannelloni with no batching delay: every frame goes out at once.
///
/// With the default 1 ms flush timeout each hop holds a frame up to 1 ms, so a NETCANOEM
/// READ_SG round trip (one request in flight at a time) takes 3-4 ticks instead of 1-2; the
/// controller's 200-sample tare then takes about 0.7 s instead of 0.2 s and bottle misses
/// `contact_within_s` (first contact measured at 1.72-1.83 s against the 1.5 s limit).
fn unbatched() -> BusOptions {
    let mut bus = BusOptions::default();
    bus.cannelloni.batch.flush_timeout_us = 0;
    bus
}

/// A cannelloni pair on loopback: (the emulator's spec, the controller's spec), mirrored.
fn cannelloni_specs() -> (BusSpec, BusSpec) {
    let (emu, ctrl) = free_udp_ports();
    (
        format!("cannelloni:{emu}@127.0.0.1:{ctrl}")
            .parse()
            .unwrap(),
        format!("cannelloni:{ctrl}@127.0.0.1:{emu}")
            .parse()
            .unwrap(),
    )
}

/// SLCAN over TCP on a port the operating system picks.
fn slcan_tcp_any_port() -> BusSpec {
    BusSpec::SlcanTcp {
        host: "127.0.0.1".into(),
        port: 0,
    }
}

/// The `--can` spec of an endpoint's `connect_with`.
fn can_of(endpoints: &[EmulatorEndpoint]) -> BusSpec {
    let ep = endpoints
        .iter()
        .find(|e| e.what == "CAN")
        .expect("a CAN endpoint");
    ep.connect_with
        .strip_prefix("--can ")
        .expect("`--can SPEC`")
        .parse()
        .unwrap()
}

/// The FT 300 port of an endpoint's `connect_with`.
fn ft300_of(endpoints: &[EmulatorEndpoint]) -> String {
    let ep = endpoints
        .iter()
        .find(|e| e.what == "FT 300")
        .expect("an FT 300 endpoint");
    ep.connect_with
        .strip_prefix("--ft ft300:")
        .expect("`--ft ft300:PORT`")
        .to_string()
}

/// An emulator running on a thread of its own until [`RunningEmulator::finish`].
struct RunningEmulator {
    endpoints: Vec<EmulatorEndpoint>,
    stop: Arc<AtomicBool>,
    /// The emulator's receive counter as of its last progress report (about once a second).
    frames_received: Arc<AtomicU64>,
    thread: JoinHandle<EmulateReport>,
}

impl RunningEmulator {
    /// Opens the emulator on its thread and waits for its endpoints. With `stop_after`, the
    /// emulator stops itself at the first progress report after it received that many
    /// frames from the controller.
    fn start(
        loaded: &LoadedScenario,
        can: BusSpec,
        ft300: Option<SerialTarget>,
        stop_after: Option<u64>,
    ) -> RunningEmulator {
        let bus = match can {
            BusSpec::Cannelloni { .. } => unbatched(),
            _ => BusOptions::default(),
        };
        let loaded = loaded.clone();
        let stop = Arc::new(AtomicBool::new(false));
        let frames_received = Arc::new(AtomicU64::new(0));
        let (ready_tx, ready_rx) = mpsc::channel();
        let (thread_stop, thread_frames) = (Arc::clone(&stop), Arc::clone(&frames_received));
        let thread = std::thread::spawn(move || {
            let opts = EmulateOptions {
                can: Some(can),
                ft300,
                bus,
                setup: RtSetup::new(),
                clock: RealClockConfig::default(),
                ..EmulateOptions::default()
            };
            let emu = match Emulator::open(&loaded, &opts) {
                Ok(e) => e,
                Err(e) => panic!("the emulator does not open: {e}"),
            };
            ready_tx.send(emu.endpoints().to_vec()).unwrap();
            emu.run(Some(&thread_stop), |_, c| {
                thread_frames.store(c.frames_received, Ordering::Relaxed);
                if stop_after.is_some_and(|n| c.frames_received >= n) {
                    thread_stop.store(true, Ordering::Relaxed);
                }
            })
            .expect("the emulator runs")
        });
        let endpoints = ready_rx
            .recv_timeout(PATIENCE)
            .expect("the emulator's endpoints");
        RunningEmulator {
            endpoints,
            stop,
            frames_received,
            thread,
        }
    }

    /// Waits (sleeping) until the emulator reported at least `n` frames received.
    fn wait_for_frames(&self, n: u64) {
        let start = Instant::now();
        while self.frames_received.load(Ordering::Relaxed) < n {
            assert!(start.elapsed() < PATIENCE, "the controller never got going");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn finish(self) -> EmulateReport {
        // The controller is done: give the transport time to deliver what is still in flight
        // (under a loaded machine an I/O thread can lag by milliseconds) before stopping.
        std::thread::sleep(Duration::from_millis(300));
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().expect("the emulator thread")
    }

    /// Like [`RunningEmulator::finish`], but first waits (at most 3 s) until the emulator's
    /// once-a-second progress report shows `sent` frames received: on a loaded machine the
    /// emulator can lag the controller's last frames by more than the fixed 300 ms.
    fn finish_after(self, sent: u64) -> EmulateReport {
        let start = Instant::now();
        while self.frames_received.load(Ordering::Relaxed) < sent
            && start.elapsed() < Duration::from_secs(3)
        {
            std::thread::sleep(Duration::from_millis(50));
        }
        self.finish()
    }
}

/// Runs the scenario's controller on `can` (and the FT 300 on `ft300_port`) on this thread.
fn run_controller(
    loaded: &LoadedScenario,
    can: BusSpec,
    ft300_port: Option<String>,
    out: &Path,
    duration_s: Option<f64>,
) -> Result<RunReport, SplitError> {
    let bus = match can {
        BusSpec::Cannelloni { .. } => unbatched(),
        _ => BusOptions::default(),
    };
    control(
        loaded,
        &ControlOptions {
            can: Some(can),
            ft300_port,
            bus,
            run: RunOptions {
                out: Some(out.to_owned()),
                seed: None,
                duration_s,
                realtime: Some((RtSetup::new(), RealClockConfig::default())),
                stop: None,
                recorder: None,
                overrun: None,
            },
        },
    )
}

/// What a finished recording holds.
#[derive(Debug)]
struct Recording {
    /// Messages per topic.
    counts: BTreeMap<String, u64>,
    /// (log time, message) of every message, in file order.
    messages: Vec<(String, u64, Value)>,
    /// Metadata records by name.
    metadata: BTreeMap<String, BTreeMap<String, String>>,
}

impl Recording {
    /// Reads `path` back with the mcap crate: the summary section must be there (the file was
    /// finished) and every message must decode.
    fn read(path: &Path) -> Recording {
        let bytes =
            std::fs::read(path).unwrap_or_else(|e| panic!("recording {}: {e}", path.display()));
        let summary = mcap::Summary::read(&bytes)
            .expect("a valid MCAP file")
            .expect("a finished MCAP file has a summary");
        let mut counts = BTreeMap::new();
        let mut messages = Vec::new();
        for m in mcap::MessageStream::new(&bytes).expect("message stream") {
            let m = m.expect("every message decodes");
            *counts.entry(m.channel.topic.clone()).or_insert(0) += 1;
            let v: Value = serde_json::from_slice(&m.data).expect("message JSON");
            messages.push((m.channel.topic.clone(), m.log_time, v));
        }
        let total = summary.stats.as_ref().map_or(0, |s| s.message_count);
        assert_eq!(
            total,
            messages.len() as u64,
            "the statistics match the file"
        );
        let mut metadata = BTreeMap::new();
        for r in mcap::read::LinearReader::new(&bytes).expect("reader") {
            if let mcap::records::Record::Metadata(m) = r.expect("record") {
                metadata.insert(m.name.clone(), m.metadata.clone());
            }
        }
        Recording {
            counts,
            messages,
            metadata,
        }
    }

    fn count(&self, topic: &str) -> u64 {
        self.counts.get(topic).copied().unwrap_or(0)
    }

    fn events(&self) -> impl Iterator<Item = (u64, &Value)> {
        self.messages
            .iter()
            .filter(|(t, _, _)| t == "/events")
            .map(|(_, time, v)| (*time, v))
    }

    /// The first fault event: (log time, code).
    fn first_fault(&self) -> Option<(u64, u64)> {
        self.events()
            .find(|(_, v)| v["kind"] == "fault")
            .map(|(t, v)| (t, v["code"].as_u64().unwrap_or(0)))
    }

    /// The run's metadata (every key but the end-of-run trailer's).
    fn run_metadata(&self) -> &BTreeMap<String, String> {
        self.metadata
            .iter()
            .find(|(name, _)| name.as_str() != TRAILER_METADATA)
            .map(|(_, m)| m)
            .expect("a run metadata record")
    }
}

/// Time of first contact (truth) of the test scenario on the simulated clock, in-process,
/// with the NETCANOEM or the FT 300 as the sensor.
fn reference_contact_s(ft300: bool) -> f64 {
    let mut text = scenario().text;
    if ft300 {
        text.push_str("\n[controller]\nsensor = \"ft300\"\n");
    }
    let loaded = Scenario::from_toml_str(&text, "split-test-reference.toml").unwrap();
    let report = hilbench::run(&loaded, &RunOptions::default()).unwrap();
    report
        .summary
        .time_to_contact_s
        .expect("the reference run touches")
}

fn criteria(r: &RunReport) -> String {
    format!("ended by {}; {:#?}", r.ended_by, r.summary.criteria)
}

/// The checks every clean closed loop must pass: the verdict, the arm at rest, a complete
/// recording, and the two sides' frame counters agreeing.
fn assert_clean_run(ctrl: &RunReport, emu: &EmulateReport, out: &Path, bus: &BusSpec) {
    let s = &ctrl.summary;
    eprintln!(
        "{bus}: contact {:?} s, aligned {:?} s, overruns {} (emulator {}), counts {:?}, \
         emulator {:?}",
        s.time_to_contact_s,
        s.time_to_alignment_s,
        ctrl.timing.clock.overruns,
        emu.timing.clock.overruns,
        s.counts,
        emu.counters
    );
    assert!(ctrl.summary.passed, "bottle fails: {}", criteria(ctrl));
    assert_eq!(ctrl.ended_by, "end of scenario");
    // Contact as the controller process estimates it (the model at the reported pose, or the
    // measured force) lands where the simulation's truth puts it for the same scenario and
    // sensor, give or take one 10 ms status report, transport and a stall; the force alone
    // comes 90 ms (with this scenario's FT 300) to 160 ms late.
    let truth = reference_contact_s(ctrl.ft300.is_some());
    let seen = s.time_to_contact_s.expect("contact");
    assert!(
        (seen - truth).abs() < 0.06,
        "{bus}: contact at {seen} s, the simulation's truth says {truth} s"
    );
    let c = &ctrl.summary.counts;
    assert_eq!(c.faults, 0);
    assert_eq!(c.frames_rejected, 0, "nothing on a clean link is refused");
    assert!(
        ctrl.final_joint_speed_radps < 1e-3,
        "the arm stops at the end ({} rad/s)",
        ctrl.final_joint_speed_radps
    );

    let rec = Recording::read(out);
    let stats = ctrl.record_stats.as_ref().expect("record stats");
    assert!(
        rec.count("/can/tx") > 0 && rec.count("/can/rx") > 0,
        "{:?}",
        rec.counts
    );
    if stats.dropped_records == 0 {
        assert_eq!(
            rec.count("/can/tx"),
            c.frames_sent,
            "every sent frame recorded"
        );
        assert_eq!(
            rec.count("/can/rx"),
            c.frames_received,
            "every received frame recorded"
        );
    }
    assert_eq!(rec.run_metadata().get("bus"), Some(&bus.to_string()));
    assert!(
        rec.metadata.contains_key(TRAILER_METADATA),
        "{:?}",
        rec.metadata.keys()
    );
    assert!(rec.first_fault().is_none(), "no fault event");

    // The emulator got every command the controller sent but the few in flight when it was
    // stopped (none, normally: the controller ends with a stop window); the controller got
    // some of what the emulator sent (not what went out before it connected or after it
    // finished).
    let e = &emu.counters;
    assert!(
        e.frames_received <= c.frames_sent && e.frames_received + 8 >= c.frames_sent,
        "emulator received {} of the controller's {} frames",
        e.frames_received,
        c.frames_sent
    );
    assert!(
        c.frames_received <= e.frames_sent,
        "controller received {} of the emulator's {} frames",
        c.frames_received,
        e.frames_sent
    );
    assert!(c.frames_sent > 500 && c.frames_received > 2000, "{c:?}");
    assert_eq!(e.bus_errors, 0);
    assert_eq!(emu.arm_rejected, 0, "the arm took every command");
    assert_eq!(emu.netcanoem_rejected, 0);
    assert!(
        emu.final_in_contact,
        "the emulator's truth: in contact at the end"
    );
    assert!(
        emu.final_misalignment_deg < 1.0,
        "the emulator's truth: aligned ({} deg)",
        emu.final_misalignment_deg
    );
}

// ------------------------------------------------------------------------------------------
// Closed loops
// ------------------------------------------------------------------------------------------

#[test]
fn bottle_passes_over_slcan_tcp() {
    let loaded = scenario();
    let emu = RunningEmulator::start(&loaded, slcan_tcp_any_port(), None, None);
    let can = can_of(&emu.endpoints);
    assert!(
        matches!(can, BusSpec::SlcanTcp { port, .. } if port != 0),
        "{can}"
    );
    let out = tmp("slcan-tcp.mcap");
    let ctrl = run_controller(&loaded, can.clone(), None, &out, None).unwrap();
    let emu = emu.finish_after(ctrl.summary.counts.frames_sent);
    assert_clean_run(&ctrl, &emu, &out, &can);
    assert!(emu.serial.is_none());
}

#[test]
fn bottle_passes_over_slcan_on_a_pty() {
    let loaded = scenario();
    let spec: BusSpec = "slcan:pty".parse().unwrap();
    let emu = RunningEmulator::start(&loaded, spec, None, None);
    let can = can_of(&emu.endpoints);
    assert!(
        matches!(&can, BusSpec::Slcan { port, .. } if port.starts_with("/dev/")),
        "{can}"
    );
    let out = tmp("slcan-pty.mcap");
    let ctrl = run_controller(&loaded, can.clone(), None, &out, None).unwrap();
    let emu = emu.finish_after(ctrl.summary.counts.frames_sent);
    assert_clean_run(&ctrl, &emu, &out, &can);
}

#[test]
fn bottle_passes_over_cannelloni_on_loopback_udp() {
    let loaded = scenario();
    let (emu_spec, ctrl_spec) = cannelloni_specs();
    let emu = RunningEmulator::start(&loaded, emu_spec, None, None);
    let out = tmp("cannelloni.mcap");
    let ctrl = run_controller(&loaded, ctrl_spec.clone(), None, &out, None).unwrap();
    let emu = emu.finish_after(ctrl.summary.counts.frames_sent);
    assert_clean_run(&ctrl, &emu, &out, &ctrl_spec);
}

#[test]
fn bottle_passes_with_the_ft300_on_a_pty() {
    let loaded = scenario();
    let emu = RunningEmulator::start(&loaded, slcan_tcp_any_port(), Some(SerialTarget::Pty), None);
    let can = can_of(&emu.endpoints);
    let port = ft300_of(&emu.endpoints);
    assert!(port.starts_with("/dev/"), "{port}");
    let out = tmp("ft300.mcap");
    let ctrl = run_controller(&loaded, can.clone(), Some(port.clone()), &out, None).unwrap();
    let emu = emu.finish_after(ctrl.summary.counts.frames_sent);
    assert_clean_run(&ctrl, &emu, &out, &can);
    let rec = Recording::read(&out);
    assert_eq!(
        rec.run_metadata().get("ft_sensor"),
        Some(&format!("ft300:{port}"))
    );
    assert!(rec.count("/ft/measured") > 0);
    // The sensor's stream went out (100 Hz, 16 bytes a frame) and the controller's Modbus
    // start-up and stop came in.
    let serial = emu.serial.expect("the FT 300 link's counters");
    assert!(serial.tx_bytes > 100 * FT300_FRAME_LEN as u64, "{serial:?}");
    assert!(serial.rx_bytes > 0, "{serial:?}");
    assert_eq!(serial.io_errors, 0, "{serial:?}");
    assert_eq!(emu.counters.serial_bytes_lost, 0);
}

// ------------------------------------------------------------------------------------------
// Faults mid-run
// ------------------------------------------------------------------------------------------

/// The `/cmd/twist` messages after `t_ns` are all zero.
fn commands_zero_after(rec: &Recording, t_ns: u64) -> bool {
    let zero = |v: &Value| ["x", "y", "z"].iter().all(|k| v[k].as_f64() == Some(0.0));
    let after: Vec<_> = rec
        .messages
        .iter()
        .filter(|(topic, time, _)| topic == "/cmd/twist" && *time > t_ns)
        .collect();
    !after.is_empty()
        && after
            .iter()
            .all(|(_, _, v)| zero(&v["linear"]) && zero(&v["angular"]))
}

/// The arm twist frames (`ARM_TWIST_LIN` 0x100, `ARM_TWIST_ANG` 0x101) on `/can/tx` after
/// `t_ns` all carry zero velocity (bytes 0-5).
fn twist_frames_zero_after(rec: &Recording, t_ns: u64) -> bool {
    let frames: Vec<_> = rec
        .messages
        .iter()
        .filter(|(topic, time, v)| {
            topic == "/can/tx" && *time > t_ns && matches!(v["id"].as_u64(), Some(0x100 | 0x101))
        })
        .collect();
    !frames.is_empty()
        && frames.iter().all(|(_, _, v)| {
            v["data"]
                .as_array()
                .is_some_and(|d| d.len() == 8 && d[..6].iter().all(|b| b.as_u64() == Some(0)))
        })
}

/// `/can/rx` frames on `id` in the recording.
fn received_on(rec: &Recording, id: u64) -> usize {
    rec.messages
        .iter()
        .filter(|(topic, _, v)| topic == "/can/rx" && v["id"].as_u64() == Some(id))
        .count()
}

#[test]
fn an_emulator_that_stops_mid_run_faults_the_controller_which_commands_zero() {
    let loaded = scenario();
    // cannelloni: a peer that stops is silence on the CAN side, not a hang-up.
    let (emu_spec, ctrl_spec) = cannelloni_specs();
    // About 1.5 s of the controller's 200 frames a second, then the emulator stops itself.
    let emu = RunningEmulator::start(&loaded, emu_spec, Some(SerialTarget::Pty), Some(300));
    let port = ft300_of(&emu.endpoints);
    let out = tmp("stall.mcap");
    let ctrl = run_controller(&loaded, ctrl_spec, Some(port), &out, Some(6.0)).unwrap();
    let emu = emu.thread.join().expect("the emulator thread");
    assert_eq!(emu.ended_by, "stop requested (signal)", "it stopped itself");
    assert!(
        emu.counters.frames_received >= 300,
        "it stopped mid-run: {:?}",
        emu.counters
    );

    assert!(!ctrl.summary.passed, "a stalled run cannot pass");
    assert_eq!(ctrl.summary.counts.faults, 1, "{}", criteria(&ctrl));
    let no_faults = ctrl
        .summary
        .criteria
        .iter()
        .find(|c| c.name == "no_faults")
        .expect("the no_faults criterion");
    assert!(!no_faults.pass);
    assert!(ctrl.final_joint_speed_radps.is_finite());

    let rec = Recording::read(&out);
    let (t_fault, code) = rec.first_fault().expect("a fault event in the recording");
    assert!(
        [FaultCause::FtStale.code(), FaultCause::ArmLost.code()].contains(&(code as u32)),
        "fault code {code}: {:?}",
        rec.events().collect::<Vec<_>>()
    );
    assert!(
        commands_zero_after(&rec, t_fault),
        "every command after the fault is zero"
    );
    assert!(rec.metadata.contains_key(TRAILER_METADATA));
}

/// A TCP relay between the controller and the emulator's SLCAN adapter that writes `junk`
/// into the adapter-to-host stream at a line boundary every `every` lines, once the first
/// `after` lines have passed (the host's open is long done by then). Returns its port and
/// the number of injections so far.
fn slcan_tcp_relay(
    upstream: (String, u16),
    junk: &'static [u8],
    after: u64,
    every: u64,
) -> (u16, Arc<AtomicU64>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let injected = Arc::new(AtomicU64::new(0));
    let count = Arc::clone(&injected);
    std::thread::spawn(move || {
        let (host, _) = listener.accept().unwrap();
        let adapter = TcpStream::connect((upstream.0.as_str(), upstream.1)).unwrap();
        // As the SLCAN client and server do: no Nagle delay on a line protocol.
        host.set_nodelay(true).unwrap();
        adapter.set_nodelay(true).unwrap();
        let (mut host_r, mut adapter_w) = (host.try_clone().unwrap(), adapter.try_clone().unwrap());
        std::thread::spawn(move || {
            let _ = std::io::copy(&mut host_r, &mut adapter_w);
            let _ = adapter_w.shutdown(Shutdown::Write);
        });
        let (mut adapter_r, mut host_w) = (adapter, host);
        let mut buf = [0u8; 4096];
        let (mut lines, mut next) = (0u64, after);
        loop {
            let n = match adapter_r.read(&mut buf) {
                Ok(0) | Err(_) => break,
                Ok(n) => n,
            };
            if host_w.write_all(&buf[..n]).is_err() {
                break;
            }
            lines += buf[..n].iter().filter(|&&b| b == b'\r').count() as u64;
            if lines >= next && buf[n - 1] == b'\r' {
                if host_w.write_all(junk).is_err() {
                    break;
                }
                count.fetch_add(1, Ordering::Relaxed);
                next = lines + every;
            }
        }
        let _ = host_w.shutdown(Shutdown::Write);
    });
    (port, injected)
}

#[test]
fn garbage_on_the_slcan_link_is_survived_and_a_bad_frame_is_counted() {
    let loaded = scenario();
    let emu = RunningEmulator::start(&loaded, slcan_tcp_any_port(), None, None);
    let BusSpec::SlcanTcp { host, port } = can_of(&emu.endpoints) else {
        panic!("an SLCAN TCP endpoint");
    };
    // Bytes that are no SLCAN at all, a line no command starts with, and one well-formed
    // frame on an arm status id no report uses (0x18F), which the arm client must refuse.
    const JUNK: &[u8] = b"\x00\xff\x80\x1b[2J\n\rqwerty\rt18F80011223344556677\r";
    let (relay, injected) = slcan_tcp_relay((host, port), JUNK, 2000, 1000);
    let can = BusSpec::SlcanTcp {
        host: "127.0.0.1".into(),
        port: relay,
    };
    let out = tmp("slcan-garbage.mcap");
    let ctrl = run_controller(&loaded, can, None, &out, None).unwrap();
    let emu = emu.finish();
    let n = injected.load(Ordering::Relaxed);
    assert!(n >= 5, "the relay injected junk {n} times");
    assert!(
        ctrl.summary.passed,
        "garbage breaks the run: {}",
        criteria(&ctrl)
    );
    assert_eq!(ctrl.summary.counts.faults, 0);
    // Every injected 0x18F frame the controller read is refused and counted (the last
    // injection may land after it stopped reading).
    let rejected = ctrl.summary.counts.frames_rejected;
    assert!(rejected >= 1 && rejected <= n, "rejected {rejected} of {n}");
    // The non-SLCAN bytes and the bad line are counted by the client's link.
    let link = ctrl.link.as_ref().expect("control reports its link");
    assert!(
        link.counters.garbage_bytes + link.counters.bad_lines >= 1,
        "{:?}",
        link.counters
    );
    let rec = Recording::read(&out);
    if ctrl
        .record_stats
        .as_ref()
        .is_some_and(|s| s.dropped_records == 0)
    {
        assert_eq!(received_on(&rec, 0x18F) as u64, rejected);
    }
    assert!(emu.counters.frames_received > 0);
}

/// A corrupt FT 300 stream frame: the right header, a CRC that does not match.
fn corrupt_ft300_frame() -> [u8; FT300_FRAME_LEN] {
    let mut f = [0u8; FT300_FRAME_LEN];
    f[..2].copy_from_slice(&FT300_HEADER);
    for seed in 0u8.. {
        for (i, b) in f[2..14].iter_mut().enumerate() {
            *b = seed.wrapping_add(i as u8).wrapping_mul(37);
        }
        let crc = hilbench::firmware_sim::crc16_modbus(&f[..14]).to_le_bytes();
        let bad = [crc[0] ^ 0x5A, crc[1] ^ 0xA5];
        // Wrong in either byte order.
        if bad != crc && bad != [crc[1], crc[0]] {
            f[14..].copy_from_slice(&bad);
            return f;
        }
    }
    unreachable!()
}

/// Two pty pairs relayed into each other: the emulator opens `device_path`, the controller
/// `host_path`. Once `after` bytes of the sensor's stream have passed, every `every`th chunk
/// toward the controller is followed by `junk`. Returns the paths and the injection count.
fn ft300_pty_relay(junk: Vec<u8>, after: u64, every: u64) -> (String, String, Arc<AtomicU64>) {
    let (tx, rx) = mpsc::channel();
    let injected = Arc::new(AtomicU64::new(0));
    let count = Arc::clone(&injected);
    std::thread::spawn(move || {
        use tokio::io::{AsyncReadExt, AsyncWriteExt};
        use tokio_serial::SerialPort;
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async move {
            // The slave handles stay open so neither master sees a hang-up before the
            // emulator and the controller open their ends.
            let (mut dev, dev_slave) = tokio_serial::SerialStream::pair().unwrap();
            let (mut host, host_slave) = tokio_serial::SerialStream::pair().unwrap();
            tx.send((dev_slave.name().unwrap(), host_slave.name().unwrap()))
                .unwrap();
            let (mut dbuf, mut hbuf) = ([0u8; 1024], [0u8; 1024]);
            let (mut relayed, mut chunks) = (0u64, 0u64);
            let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
            loop {
                tokio::select! {
                    r = AsyncReadExt::read(&mut dev, &mut dbuf) => {
                        // A master reads EIO while no program holds the slave; wait.
                        let Ok(n) = r else {
                            tokio::time::sleep(Duration::from_millis(5)).await;
                            continue;
                        };
                        if n == 0 { continue; }
                        if AsyncWriteExt::write_all(&mut host, &dbuf[..n]).await.is_err() { break; }
                        relayed += n as u64;
                        chunks += 1;
                        if relayed >= after && chunks % every == 0 {
                            if AsyncWriteExt::write_all(&mut host, &junk).await.is_err() { break; }
                            count.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    r = AsyncReadExt::read(&mut host, &mut hbuf) => {
                        let Ok(n) = r else {
                            tokio::time::sleep(Duration::from_millis(5)).await;
                            continue;
                        };
                        if n > 0 && AsyncWriteExt::write_all(&mut dev, &hbuf[..n]).await.is_err() { break; }
                    }
                    _ = tokio::time::sleep_until(deadline) => break,
                }
            }
            drop((dev_slave, host_slave));
        });
    });
    let (dev, host) = rx.recv().unwrap();
    (dev, host, injected)
}

#[test]
fn garbage_on_the_ft300_line_is_survived_and_corrupt_frames_are_counted() {
    let loaded = scenario();
    // Noise, then a frame-shaped run of bytes with a bad CRC.
    let mut junk = b"\x13\x37noise\xff\xff".to_vec();
    junk.extend_from_slice(&corrupt_ft300_frame());
    // After two seconds of the stream (1 600 bytes a second), every 40th chunk.
    let (dev_path, host_path, injected) = ft300_pty_relay(junk, 3200, 40);
    let emu = RunningEmulator::start(
        &loaded,
        slcan_tcp_any_port(),
        Some(SerialTarget::Port {
            path: dev_path,
            baud: hilbench::FT300_BAUD,
        }),
        None,
    );
    let can = can_of(&emu.endpoints);
    let out = tmp("ft300-garbage.mcap");
    let ctrl = run_controller(&loaded, can, Some(host_path), &out, None).unwrap();
    let emu = emu.finish();
    let n = injected.load(Ordering::Relaxed);
    assert!(n >= 3, "the relay injected junk {n} times");
    assert!(
        ctrl.summary.passed,
        "garbage breaks the run: {}",
        criteria(&ctrl)
    );
    assert_eq!(ctrl.summary.counts.faults, 0);
    // The corrupt frames reach the FT 300 client's CRC check (counted as rejected frames).
    assert!(
        ctrl.summary.counts.frames_rejected >= 1,
        "{:?}",
        ctrl.summary.counts
    );
    let ft = ctrl.ft300.expect("an FT 300 run reports its client");
    assert!(ft.bad_crc_frames >= 1, "{ft:?}");
    assert!(ctrl.serial.is_some_and(|s| s.rx_bytes > 0));
    Recording::read(&out);
    assert!(emu.serial.is_some_and(|s| s.tx_bytes > 0));
}

#[test]
fn a_truncated_cannelloni_packet_mid_run_is_dropped_and_the_run_passes() {
    let loaded = scenario();
    let (emu_spec, ctrl_spec) = cannelloni_specs();
    let BusSpec::Cannelloni { local_port, .. } = ctrl_spec else {
        unreachable!()
    };
    let emu = RunningEmulator::start(&loaded, emu_spec, None, None);
    let frames_received = Arc::clone(&emu.frames_received);
    let injector = std::thread::spawn(move || {
        let start = Instant::now();
        while frames_received.load(Ordering::Relaxed) < 200 {
            assert!(start.elapsed() < PATIENCE, "the controller never got going");
            std::thread::sleep(Duration::from_millis(20));
        }
        // From another port on the peer's address: cannelloni accepts it (it compares
        // addresses only).
        let s = UdpSocket::bind("127.0.0.1:0").unwrap();
        let to = ("127.0.0.1", local_port);
        // One frame 0x123 announcing 3 data bytes, with one present.
        s.send_to(&[2, 0, 0, 0, 1, 0, 0, 1, 0x23, 3, 0x11], to)
            .unwrap();
        // A short header.
        s.send_to(&[2, 0], to).unwrap();
        // Then a well-formed packet with one frame on an arm status id no report uses: it
        // shows the datagrams reached the controller's socket.
        s.send_to(&[2, 0, 0x77, 0, 1, 0, 0, 1, 0x8F, 2, 0xAB, 0xCD], to)
            .unwrap();
    });
    let out = tmp("cannelloni-truncated.mcap");
    let ctrl = run_controller(&loaded, ctrl_spec, None, &out, None).unwrap();
    let emu = emu.finish();
    injector.join().expect("the injector");
    assert!(
        ctrl.summary.passed,
        "a bad packet breaks the run: {}",
        criteria(&ctrl)
    );
    assert_eq!(ctrl.summary.counts.faults, 0);
    assert_eq!(
        ctrl.summary.counts.frames_rejected, 1,
        "the well-formed stray frame is refused, the truncated one never decoded"
    );
    // The truncated packet and the short header are counted by the link.
    let link = ctrl.link.as_ref().expect("control reports its link");
    assert!(link.counters.bad_packets >= 1, "{:?}", link.counters);
    let rec = Recording::read(&out);
    if ctrl
        .record_stats
        .as_ref()
        .is_some_and(|s| s.dropped_records == 0)
    {
        assert_eq!(received_on(&rec, 0x18F), 1);
    }
    assert_eq!(
        received_on(&rec, 0x123),
        0,
        "nothing of the truncated packet"
    );
    assert!(emu.counters.frames_received > 0);
}

// ------------------------------------------------------------------------------------------
// Errors before the run
// ------------------------------------------------------------------------------------------

const MISSING: &str = "/dev/hilbench-missing";

#[test]
fn a_missing_slcan_port_is_an_open_error_naming_it_and_records_nothing() {
    let loaded = scenario();
    let out = tmp("missing-slcan.mcap");
    let spec: BusSpec = format!("slcan:{MISSING}").parse().unwrap();
    let e = run_controller(&loaded, spec, None, &out, None).expect_err("no such port");
    assert!(matches!(e, SplitError::Open { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(msg.contains(MISSING) && msg.contains("--can"), "{msg}");
    assert!(
        !out.exists(),
        "no recording is started for a run that never opened"
    );
}

#[test]
fn a_missing_ft300_port_is_an_open_error_naming_it_and_records_nothing() {
    let loaded = scenario();
    let out = tmp("missing-ft300.mcap");
    // The CAN side opens (cannelloni needs no peer to open); the FT 300 port does not.
    let (_, ctrl_spec) = cannelloni_specs();
    let e = run_controller(&loaded, ctrl_spec, Some(MISSING.into()), &out, None)
        .expect_err("no such port");
    assert!(matches!(e, SplitError::Open { .. }), "{e:?}");
    let msg = e.to_string();
    assert!(msg.contains(&format!("--ft ft300:{MISSING}")), "{msg}");
    assert!(!out.exists());
}

#[test]
fn the_emulator_refuses_buses_it_cannot_serve() {
    let loaded = scenario();
    for spec in ["virtual", "slcan:/dev/ttyUSB0", "slcan-tcp:192.0.2.1:5000"] {
        let opts = EmulateOptions {
            can: Some(spec.parse().unwrap()),
            ..EmulateOptions::default()
        };
        let e = Emulator::open(&loaded, &opts).expect_err(spec);
        assert!(matches!(e, SplitError::Spec { .. }), "{spec}: {e:?}");
        assert!(e.to_string().starts_with("--can "), "{e}");
    }
    // A missing FT 300 port is named too.
    let opts = EmulateOptions {
        can: Some(cannelloni_specs().0),
        ft300: Some(SerialTarget::Port {
            path: MISSING.into(),
            baud: hilbench::FT300_BAUD,
        }),
        ..EmulateOptions::default()
    };
    let e = Emulator::open(&loaded, &opts).expect_err("no such port");
    assert!(matches!(e, SplitError::Open { .. }), "{e:?}");
    assert!(e.to_string().contains(MISSING), "{e}");
}

// ------------------------------------------------------------------------------------------
// The command line
// ------------------------------------------------------------------------------------------

/// Runs `hilbench ARGS` in a scratch directory; returns (exit code, stdout, stderr).
fn hilbench(args: &[&str]) -> (Option<i32>, String, String) {
    let dir = tmp("cli-scratch");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_hilbench"))
        .args(args)
        .current_dir(&dir)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
    assert!(
        leftovers.is_empty(),
        "{args:?} left files behind: {leftovers:?}"
    );
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn cli_errors_exit_2_with_one_line_naming_the_problem() {
    let (_, cannelloni) = cannelloni_specs();
    let cannelloni = cannelloni.to_string();
    let missing_ft = format!("ft300:{MISSING}");
    let missing_can = format!("slcan:{MISSING}");
    let cases: &[(&[&str], &str)] = &[
        (&["control", "--can", &missing_can], MISSING),
        (
            &["control", "--can", &cannelloni, "--ft", &missing_ft],
            MISSING,
        ),
        (&["control", "--can", "bogus:x"], "bogus"),
        (&["control", "--can", "slcan-tcp:nohost"], "nohost"),
        (
            &["control", "--can", "virtual", "--ft", "ft400:/dev/x"],
            "ft400",
        ),
        (&["emulate", "--can", "virtual"], "virtual"),
        (&["emulate", "--can", "bogus:x"], "bogus"),
        (
            &["emulate", "--can", "slcan:pty", "--ft300", MISSING],
            MISSING,
        ),
    ];
    for (args, names) in cases {
        let (code, stdout, stderr) = hilbench(args);
        assert_eq!(
            code,
            Some(2),
            "{args:?}: stdout {stdout:?} stderr {stderr:?}"
        );
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(
            lines.len(),
            1,
            "{args:?}: one line on stderr, got {stderr:?}"
        );
        assert!(lines[0].contains(names), "{args:?}: {stderr:?}");
        assert!(lines[0].starts_with("hilbench "), "{args:?}: {stderr:?}");
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr:?}");
    }
}

/// Sends `signal` to `pid`.
fn kill(pid: u32, signal: libc::c_int) {
    let pid = libc::pid_t::try_from(pid).unwrap();
    // SAFETY: kill(2) has no memory-safety preconditions.
    assert_eq!(
        unsafe { libc::kill(pid, signal) },
        0,
        "kill({pid}, {signal})"
    );
}

#[test]
fn sigterm_stops_hilbench_control_which_finishes_its_recording() {
    let loaded = scenario();
    let scenario_path = tmp("sigterm-scenario.toml");
    std::fs::write(&scenario_path, &loaded.text).unwrap();
    let emu = RunningEmulator::start(&loaded, slcan_tcp_any_port(), None, None);
    let can = can_of(&emu.endpoints).to_string();
    let out = tmp("sigterm.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_hilbench"))
        .args([
            "control",
            "--can",
            &can,
            "--cpu",
            "any",
            "--priority",
            "0",
            "--out",
        ])
        .arg(&out)
        .arg(&scenario_path)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The controller is talking (about a second of commands) when the signal comes.
    emu.wait_for_frames(200);
    kill(child.id(), libc::SIGTERM);
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > PATIENCE {
            let _ = child.kill();
            panic!("hilbench control did not exit after SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut stdout = String::new();
    let mut stderr = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut stdout)
        .unwrap();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    let emu = emu.finish();
    // It handled the signal (not killed by it) and judged the short run: failed, exit 1.
    assert_eq!(status.code(), Some(1), "{status:?}\n{stdout}\n{stderr}");
    assert!(
        stdout.contains("ended by stop requested (signal)"),
        "{stdout}\n{stderr}"
    );
    assert!(stdout.trim_end().ends_with("FAIL"), "{stdout}");
    let rec = Recording::read(&out);
    assert!(
        rec.metadata.contains_key(TRAILER_METADATA),
        "the file is finished"
    );
    assert!(rec.count("/can/tx") > 0);
    // The recording says what ended the run, once, before the stop window.
    let ends: Vec<_> = rec
        .events()
        .filter(|(_, v)| v["kind"] == "run_end")
        .map(|(t, v)| (t, v["detail"].as_str().unwrap_or("").to_string()))
        .collect();
    assert_eq!(ends.len(), 1, "{ends:?}");
    assert_eq!(ends[0].1, "stop requested (signal)");
    // It stopped early, and the last thing it commanded is zero velocity.
    let last_tick = rec
        .messages
        .iter()
        .filter(|(t, _, _)| t == "/exec/timing")
        .map(|(_, time, _)| *time)
        .max()
        .expect("timing records");
    let end_ns = (loaded.scenario.duration_s * 1e9) as u64;
    assert!(last_tick < end_ns, "stopped before the scenario's end");
    // The stop window is 0.3 s of zero commands, on the wire and in /cmd/twist.
    let window = last_tick.saturating_sub(200_000_000);
    assert!(
        twist_frames_zero_after(&rec, window),
        "the arm gets zero velocity before the controller exits"
    );
    assert!(
        commands_zero_after(&rec, window),
        "the recording shows the zero command"
    );
    assert!(emu.counters.frames_received > 0);
}

/// Parses a cannelloni data packet into (id, data) pairs (classic frames only).
fn cannelloni_frames(packet: &[u8]) -> Vec<(u32, Vec<u8>)> {
    let mut out = Vec::new();
    if packet.len() < 5 || packet[0] != 2 || packet[1] != 0 {
        return out;
    }
    let count = u16::from_be_bytes([packet[3], packet[4]]);
    let mut rest = &packet[5..];
    for _ in 0..count {
        if rest.len() < 5 {
            break;
        }
        let id = u32::from_be_bytes([rest[0], rest[1], rest[2], rest[3]]) & 0x1FFF_FFFF;
        let len = usize::from(rest[4] & 0x0F).min(8);
        if rest.len() < 5 + len {
            break;
        }
        out.push((id, rest[5..5 + len].to_vec()));
        rest = &rest[5 + len..];
    }
    out
}

#[test]
fn a_burst_of_sensor_requests_in_one_emulator_tick_is_answered_in_full() {
    // A host that fell behind (or a transport that delivers in bursts) hands the emulator
    // many READ_SG requests at once. A board answers each as it comes, so every one gets its
    // reply and the status word shows no dropped reply (bit 14).
    let loaded = scenario();
    let host = UdpSocket::bind("127.0.0.1:0").unwrap();
    let host_port = host.local_addr().unwrap().port();
    let (emu_port, _) = free_udp_ports();
    let spec: BusSpec = format!("cannelloni:{emu_port}@127.0.0.1:{host_port}")
        .parse()
        .unwrap();
    let emu = RunningEmulator::start(&loaded, spec, None, None);
    const BURST: usize = 20;
    let mut packet = vec![2, 0, 0, 0, BURST as u8];
    for _ in 0..BURST {
        packet.extend_from_slice(&[0, 0, 0x02, 0x00, 0]); // READ_SG to base 0x20, DLC 0
    }
    host.send_to(&packet, ("127.0.0.1", emu_port)).unwrap();
    host.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let mut statuses = Vec::new();
    let mut buf = [0u8; 2048];
    let start = Instant::now();
    while statuses.len() < BURST && start.elapsed() < Duration::from_secs(3) {
        let Ok(n) = host.recv(&mut buf) else { continue };
        for (id, data) in cannelloni_frames(&buf[..n]) {
            if id == 0x200 && data.len() == 8 {
                statuses.push(u16::from_be_bytes([data[0], data[1]]));
            }
        }
    }
    let emu = emu.finish();
    assert_eq!(emu.counters.frames_received, BURST as u64);
    assert_eq!(statuses.len(), BURST, "replies: {statuses:04x?}");
    assert!(
        statuses.iter().all(|s| s & 0x4000 == 0),
        "a reply was dropped (status bit 14): {statuses:04x?}"
    );
}

#[test]
fn the_stop_window_records_the_zero_command_it_sends() {
    // In-process on the simulated clock: the same controller and stop window as `control`.
    let loaded = scenario();
    let out = tmp("stop-window.mcap");
    let stop = AtomicBool::new(false);
    let opts = RunOptions {
        out: Some(out.clone()),
        stop: Some(&stop),
        ..RunOptions::default()
    };
    let mut bench = hilbench::Bench::simulated(&loaded, &opts).unwrap();
    // Stop during the approach, while the policy commands motion.
    bench
        .run_until(hilbench::firmware_sim::SimTime::from_millis(1000), None)
        .unwrap();
    assert!(bench.controller().last().command.linear_mps.norm() > 1e-3);
    stop.store(true, Ordering::Relaxed);
    let end = bench.end();
    bench.run_until(end, Some(&stop)).unwrap();
    let report = bench.finish("stop requested (signal)").unwrap();
    assert!(report.final_joint_speed_radps < 1e-3);
    let rec = Recording::read(&out);
    let stop_ns = 1_000_000_000;
    assert!(twist_frames_zero_after(&rec, stop_ns + 1_000_000));
    // Ten arm command periods in the 0.3 s window at least, every one zero.
    let recorded = rec
        .messages
        .iter()
        .filter(|(t, time, _)| t == "/cmd/twist" && *time > stop_ns)
        .count();
    assert!(
        recorded >= 10,
        "{recorded} commands recorded in the stop window"
    );
    assert!(commands_zero_after(&rec, stop_ns));
}
