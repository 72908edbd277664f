// Helpers shared by the split-process tests (`tests/split.rs`) and the command-line tests
// (`cli/tests/cli.rs`), included into each with `include!`: scenarios that survive a loaded
// machine, free ports, a running emulator on its own thread, a controller run and what its
// recording holds.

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
use hilbench::BusSpec;
use hilbench::Emulator;
use hilbench::FaultCause;
use hilbench::LoadedScenario;
use hilbench::RealClockConfig;
use hilbench::RtSetup;
use hilbench::RunOptions;
use hilbench::RunReport;
use hilbench::Scenario;
use hilbench::can::serial;
use hilbench::can::spec::BusOptions;
use hilbench::record::TRAILER_METADATA;
use hilbench::session::control;
use hilbench::session::emulate;
use hilbench::session::split::SplitError;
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
    // Late ticks are this machine's load, not the loop's: counted, and allowed explicitly.
    assert!(text.contains("\n[acceptance]"), "bottle.toml has an [acceptance] table");
    let text_ = text.replacen(
        "\n[acceptance]",
        "\n[acceptance]\nmax_overruns = 1000000  # allowed: the test machine is shared and loaded\n",
        1,
    );
    text = text_;
    // bottle.toml has a [supervisor] table (its frozen-sensor check): the timeouts join it.
    assert!(text.contains("\n[supervisor]"), "bottle.toml has a [supervisor] table");
    text = text.replacen(
        "\n[supervisor]",
        "\n[supervisor]\nft_timeout_s = 0.5\narm_timeout_s = 0.5\n",
        1,
    );
    text.push_str(
        "\n[executor]\noverrun = \"log_only\"\n\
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
fn can_of(endpoints: &[emulate::Endpoint]) -> BusSpec {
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
fn ft300_of(endpoints: &[emulate::Endpoint]) -> String {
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
    endpoints: Vec<emulate::Endpoint>,
    stop: Arc<AtomicBool>,
    /// The emulator's receive counter as of its last progress report (about once a second).
    frames_received: Arc<AtomicU64>,
    thread: JoinHandle<emulate::Report>,
}

impl RunningEmulator {
    /// Opens the emulator on its thread and waits for its endpoints. With `stop_after`, the
    /// emulator stops itself at the first progress report after it received that many
    /// frames from the controller.
    fn start(
        loaded: &LoadedScenario,
        can: BusSpec,
        ft300: Option<serial::Target>,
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
            let opts = emulate::Options {
                can: Some(can),
                ft300,
                bus,
                setup: RtSetup::new(),
                clock: RealClockConfig::default(),
                ..emulate::Options::default()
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

    fn finish(self) -> emulate::Report {
        // The controller is done: give the transport time to deliver what is still in flight
        // (under a loaded machine an I/O thread can lag by milliseconds) before stopping.
        std::thread::sleep(Duration::from_millis(300));
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().expect("the emulator thread")
    }

    /// Like [`RunningEmulator::finish`], but first waits (at most 3 s) until the emulator's
    /// once-a-second progress report shows `sent` frames received: on a loaded machine the
    /// emulator can lag the controller's last frames by more than the fixed 300 ms.
    fn finish_after(self, sent: u64) -> emulate::Report {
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
    control::run(
        loaded,
        &control::Options {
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
                skip_gain_check: false,
                invariants: false,
                no_task_wall_timing: false,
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

/// The run failed, and only on the criteria `names` (at least one of them).
fn assert_fails_only_on(ctrl: &RunReport, names: &[&str]) {
    let failed: Vec<_> = ctrl
        .summary
        .criteria
        .iter()
        .filter(|c| !c.pass)
        .map(|c| c.name)
        .collect();
    assert!(!ctrl.summary.passed, "{}", criteria(ctrl));
    assert!(
        !failed.is_empty() && failed.iter().all(|f| names.contains(f)),
        "failed {failed:?}, expected only {names:?}: {}",
        criteria(ctrl)
    );
}

/// The checks every clean closed loop must pass: the verdict, the arm at rest, a complete
/// recording, and the two sides' frame counters agreeing.
fn assert_clean_run(ctrl: &RunReport, emu: &emulate::Report, out: &Path, bus: &BusSpec) {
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

/// A corrupt FT 300 stream frame: the right header, a CRC that does not match.
fn corrupt_ft300_frame() -> [u8; FT300_FRAME_LEN] {
    let mut f = [0u8; FT300_FRAME_LEN];
    f[..2].copy_from_slice(&FT300_HEADER);
    for seed in 0u8.. {
        for (i, b) in f[2..14].iter_mut().enumerate() {
            *b = seed.wrapping_add(i as u8).wrapping_mul(37);
        }
        let crc = hilbench::firmware_sim::util::crc::modbus(&f[..14]).to_le_bytes();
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

const MISSING: &str = "/dev/hilbench-missing";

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
