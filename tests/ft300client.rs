//! The FT 300 host client against the real emulated sensor, in a byte loop over simulated
//! time with the serial line paced at about 19200 bit/s (2 bytes per 1 ms tick each way).

use core::time::Duration;

use firmware_sim::ft;
use firmware_sim::ft::ft300::Ft300;
use firmware_sim::ft::sensor;
use firmware_sim::util::rng::Rng;
use firmware_sim::util::spatial::Wrench;
use firmware_sim::util::time::SimTime;
use hilbench::control::clients::ft300;
use hilbench::control::clients::netcanoem::FtClientError;
use hilbench::control::clients::netcanoem::FtClientState;
use hilbench::control::clients::netcanoem::FtStartupStep;
use nalgebra::Vector3;
use proptest::prelude::*;

const TICK: Duration = Duration::from_millis(1);
/// Bytes per tick per direction: 19200 bit/s 8N1 is 1920 bytes/s.
const LINE_BYTES_PER_TICK: usize = 2;

fn wrench(f: [f64; 3], t: [f64; 3]) -> Wrench {
    Wrench {
        force_n: Vector3::from(f),
        torque_nm: Vector3::from(t),
    }
}

fn ideal_sensor() -> ft::ft300::Config {
    ft::ft300::Config {
        sensor: sensor::Config {
            sample_rate_hz: 100.0,
            ..sensor::Config::ideal()
        },
        ..ft::ft300::Config::default()
    }
}

/// What happens to one byte from the sensor on its way to the host.
type Corrupt = Box<dyn FnMut(SimTime, u8) -> Vec<u8>>;

struct Line {
    client: ft300::Client,
    sensor: Ft300,
    now: SimTime,
    /// Every byte the client sent.
    host_tx: Vec<u8>,
    /// When false the sensor's bytes are dropped.
    deliver: bool,
    /// When false the sensor is unplugged.
    sensor_present: bool,
    corrupt: Option<Corrupt>,
}

impl Line {
    fn new(client: &ft300::ClientConfig, sensor: &ft::ft300::Config, seed: u64) -> Self {
        Line {
            client: ft300::Client::new(client).unwrap(),
            sensor: Ft300::new(sensor, Rng::seed_from_u64(seed)).unwrap(),
            now: SimTime::ZERO,
            host_tx: Vec::new(),
            deliver: true,
            sensor_present: true,
            corrupt: None,
        }
    }

    fn step(&mut self) {
        let now = self.now;
        self.client.handle_tick(now);
        let mut buf = [0u8; LINE_BYTES_PER_TICK];
        let n = self.client.poll_tx(&mut buf);
        self.host_tx.extend_from_slice(&buf[..n]);
        if self.sensor_present {
            self.sensor.handle_rx(now, &buf[..n]);
        }
        self.sensor.handle_tick(now);
        let m = self.sensor.poll_tx(&mut buf);
        if self.deliver && self.sensor_present {
            let mut bytes = buf[..m].to_vec();
            if let Some(c) = self.corrupt.as_mut() {
                bytes = bytes.into_iter().flat_map(|b| c(now, b)).collect();
            }
            self.client.handle_rx(now, &bytes);
        }
        self.now = now + TICK;
    }

    fn run_ms(&mut self, ms: u64) {
        for _ in 0..ms {
            self.step();
        }
    }

    fn run_until(&mut self, limit_ms: u64, mut done: impl FnMut(&Self) -> bool) {
        for _ in 0..limit_ms {
            if done(self) {
                return;
            }
            self.step();
        }
        assert!(
            done(self),
            "condition not reached in {limit_ms} ms: {:?} {:?}",
            self.client.state(),
            self.client.counters()
        );
    }

    fn running(&self) -> bool {
        self.client.state() == FtClientState::Running
    }
}

fn hex(s: &str) -> Vec<u8> {
    s.split_whitespace()
        .map(|h| u8::from_str_radix(h, 16).unwrap())
        .collect()
}

fn assert_wrench_close(got: &Wrench, want: &Wrench, force_n: f64, torque_nm: f64) {
    let d = got.to_vector() - want.to_vector();
    for i in 0..6 {
        let bound = if i < 3 { force_n } else { torque_nm };
        assert!(
            d[i].abs() <= bound,
            "axis {i}: {} > {bound}: got {got:?} want {want:?}",
            d[i]
        );
    }
}

