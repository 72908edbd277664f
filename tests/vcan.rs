//! SocketCAN on a real kernel interface (`vcan0`). These tests need a kernel with CAN, which
//! this project's build machines do not have; they are ignored unless the test binary was
//! built with `HILBENCH_VCAN=1`, and then expect `vcan0` to exist and be up. Run them in the
//! QEMU VM of `hil/vcan-vm`:
//!
//! ```text
//! HILBENCH_VCAN=1 cargo test --target x86_64-unknown-linux-musl --test vcan --no-run
//! hil/vcan-vm/vm-run target/x86_64-unknown-linux-musl/debug/deps/vcan-<hash>
//! ```
//!
//! Without `HILBENCH_VCAN=1` the one test that runs checks that opening fails cleanly.

use std::time::{Duration, Instant};

use hilbench::BusError;
use hilbench::BusSpec;
use hilbench::CanBus;
use hilbench::Received;
use hilbench::can::bridge::CanBusState;
use hilbench::can::bridge::TransportError;
use hilbench::can::socketcan;
use hilbench::can::spec::BusOptions;
use hilbench::can::spec::RealBus;
use hilbench::firmware_sim::util::frame::CanFrame;
use hilbench::open_bus;
use hilbench::runtime::clock::monotonic_ns;

const IFACE: &str = "vcan0";

fn frame(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::standard(id, data).unwrap()
}

fn next<B: CanBus>(bus: &mut B) -> Result<Option<Received>, BusError> {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(2) {
        if let Some(r) = bus.receive()? {
            return Ok(Some(r));
        }
        std::thread::yield_now();
    }
    Ok(None)
}

fn open(config: &socketcan::Config, origin: u64) -> socketcan::Bus {
    socketcan::Bus::open(IFACE, config, origin).expect("vcan0 must exist and be up")
}

#[test]
#[cfg_attr(hilbench_vcan, ignore = "this build has a CAN kernel to test against")]
fn opening_without_can_support_is_a_clear_error() {
    let spec: BusSpec = format!("socketcan:{IFACE}").parse().unwrap();
    match open_bus(&spec, &BusOptions::default(), 0) {
        Err(e @ TransportError::SocketCan { .. }) => {
            let msg = e.to_string();
            println!("{msg}");
            assert!(msg.contains(IFACE), "{msg}");
            assert!(msg.contains("hil/vcan-vm"), "{msg}");
            assert!(!msg.contains('\n'), "{msg}");
        }
        Err(other) => panic!("unexpected error: {other}"),
        Ok(_) => {
            // A kernel with vcan0: nothing to check here (the tests below cover it when built
            // with HILBENCH_VCAN=1).
        }
    }
}

#[test]
#[cfg_attr(
    not(hilbench_vcan),
    ignore = "needs vcan0: build with HILBENCH_VCAN=1, run in hil/vcan-vm"
)]
fn frames_cross_vcan_with_kernel_timestamps() {
    let origin = monotonic_ns();
    let mut a = open(&socketcan::Config::default(), origin);
    let mut b = open(&socketcan::Config::default(), origin);
    for i in 0..16u8 {
        let f = frame(0x100 + u16::from(i), &[i, 1, 2, 3, 4, 5, 6, 7]);
        let before = monotonic_ns() - origin;
        a.transmit(&f).unwrap();
        let r = next(&mut b).unwrap().expect("b receives a's frame");
        let after = monotonic_ns() - origin;
        assert_eq!(r.frame, f);
        // The kernel stamp lies between the send and the read (on the monotonic base).
        assert!(
            r.timestamp.as_nanos() + 1_000_000 >= before,
            "{r:?} before {before}"
        );
        assert!(r.timestamp.as_nanos() <= after, "{r:?} after {after}");
    }
    // Own frames are not received back by default.
    assert_eq!(a.receive().unwrap(), None);
    assert_eq!(a.status().counters.frames_sent, 16);
    assert_eq!(b.status().counters.frames_received, 16);
}

#[test]
#[cfg_attr(
    not(hilbench_vcan),
    ignore = "needs vcan0: build with HILBENCH_VCAN=1, run in hil/vcan-vm"
)]
fn the_kernel_filters_to_the_protocol_ids() {
    let origin = monotonic_ns();
    let mut a = open(&socketcan::Config::default(), origin);
    let mut b = open(&socketcan::Config::default(), origin);
    for id in [0x0FFu16, 0x300, 0x7FF, 0x210, 0x18F, 0x205, 0x100] {
        a.transmit(&frame(id, &[id as u8])).unwrap();
    }
    let mut got = Vec::new();
    while let Some(r) = next(&mut b).unwrap() {
        got.push(r.frame.standard_id().unwrap());
        if got.len() == 3 {
            break;
        }
    }
    std::thread::sleep(Duration::from_millis(20));
    while let Some(r) = b.receive().unwrap() {
        got.push(r.frame.standard_id().unwrap());
    }
    assert_eq!(got, vec![0x18F, 0x205, 0x100]);
    // accept_all sees everything.
    let mut c = open(
        &socketcan::Config {
            accept_all: true,
            ..socketcan::Config::default()
        },
        origin,
    );
    a.transmit(&frame(0x300, &[])).unwrap();
    assert_eq!(
        next(&mut c).unwrap().map(|r| r.frame),
        Some(frame(0x300, &[]))
    );
}

