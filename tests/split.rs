//! Split-process operation end to end: the [`Emulator`] and [`control::run`] on two threads of
//! this process, over the transports that work on any Linux kernel (SLCAN over TCP and over a
//! pty, cannelloni over loopback UDP, the FT 300 over a pty), and their failure modes. The
//! command line's errors and signal handling are tested in the `hilbench-cli` crate
//! (`cli/tests/cli.rs`), which shares this file's helpers.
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
// The helpers are shared with the command-line tests, which use a different subset of them.
#![allow(dead_code, unused_imports)]

include!("common/split_helpers.rs");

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
    let emu = RunningEmulator::start(
        &loaded,
        slcan_tcp_any_port(),
        Some(serial::Target::Pty),
        None,
    );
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

#[test]
fn an_emulator_that_stops_mid_run_faults_the_controller_which_commands_zero() {
    let loaded = scenario();
    // cannelloni: a peer that stops is silence on the CAN side, not a hang-up.
    let (emu_spec, ctrl_spec) = cannelloni_specs();
    // About 1.5 s of the controller's 200 frames a second, then the emulator stops itself.
    let emu = RunningEmulator::start(&loaded, emu_spec, Some(serial::Target::Pty), Some(300));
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

/// The controller's link dies mid-run (the emulator behind SLCAN over TCP goes away, as a
/// killed process's socket does): the bus fault ends the run at once through the stop path,
/// with its summary, instead of running on to the end of its 30 s.
#[test]
fn a_dead_link_ends_control_at_once_through_the_stop_path() {
    let loaded = scenario();
    let emu = RunningEmulator::start(&loaded, slcan_tcp_any_port(), None, Some(300));
    let can = can_of(&emu.endpoints);
    let out = tmp("dead-link.mcap");
    let ctrl = run_controller(&loaded, can, None, &out, Some(30.0)).unwrap();
    emu.thread.join().expect("the emulator thread");
    assert!(
        ctrl.ended_by.starts_with("bus failure"),
        "ended by {}",
        ctrl.ended_by
    );
    assert_eq!(
        ctrl.fault.map(|f| f.cause),
        Some(FaultCause::BusFault),
        "{:?}",
        ctrl.fault
    );
    assert!(!ctrl.summary.passed);
    let fault_s = ctrl.fault.unwrap().at.as_secs_f64();
    let ran_s = ctrl.timing.clock.ticks as f64 * ctrl.timing.clock.period_ns as f64 * 1e-9;
    // The run ends one stop window after the fault, not at 30 s.
    assert!(
        ran_s < fault_s + 1.0,
        "ran {ran_s:.3} s with the fault at {fault_s:.3} s"
    );
    let rec = Recording::read(&out);
    assert!(
        rec.metadata.contains_key(TRAILER_METADATA),
        "the recording is finished"
    );
    let ends: Vec<_> = rec
        .events()
        .filter(|(_, e)| e["kind"] == "run_end")
        .map(|(_, e)| e["detail"].as_str().unwrap_or_default().to_string())
        .collect();
    assert_eq!(ends.len(), 1, "{ends:?}");
    assert!(ends[0].starts_with("bus failure"), "{ends:?}");
}

/// An FT 300 port where nothing answers: the error names that port and what was heard on it,
/// not the CAN bus (where the arm answered).
#[test]
fn a_silent_ft300_port_is_named_in_the_error_not_the_can_bus() {
    let loaded = scenario();
    let emu = RunningEmulator::start(&loaded, slcan_tcp_any_port(), None, None);
    let can = can_of(&emu.endpoints);
    // A pty pair whose other end nobody serves (the runtime only hosts the pair's handles).
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let (_master, slave) = rt.block_on(async { tokio_serial::SerialStream::pair().unwrap() });
    let port = tokio_serial::SerialPort::name(&slave).expect("the pty's path");
    let out = tmp("silent-ft300.mcap");
    let e = run_controller(&loaded, can, Some(port.clone()), &out, Some(6.0))
        .expect_err("a silent FT 300 cannot start");
    emu.finish();
    let text = e.to_string();
    assert!(matches!(e, SplitError::NoAnswer { .. }), "{e:?}");
    assert!(text.starts_with(&format!("--ft ft300:{port}: ")), "{text}");
    assert!(text.contains("heard 0 bytes"), "{text}");
    assert!(!text.contains("--can"), "the CAN bus is not blamed: {text}");
}

/// Two `control` sessions against one `emulate`: the second starts from the scenario's start
/// too (it used to start in contact, "time to contact 0.000 s").
#[test]
fn a_second_controller_session_starts_from_the_scenario_start() {
    let loaded = scenario();
    let emu = RunningEmulator::start(&loaded, slcan_tcp_any_port(), None, None);
    let can = can_of(&emu.endpoints);
    let first = run_controller(
        &loaded,
        can.clone(),
        None,
        &tmp("session-1.mcap"),
        Some(2.5),
    )
    .unwrap();
    // More than the session gap of silence between the two, as between two commands.
    std::thread::sleep(Duration::from_secs_f64(
        hilbench::session::emulate::SESSION_GAP_S + 0.5,
    ));
    let second = run_controller(&loaded, can, None, &tmp("session-2.mcap"), Some(2.5)).unwrap();
    let emu = emu.finish();
    let t1 = first
        .summary
        .time_to_contact_s
        .expect("first session touches");
    let t2 = second
        .summary
        .time_to_contact_s
        .expect("second session touches");
    assert!(
        t1 > 0.5 && t2 > 0.5,
        "both approach from the start: {t1} s, {t2} s"
    );
    assert!((t1 - t2).abs() < 0.1, "the same approach: {t1} s vs {t2} s");
    assert_eq!(emu.counters.sessions, 1, "{:?}", emu.counters);
    assert_eq!(emu.counters.rig_resets, 1);
}

#[test]
fn garbage_on_the_slcan_link_is_survived_counted_and_judged() {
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
    // Survived and counted, and counted is judged: the bad frames fail the run by name
    // (`max_frames_rejected`), and nothing else does.
    assert_fails_only_on(&ctrl, &["max_frames_rejected"]);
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

#[test]
fn garbage_on_the_ft300_line_is_survived_counted_and_judged() {
    let loaded = scenario();
    // Noise, then a frame-shaped run of bytes with a bad CRC.
    let mut junk = b"\x13\x37noise\xff\xff".to_vec();
    junk.extend_from_slice(&corrupt_ft300_frame());
    // After two seconds of the stream (1 600 bytes a second), every 40th chunk.
    let (dev_path, host_path, injected) = ft300_pty_relay(junk, 3200, 40);
    let emu = RunningEmulator::start(
        &loaded,
        slcan_tcp_any_port(),
        Some(serial::Target::Port {
            path: dev_path,
            baud: hilbench::session::split::FT300_BAUD,
        }),
        None,
    );
    let can = can_of(&emu.endpoints);
    let out = tmp("ft300-garbage.mcap");
    let ctrl = run_controller(&loaded, can, Some(host_path), &out, None).unwrap();
    let emu = emu.finish();
    let n = injected.load(Ordering::Relaxed);
    assert!(n >= 3, "the relay injected junk {n} times");
    // Survived and counted, and counted is judged: the bad frames fail the run by name
    // (`max_frames_rejected`), and nothing else does.
    assert_fails_only_on(&ctrl, &["max_frames_rejected"]);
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
fn a_truncated_cannelloni_packet_mid_run_is_dropped_counted_and_judged() {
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
    // Survived and counted, and counted is judged: the bad frames fail the run by name
    // (`max_frames_rejected`), and nothing else does.
    assert_fails_only_on(&ctrl, &["max_frames_rejected"]);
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
        let opts = emulate::Options {
            can: Some(spec.parse().unwrap()),
            ..emulate::Options::default()
        };
        let e = Emulator::open(&loaded, &opts).expect_err(spec);
        assert!(matches!(e, SplitError::Spec { .. }), "{spec}: {e:?}");
        assert!(e.to_string().starts_with("--can "), "{e}");
    }
    // A missing FT 300 port is named too.
    let opts = emulate::Options {
        can: Some(cannelloni_specs().0),
        ft300: Some(serial::Target::Port {
            path: MISSING.into(),
            baud: hilbench::session::split::FT300_BAUD,
        }),
        ..emulate::Options::default()
    };
    let e = Emulator::open(&loaded, &opts).expect_err("no such port");
    assert!(matches!(e, SplitError::Open { .. }), "{e:?}");
    assert!(e.to_string().contains(MISSING), "{e}");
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
        .run_until(
            hilbench::firmware_sim::util::time::SimTime::from_millis(1000),
            None,
        )
        .unwrap();
    assert!(bench.controller().last().command.linear_mps.norm() > 1e-3);
    stop.store(true, Ordering::Relaxed);
    let end = bench.end();
    bench.run_until(end, Some(&stop)).unwrap();
    let report = bench.finish("stop requested (signal)");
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

#[test]
fn the_emulator_injects_the_scenarios_faults_device_side() {
    // The same `[[faults]]` as in-process, carried out by the emulator: an emergency stop
    // 2 s in reaches the controller as the arm's own fault report.
    let mut text = scenario().text;
    text.push_str("\n[[faults]]\nkind = \"arm_estop\"\nat_s = 2.0\n");
    let loaded = Scenario::from_toml_str(&text, "split-faults.toml").unwrap();
    let emu = RunningEmulator::start(&loaded, slcan_tcp_any_port(), None, None);
    let can = can_of(&emu.endpoints);
    let out = tmp("slcan-tcp-faults.mcap");
    let ctrl = run_controller(&loaded, can, None, &out, Some(4.0)).unwrap();
    let emu = emu.finish();
    assert_eq!(
        ctrl.fault.map(|f| f.cause),
        Some(FaultCause::ArmFault),
        "{:?}",
        ctrl.errors
    );
    assert!(!ctrl.summary.passed, "a run with an unexpected fault fails");
    let started: Vec<_> = emu
        .faults
        .iter()
        .filter(|f| f.kind == "arm_estop" && f.phase == "start")
        .collect();
    assert_eq!(started.len(), 1, "{:?}", emu.faults);
    assert!((started[0].at_s - 2.0).abs() < 0.01, "{:?}", started[0]);
    assert!(emu.final_joint_speed_radps < 1e-3, "the faulted arm halted");
}

#[test]
fn the_emulator_refuses_a_fault_of_the_controllers_host() {
    let mut text = scenario().text;
    text.push_str("\n[[faults]]\nkind = \"host_stall\"\nat_s = 1.0\nduration_s = 0.1\n");
    let loaded = Scenario::from_toml_str(&text, "split-host-fault.toml").unwrap();
    let opts = emulate::Options {
        can: Some(slcan_tcp_any_port()),
        ..emulate::Options::default()
    };
    let e = Emulator::open(&loaded, &opts).expect_err("refused");
    let e = e.to_string();
    assert!(
        e.contains("faults[0].kind") && e.contains("controller's host"),
        "{e}"
    );
}