#[test]
fn full_session_sends_the_drivers_bytes_identifies_and_streams() {
    let mut sensor = ideal_sensor();
    sensor.sensor.bias_force_n = [1.5, -0.5, 2.0];
    sensor.sensor.bias_torque_nm = [0.02, 0.0, -0.01];
    let mut line = Line::new(&ft300::ClientConfig::default(), &sensor, 1);
    line.run_until(2000, |l| l.running());

    assert_eq!(line.client.firmware_version(), Some("FTS-3.0.2"));
    assert_eq!(line.client.serial_number(), Some("FTS-1234"));
    let mut expected = vec![0xFF; 50];
    for req in [
        "09 03 01 F4 00 01 C5 4C",
        "09 03 01 F4 00 03 44 8D",
        "09 03 01 FE 00 04 25 4D",
        "09 10 01 9A 00 01 02 02 00 CD CA",
    ] {
        expected.extend(hex(req));
    }
    assert_eq!(line.host_tx, expected, "the driver's exact request bytes");
    let c = line.client.counters();
    assert_eq!(c.tares, 1);
    assert_eq!(c.stream_frames, 20, "20 frames tared");
    assert_eq!(
        (
            c.timeouts,
            c.retries,
            c.bad_crc_frames,
            c.stream_garbage_bytes
        ),
        (0, 0, 0, 0)
    );
    assert_eq!(c.modbus_garbage_bytes, 0);
    assert_eq!(c.stream_detected_without_echo, 0);
    assert_wrench_close(
        &line.client.tare_bias(),
        &wrench([1.5, -0.5, 2.0], [0.02, 0.0, -0.01]),
        0.005,
        0.0005,
    );

    let load = wrench([1.0, -2.5, -12.34], [0.1, -0.05, 0.002]);
    line.sensor.set_load(&load);
    line.run_ms(30);
    let m = *line.client.latest().unwrap();
    // Quantisation of 0.01 N / 0.001 N m on the reading and on the tare.
    assert_wrench_close(&m.wrench_tool, &load, 0.0101, 0.00101);
    assert_eq!(m.status_word, 0);
    let first_seq = m.seq;
    line.run_ms(1000);
    let m = *line.client.latest().unwrap();
    assert_eq!(m.seq - first_seq, 100, "100 Hz");
    assert!(line.client.age(line.now).unwrap() <= Duration::from_millis(11));
    assert!(!line.client.lost());
}

#[test]
fn sensor_streaming_at_boot_is_jammed_before_the_probe() {
    let sensor = ft::ft300::Config {
        stream_at_boot: true,
        ..ideal_sensor()
    };
    let mut line = Line::new(&ft300::ClientConfig::default(), &sensor, 2);
    line.run_until(2000, |l| l.running());
    assert_eq!(line.sensor.status().jams, 1);
    let c = line.client.counters();
    assert!(
        c.drained_bytes > 0,
        "stream tail drained while waiting: {c:?}"
    );
    assert_eq!(c.modbus_garbage_bytes, 0, "silence came before the probe");
    assert_eq!(line.client.firmware_version(), Some("FTS-3.0.2"));
}

#[test]
fn stall_is_detected_after_160_ms_without_a_valid_frame() {
    let mut line = Line::new(&ft300::ClientConfig::default(), &ideal_sensor(), 3);
    line.run_until(2000, |l| l.running());
    line.run_ms(50);
    // Stop just after a frame arrived.
    line.run_until(20, |l| l.client.age(l.now) == Some(TICK));
    let last = line.client.latest().unwrap().rx_time;
    line.deliver = false;
    // Ticks up to last + 159 ms: not lost yet.
    while line.now < last + Duration::from_millis(160) {
        line.step();
    }
    assert!(!line.client.lost());
    line.step(); // the tick at last + 160 ms
    assert!(line.client.lost());
    assert_eq!(
        line.client.error(),
        Some(&FtClientError::StreamLost { limit_ms: 160 })
    );
    assert_eq!(line.client.counters().losses, 1);
    line.run_ms(100);
    assert_eq!(line.client.counters().losses, 1, "counted once per loss");
    // Frames come back: the flag drops.
    line.deliver = true;
    line.run_until(40, |l| !l.client.lost());
    assert_eq!(line.client.error(), None);
    assert_eq!(line.client.state(), FtClientState::Running);
}