#[test]
#[cfg_attr(
    not(hilbench_vcan),
    ignore = "needs vcan0: build with HILBENCH_VCAN=1, run in hil/vcan-vm"
)]
fn bus_off_error_frames_surface_as_bus_off_until_restart() {
    use ::socketcan::{CanErrorFrame, Socket};
    let origin = monotonic_ns();
    let mut bus = open(&socketcan::Config::default(), origin);
    // vcan echoes whatever is written, error frames included; a raw socket plays the
    // controller reporting its state.
    let raw = ::socketcan::CanSocket::open(IFACE).unwrap();
    let passive = CanErrorFrame::new_error(0x04 | 0x200, &[0, 0x20, 0, 0, 0, 0, 130, 0]).unwrap();
    raw.write_frame(&passive).unwrap();
    assert_eq!(next(&mut bus).unwrap(), None);
    assert_eq!(bus.status().bus_state, CanBusState::ErrorPassive);
    assert_eq!(bus.error_counters(), Some((130, 0)));

    raw.write_frame(&CanErrorFrame::new_error(0x40, &[]).unwrap())
        .unwrap();
    let start = Instant::now();
    let mut saw_bus_off = false;
    while start.elapsed() < Duration::from_secs(2) {
        match bus.receive() {
            Err(BusError::BusOff) => {
                saw_bus_off = true;
                break;
            }
            Ok(_) => std::thread::yield_now(),
            Err(e) => panic!("{e}"),
        }
    }
    assert!(saw_bus_off);
    assert!(matches!(
        bus.transmit(&frame(0x101, &[])),
        Err(BusError::BusOff)
    ));
    assert_eq!(bus.status().bus_state, CanBusState::BusOff);

    raw.write_frame(&CanErrorFrame::new_error(0x100, &[]).unwrap())
        .unwrap();
    let start = Instant::now();
    while bus.receive().is_err() && start.elapsed() < Duration::from_secs(2) {
        std::thread::yield_now();
    }
    assert_eq!(bus.receive().unwrap(), None);
    assert_eq!(bus.status().bus_state, CanBusState::ErrorActive);
    assert_eq!(bus.status().counters.error_frames, 3);
    bus.transmit(&frame(0x101, &[])).unwrap();
}

#[test]
#[cfg_attr(
    not(hilbench_vcan),
    ignore = "needs vcan0: build with HILBENCH_VCAN=1, run in hil/vcan-vm"
)]
fn open_bus_gives_a_socketcan_backend() {
    let spec: BusSpec = format!("socketcan:{IFACE}").parse().unwrap();
    let bus = open_bus(&spec, &BusOptions::default(), monotonic_ns()).unwrap();
    assert!(matches!(bus, RealBus::SocketCan(_)));
    let e =
        socketcan::Bus::open("nosuchcan9", &socketcan::Config::default(), 0).expect_err("no iface");
    let msg = e.to_string();
    assert!(
        msg.contains("nosuchcan9") && msg.contains("ip link add"),
        "{msg}"
    );
}

/// The bench's built-in `bottle`, with an executor that logs overruns instead of halting:
/// the VM's software-emulated CPU stalls far more than real hardware.
fn bottle_in_vm() -> hilbench::LoadedScenario {
    let mut text = hilbench::Scenario::resolve("bottle").unwrap().text;
    text.push_str("\n[executor]\noverrun = \"log_only\"\n");
    hilbench::Scenario::from_toml_str(&text, "bottle-vm").unwrap()
}

#[test]
#[cfg_attr(
    not(hilbench_vcan),
    ignore = "needs vcan0: build with HILBENCH_VCAN=1, run in hil/vcan-vm"
)]
fn bus_off_in_a_closed_loop_is_a_bus_fault_and_the_arm_stops() {
    use ::socketcan::{CanErrorFrame, Socket};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    let loaded = bottle_in_vm();
    let spec: BusSpec = format!("socketcan:{IFACE}").parse().unwrap();
    let stop_emu = Arc::new(AtomicBool::new(false));
    let emu_loaded = loaded.clone();
    let emu_spec = spec.clone();
    let emu_stop = Arc::clone(&stop_emu);
    let emu = std::thread::spawn(move || {
        let opts = hilbench::session::emulate::Options {
            can: Some(emu_spec),
            ..Default::default()
        };
        let e = hilbench::Emulator::open(&emu_loaded, &opts).unwrap();
        e.run(Some(&emu_stop), |_, _| {}).unwrap()
    });
    // Bus-off reported 3 s into the run: the tool is in contact by then.
    let injector = std::thread::spawn(|| {
        std::thread::sleep(Duration::from_secs(3));
        let raw = ::socketcan::CanSocket::open(IFACE).unwrap();
        raw.write_frame(&CanErrorFrame::new_error(0x40, &[]).unwrap())
            .unwrap();
    });
    let dir = std::env::temp_dir().join(format!("hilbench-vcan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("busoff.mcap");
    let report = hilbench::session::control::run(
        &loaded,
        &hilbench::session::control::Options {
            can: Some(spec),
            run: hilbench::RunOptions {
                out: Some(out.clone()),
                duration_s: Some(5.0),
                realtime: Some((
                    hilbench::RtSetup::new(),
                    hilbench::RealClockConfig::default(),
                )),
                ..Default::default()
            },
            ..Default::default()
        },
    )
    .unwrap();
    injector.join().unwrap();
    // Give the arm's watchdog time to act on the silence, then stop the emulator.
    std::thread::sleep(Duration::from_millis(500));
    stop_emu.store(true, Ordering::Relaxed);
    let emu = emu.join().unwrap();
    println!(
        "control ended by {}; emulator: {:?}",
        report.ended_by, emu.counters
    );
    assert!(!report.summary.passed, "a bus-off run must not pass");
    assert_eq!(report.summary.counts.faults, 1);
    assert!(report.ended_by.contains("bus"), "{}", report.ended_by);
    assert!(
        emu.final_joint_speed_radps < 1e-3,
        "the arm must stop once commands stop: {} rad/s",
        emu.final_joint_speed_radps
    );
    assert!(std::fs::metadata(&out).unwrap().len() > 1000);
}