#[test]
fn corrupt_stream_frames_are_counted_and_do_not_stop_the_stream() {
    let mut line = Line::new(&ft300::ClientConfig::default(), &ideal_sensor(), 4);
    line.run_until(2000, |l| l.running());
    let before = line.client.counters();
    let mut k = 0u64;
    line.corrupt = Some(Box::new(move |_, b| {
        k += 1;
        // Flip one bit in every 40th byte: every 2.5th frame is hit.
        if k % 40 == 7 { vec![b ^ 0x10] } else { vec![b] }
    }));
    line.run_ms(1000);
    let c = line.client.counters();
    let bad = c.bad_crc_frames - before.bad_crc_frames;
    let good = c.stream_frames - before.stream_frames;
    assert!(bad >= 30, "{c:?}");
    assert!(good >= 55, "{c:?}");
    assert!(!line.client.lost());
    assert_eq!(line.client.state(), FtClientState::Running);
}

#[test]
fn begin_stop_jams_and_the_sensor_returns_to_modbus() {
    let mut line = Line::new(&ft300::ClientConfig::default(), &ideal_sensor(), 5);
    line.run_until(2000, |l| l.running());
    assert_eq!(line.sensor.mode(), ft::ft300::Mode::Stream);
    line.client.begin_stop();
    assert_eq!(line.client.state(), FtClientState::Stopped);
    assert_eq!(line.client.tx_pending(), 50);
    line.run_until(100, |l| l.client.tx_pending() == 0);
    assert_eq!(line.sensor.mode(), ft::ft300::Mode::Modbus);
    assert_eq!(line.sensor.status().jams, 1);
    assert!(line.host_tx.ends_with(&[0xFF; 50]));
    // Silent afterwards, and Modbus answers again.
    line.run_ms(100);
    assert_eq!(line.sensor.tx_pending(), 0);
    line.sensor
        .handle_rx(line.now, &ft::ft300::fc03_request(9, 500, 1));
    let mut reply = [0u8; 16];
    let n = line.sensor.poll_tx(&mut reply);
    let mut regs = [0u16; 1];
    assert_eq!(
        ft::ft300::decode_fc03_response(9, &reply[..n], &mut regs),
        Ok(1)
    );
    // A restart brings the session back.
    line.client.restart();
    line.run_until(2000, |l| l.running());
}

#[test]
fn a_device_that_is_not_an_ft300_is_rejected_at_the_probe() {
    let sensor = ft::ft300::Config {
        firmware_prefix: "GTS".into(),
        ..ideal_sensor()
    };
    let mut line = Line::new(&ft300::ClientConfig::default(), &sensor, 6);
    line.run_ms(500);
    assert_eq!(line.client.state(), FtClientState::Failed);
    assert_eq!(
        line.client.error(),
        Some(&FtClientError::NotFt300 {
            register_500: 0x4754
        })
    );
}

#[test]
fn a_silent_port_fails_at_the_probe_after_its_retries() {
    let mut line = Line::new(&ft300::ClientConfig::default(), &ideal_sensor(), 7);
    line.sensor_present = false;
    line.run_ms(100 + 4 * 400 + 50);
    assert_eq!(line.client.state(), FtClientState::Failed);
    let e = line.client.error().unwrap().clone();
    assert_eq!(
        e,
        FtClientError::StartupTimeout {
            step: FtStartupStep::Probe,
            attempts: 4
        }
    );
    assert!(e.to_string().contains("register 500"), "{e}");
    let c = line.client.counters();
    assert_eq!((c.timeouts, c.retries), (4, 3));
}

#[test]
fn a_line_that_never_falls_silent_fails_the_stop_stream_step() {
    let mut line = Line::new(&ft300::ClientConfig::default(), &ideal_sensor(), 8);
    line.sensor_present = false; // the host hears only noise
    for _ in 0..5000 {
        let now = line.now;
        line.client.handle_tick(now);
        let mut buf = [0u8; 64];
        line.client.poll_tx(&mut buf);
        line.client.handle_rx(now, &[0x55]);
        line.now = now + TICK;
    }
    assert_eq!(
        line.client.error(),
        Some(&FtClientError::StartupTimeout {
            step: FtStartupStep::StopStream,
            attempts: 4
        })
    );
    assert_eq!(line.client.counters().jams, 4);
}

#[test]
fn a_lost_echo_is_recovered_by_stream_detection() {
    let mut line = Line::new(&ft300::ClientConfig::default(), &ideal_sensor(), 9);
    line.run_until(2000, |l| {
        l.client.state() == FtClientState::Starting(FtStartupStep::StartStream)
    });
    // Drop the 8 echo bytes.
    let mut dropped = 0;
    line.corrupt = Some(Box::new(move |_, b| {
        if dropped < 8 {
            dropped += 1;
            vec![]
        } else {
            vec![b]
        }
    }));
    line.run_until(500, |l| l.running());
    let c = line.client.counters();
    assert_eq!(c.stream_detected_without_echo, 1);
    assert_eq!(c.timeouts, 0);
}

#[test]
fn modbus_noise_before_a_reply_is_skipped() {
    let mut line = Line::new(&ft300::ClientConfig::default(), &ideal_sensor(), 10);
    line.run_until(2000, |l| {
        l.client.state() == FtClientState::Starting(FtStartupStep::Probe)
    });
    let mut once = true;
    line.corrupt = Some(Box::new(move |_, b| {
        if once {
            once = false;
            vec![0x09, 0x03, 0x00, 0x42, b]
        } else {
            vec![b]
        }
    }));
    line.run_until(2000, |l| l.running());
    assert!(line.client.counters().modbus_garbage_bytes >= 3);
    assert_eq!(line.client.firmware_version(), Some("FTS-3.0.2"));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn any_injected_corruption_never_panics(
        events in proptest::collection::vec((0u64..3000, 0u8..4, any::<u8>()), 0..60),
        stream_at_boot in any::<bool>(),
    ) {
        let sensor = ft::ft300::Config { stream_at_boot, ..ft::ft300::Config::default() };
        let mut line = Line::new(&ft300::ClientConfig::default(), &sensor, 11);
        let mut events = events;
        events.sort_by_key(|e| e.0);
        let mut idx = 0usize;
        line.corrupt = Some(Box::new(move |now, b| {
            let ms = now.as_nanos() / 1_000_000;
            if idx < events.len() && events[idx].0 <= ms {
                let (_, kind, x) = events[idx];
                idx += 1;
                match kind {
                    0 => vec![b ^ x.max(1)],
                    1 => vec![],
                    2 => vec![b, x],
                    _ => vec![x, x, b],
                }
            } else {
                vec![b]
            }
        }));
        for _ in 0..3500 {
            line.step();
            if let Some(m) = line.client.latest() {
                prop_assert!(m.wrench_tool.is_finite() && m.raw.is_finite());
            }
        }
        // Corruption ended at 3 s: the session must be up (or have failed cleanly).
        match line.client.state() {
            FtClientState::Running => prop_assert!(!line.client.lost()),
            FtClientState::Failed => prop_assert!(line.client.error().is_some()),
            other => prop_assert!(false, "stuck in {:?}", other),
        }
    }

    #[test]
    fn arbitrary_bytes_in_any_state_never_panic(
        chunks in proptest::collection::vec(
            (proptest::collection::vec(any::<u8>(), 0..40), 0u64..50), 0..60),
    ) {
        let mut c = ft300::Client::new(&ft300::ClientConfig { silence_ms: 10, ..Default::default() }).unwrap();
        let mut now = SimTime::ZERO;
        let mut out = [0u8; 300];
        for (bytes, dt_ms) in &chunks {
            now = now + Duration::from_millis(*dt_ms);
            c.handle_tick(now);
            c.handle_rx(now, bytes);
            prop_assert!(c.poll_tx(&mut out) <= 256);
        }
        prop_assert_eq!(c.counters().rx_bytes, chunks.iter().map(|c| c.0.len() as u64).sum::<u64>());
    }
}
