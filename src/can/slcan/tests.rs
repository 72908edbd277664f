//! Tests of the SLCAN codec, line reader, adapter and client, with byte literals from the protocol's public descriptions.

use super::*;
use core::time::Duration;
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::frame::ExtendedId;
use firmware_sim::util::frame::StandardId;
use firmware_sim::util::time::SimTime;
use proptest::prelude::*;

fn std(id: u16, data: &[u8]) -> CanFrame {
    CanFrame::standard(id, data).unwrap()
}

fn encode(f: &CanFrame, ts: Option<u16>) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = encode_frame(f, ts, &mut buf).unwrap();
    buf[..n].to_vec()
}

fn adapter() -> Adapter {
    Adapter::new(&AdapterConfig::default()).unwrap()
}

fn replies(a: &mut Adapter) -> Vec<u8> {
    let mut buf = [0u8; 512];
    let n = a.poll_reply(&mut buf);
    buf[..n].to_vec()
}

fn ms(m: u64) -> SimTime {
    SimTime::from_millis(m)
}

#[test]
fn encodes_the_kernel_examples() {
    assert_eq!(encode(&std(0x123, &[]), None), b"t1230\r");
    assert_eq!(
        encode(&std(0x456, &[0x11, 0x22, 0x33]), None),
        b"t4563112233\r"
    );
    let ext = CanFrame::extended(0x12AB_CDEF, &[0xAA, 0x55]).unwrap();
    assert_eq!(encode(&ext, None), b"T12ABCDEF2AA55\r");
    let rtr = CanFrame::new_remote(StandardId::new(0x123).unwrap(), 0).unwrap();
    assert_eq!(encode(&rtr, None), b"r1230\r");
    let ertr = CanFrame::new_remote(ExtendedId::new(0x1F).unwrap(), 8).unwrap();
    assert_eq!(encode(&ertr, None), b"R0000001F8\r");
}

#[test]
fn decodes_the_kernel_examples() {
    let f = decode_frame(b"t1230").unwrap().frame;
    assert_eq!(
        (f.standard_id(), f.dlc(), f.is_remote()),
        (Some(0x123), 0, false)
    );
    let f = decode_frame(b"t4563112233\r").unwrap().frame;
    assert_eq!(f, std(0x456, &[0x11, 0x22, 0x33]));
    let f = decode_frame(b"T12ABCDEF2AA55").unwrap().frame;
    assert_eq!(f, CanFrame::extended(0x12AB_CDEF, &[0xAA, 0x55]).unwrap());
    let f = decode_frame(b"r1230").unwrap().frame;
    assert!(f.is_remote() && f.dlc() == 0 && f.standard_id() == Some(0x123));
    let f = decode_frame(b"R123456783").unwrap().frame;
    assert!(f.is_remote() && f.is_extended() && f.dlc() == 3 && f.data().is_empty());
}

#[test]
fn timestamp_is_four_upper_hex_digits_and_wraps_at_60000_ms() {
    let f = std(0x7FF, &[0xAB]);
    assert_eq!(encode(&f, Some(0)), b"t7FF1AB0000\r");
    assert_eq!(encode(&f, Some(59_999)), b"t7FF1ABEA5F\r");
    assert_eq!(encode(&f, Some(60_000)), b"t7FF1AB0000\r");
    assert_eq!(timestamp_ms(Duration::from_millis(59_999)), 0xEA5F);
    assert_eq!(timestamp_ms(Duration::from_millis(60_000)), 0);
    assert_eq!(timestamp_ms(Duration::from_micros(120_001_999)), 1);
    let d = decode_frame(b"t7FF1ABEA5F").unwrap();
    assert_eq!((d.frame, d.timestamp_ms), (f, Some(0xEA5F)));
    let d = decode_frame(b"r12380001").unwrap();
    assert_eq!(d.timestamp_ms, Some(1));
}

#[test]
fn decode_tolerates_lowercase_hex() {
    let d = decode_frame(b"T12abcdef2aa55ea5f").unwrap();
    assert_eq!(
        d.frame,
        CanFrame::extended(0x12AB_CDEF, &[0xAA, 0x55]).unwrap()
    );
    assert_eq!(d.timestamp_ms, Some(0xEA5F));
}

#[test]
fn decode_errors_say_what_is_wrong() {
    use Error::*;
    let cases: &[(&[u8], Error)] = &[
        (b"", Empty),
        (b"\r", Empty),
        (b"x1230", NotAFrame { letter: b'x' }),
        (b"z", NotAFrame { letter: b'z' }),
        (
            b"t12",
            Truncated {
                field: "identifier",
                needed: 4,
                got: 3,
            },
        ),
        (
            b"T1234",
            Truncated {
                field: "identifier",
                needed: 9,
                got: 5,
            },
        ),
        (
            b"t123",
            Truncated {
                field: "DLC",
                needed: 5,
                got: 4,
            },
        ),
        (
            b"t1G30",
            InvalidHex {
                field: "identifier",
                position: 2,
                byte: b'G',
            },
        ),
        (
            b"t8000",
            IdOutOfRange {
                id: 0x800,
                max: 0x7FF,
            },
        ),
        (
            b"T200000000",
            IdOutOfRange {
                id: 0x2000_0000,
                max: 0x1FFF_FFFF,
            },
        ),
        (b"t1239", BadDlc { byte: b'9' }),
        (b"t123A", BadDlc { byte: b'A' }),
        (
            b"t1232AA",
            Truncated {
                field: "data",
                needed: 9,
                got: 7,
            },
        ),
        (
            b"t1232AAXB",
            InvalidHex {
                field: "data",
                position: 7,
                byte: b'X',
            },
        ),
        (
            b"t1231AABB",
            TrailingBytes {
                position: 7,
                count: 2,
            },
        ),
        (
            b"t1231AA12345",
            TrailingBytes {
                position: 7,
                count: 5,
            },
        ),
        (
            b"t1231AA12G4",
            InvalidHex {
                field: "timestamp",
                position: 9,
                byte: b'G',
            },
        ),
        (
            b"t1230\r\r",
            TrailingBytes {
                position: 5,
                count: 1,
            },
        ),
    ];
    for (line, want) in cases {
        assert_eq!(
            decode_frame(line),
            Err(*want),
            "line {:?}",
            String::from_utf8_lossy(line)
        );
    }
    let msg = decode_frame(b"t1239").unwrap_err().to_string();
    assert!(msg.contains("0-8"), "{msg}");
}

#[test]
fn encode_refuses_a_short_buffer() {
    let mut buf = [0u8; 5];
    assert_eq!(
        encode_frame(&std(0x123, &[1]), None, &mut buf),
        Err(Error::BufferTooSmall { needed: 8, got: 5 })
    );
    let max = CanFrame::extended(0x1FFF_FFFF, &[0xFF; 8]).unwrap();
    assert_eq!(encoded_len(&max, true), MAX_FRAME_LEN);
}

#[test]
fn line_reader_splits_on_cr_and_bel() {
    let mut r = LineReader::new();
    let mut got = Vec::new();
    for &b in b"z\r\x07t1230\r\n\rV1013\r" {
        if let Some(end) = r.push(b) {
            got.push((end, r.line().to_vec()));
        }
    }
    assert_eq!(
        got,
        vec![
            (LineEnd::Cr, b"z".to_vec()),
            (LineEnd::Bel, vec![]),
            (LineEnd::Cr, b"t1230".to_vec()),
            (LineEnd::Cr, vec![]),
            (LineEnd::Cr, b"V1013".to_vec()),
        ]
    );
    assert_eq!(r.lines(), 5);
    assert_eq!(r.garbage_bytes(), 1, "the LF");
    assert_eq!(r.line(), b"V1013");
    r.push(b'x');
    assert_eq!(r.line(), b"");
    assert_eq!(r.pending(), 1);
}

#[test]
fn line_reader_knows_when_a_line_is_unfinished() {
    let mut r = LineReader::new();
    assert!(!r.in_line());
    // LF and NUL between lines start none.
    for &b in b"\n\0" {
        r.push(b);
    }
    assert!(!r.in_line());
    r.push(b't');
    assert!(r.in_line());
    r.push(b'\r');
    assert!(!r.in_line(), "a terminated line is finished");
    // An overlong line being discarded is still unfinished until its terminator.
    for _ in 0..LINE_CAPACITY + 1 {
        r.push(b'A');
    }
    assert_eq!(r.pending(), 0);
    assert!(r.in_line());
    r.push(b'\x07');
    assert!(!r.in_line());
    let mut a = adapter();
    a.handle_bytes(SimTime::ZERO, b"O\rt12");
    assert!(a.line_in_progress());
    a.handle_bytes(SimTime::ZERO, b"30\r");
    assert!(!a.line_in_progress());
}

#[test]
fn line_reader_discards_and_counts_overlong_lines() {
    let mut r = LineReader::new();
    let long = [b'A'; LINE_CAPACITY + 10];
    let mut ends = Vec::new();
    for &b in long.iter().chain(b"\rt1230\r") {
        if let Some(e) = r.push(b) {
            ends.push((e, r.line().to_vec()));
        }
    }
    assert_eq!(
        ends,
        vec![
            (LineEnd::Overlong, vec![]),
            (LineEnd::Cr, b"t1230".to_vec())
        ]
    );
    assert_eq!(r.overlong_lines(), 1);
    assert_eq!(r.garbage_bytes(), LINE_CAPACITY as u64 + 11);
    // Exactly the capacity is still a line.
    let mut r = LineReader::new();
    let fit = [b'B'; LINE_CAPACITY];
    let mut last = None;
    for &b in fit.iter().chain(b"\r") {
        last = r.push(b);
    }
    assert_eq!(last, Some(LineEnd::Cr));
    assert_eq!(r.line().len(), LINE_CAPACITY);
}

#[test]
fn adapter_accepts_python_can_open_sequence_for_500k() {
    let mut a = adapter();
    a.handle_bytes(ms(0), b"C\rS6\r\rO\rO\r");
    assert_eq!(replies(&mut a), b"\r\r\r\r\r");
    assert_eq!(a.state(), AdapterState::Open);
    assert_eq!(a.bitrate_bps(), Some(500_000));
    let s = a.status();
    assert_eq!((s.lines, s.ok_replies, s.bel_replies), (5, 5, 0));
    a.handle_bytes(ms(1), b"t1230\rT12ABCDEF2AA55\r");
    assert_eq!(replies(&mut a), b"z\rZ\r");
    assert_eq!(a.poll_frame(), Some(std(0x123, &[])));
    assert_eq!(
        a.poll_frame(),
        Some(CanFrame::extended(0x12AB_CDEF, &[0xAA, 0x55]).unwrap())
    );
    assert_eq!(a.poll_frame(), None);
    a.handle_bytes(ms(2), b"C\r");
    assert_eq!(replies(&mut a), b"\r");
    assert_eq!(a.state(), AdapterState::Closed);
}

#[test]
fn adapter_accepts_slcand_sequence_with_f_while_closed() {
    let mut a = adapter();
    a.raise_flags(StatusFlags::ERROR_PASSIVE | StatusFlags::BUS_ERROR);
    a.handle_bytes(ms(0), b"C\rS8\rF\rO\rF\r");
    assert_eq!(replies(&mut a), b"\r\rFA0\r\rF00\r");
    assert_eq!(a.bitrate_bps(), Some(1_000_000));
}

#[test]
fn adapter_python_can_timing_and_listen_only_sequences() {
    let mut a = adapter();
    a.handle_bytes(ms(0), b"C\rs011C\rL\rL\r");
    assert_eq!(replies(&mut a), b"\r\r\r\r");
    assert_eq!(a.state(), AdapterState::ListenOnly);
    assert_eq!(a.bitrate_bps(), None);
    match a.timing() {
        Some(Timing::Custom(t)) => assert_eq!(t.registers(), &[0x01, 0x1C]),
        other => panic!("timing {other:?}"),
    }
    a.handle_bytes(ms(1), b"t1230\rO\r");
    assert_eq!(
        replies(&mut a),
        b"\x07\x07",
        "listen-only refuses sends and O"
    );
    assert_eq!(a.poll_frame(), None);
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = a.encode_rx_frame(ms(2), &std(0x20, &[1, 2]), &mut buf);
    assert_eq!(&buf[..n], b"t02020102\r", "listen-only still receives");
}

#[test]
fn adapter_s7_is_recorded_under_either_convention() {
    for (s7, bps) in [(S7::Lawicel800k, 800_000), (S7::Canable750k, 750_000)] {
        let mut a = Adapter::new(&AdapterConfig {
            s7,
            ..Default::default()
        })
        .unwrap();
        a.handle_bytes(ms(0), b"S7\r");
        assert_eq!(replies(&mut a), b"\r");
        assert_eq!(
            a.timing(),
            Some(Timing::Standard(BitrateCode::new(7).unwrap()))
        );
        assert_eq!(a.bitrate_bps(), Some(bps));
    }
    assert_eq!(
        BitrateCode::from_bitrate_bps(750_000, S7::Canable750k).map(|c| c.code()),
        Some(7)
    );
    assert_eq!(
        BitrateCode::from_bitrate_bps(750_000, S7::Lawicel800k),
        None
    );
}

#[test]
fn adapter_refuses_what_it_cannot_do() {
    let mut a = adapter();
    // Sends while closed, S9, Z2, unknown commands, FD frames, bad arguments.
    a.handle_bytes(ms(0), b"t1230\rS9\rZ2\rX\rd1230\rS\rS66\rM123\rs12G4\rO1\r");
    assert_eq!(replies(&mut a), [BEL; 10]);
    a.handle_bytes(ms(0), b"O\r");
    assert_eq!(replies(&mut a), b"\r");
    // Configuration is refused while open; so are malformed and timestamped sends.
    a.handle_bytes(ms(0), b"S6\rZ1\rM00000000\rL\rt12\rt1231\rt12300001\r");
    assert_eq!(replies(&mut a), [BEL; 7]);
    let s = a.status();
    assert_eq!(s.bad_frame_lines, 3);
    assert_eq!(s.lines, s.ok_replies + s.bel_replies);
    assert_eq!(a.poll_frame(), None);
}

#[test]
fn adapter_answers_version_serial_and_detail() {
    let mut a = adapter();
    a.handle_bytes(ms(0), b"V\rN\rv\r");
    assert_eq!(replies(&mut a), b"V1013\rNA123\rv0100\r");
    let mut a = Adapter::new(&AdapterConfig {
        hardware_version: 2,
        software_version: 99,
        serial_number: "zz09".into(),
        ..Default::default()
    })
    .unwrap();
    a.handle_bytes(ms(0), b"V\rN\r");
    assert_eq!(replies(&mut a), b"V0299\rNzz09\r");
}

#[test]
fn adapter_canable1_ack_style_answers_cr() {
    let mut a = Adapter::new(&AdapterConfig {
        ack_style: AckStyle::Canable1,
        ..Default::default()
    })
    .unwrap();
    a.handle_bytes(ms(0), b"O\rt1230\rT000000010\r");
    assert_eq!(replies(&mut a), b"\r\r\r");
}

#[test]
fn adapter_flags_are_cleared_after_read() {
    let mut a = adapter();
    a.raise_flags(StatusFlags::ERROR_WARNING | StatusFlags::DATA_OVERRUN);
    assert!(a.flags().contains(StatusFlags::ERROR_WARNING));
    a.handle_bytes(ms(0), b"F\rF\r");
    assert_eq!(replies(&mut a), b"F0C\rF00\r");
    assert!(a.flags().is_empty());
}

#[test]
fn adapter_full_bus_queue_rings_bel_and_sets_tx_overflow() {
    let mut a = adapter();
    a.handle_bytes(ms(0), b"O\r");
    replies(&mut a);
    for _ in 0..ADAPTER_TX_QUEUE {
        a.handle_bytes(ms(0), b"t1230\r");
    }
    assert_eq!(replies(&mut a), b"z\r".repeat(ADAPTER_TX_QUEUE));
    a.handle_bytes(ms(0), b"t1230\rF\rF\r");
    assert_eq!(replies(&mut a), b"\x07F01\rF00\r");
    assert_eq!(a.status().tx_queue_overflows, 1);
    assert_eq!(a.status().frames_from_host, ADAPTER_TX_QUEUE as u64);
}

#[test]
fn adapter_undrained_replies_are_dropped_and_counted() {
    let mut a = adapter();
    let many = b"V\r".repeat(ADAPTER_REPLY_QUEUE / 6 + 1);
    a.handle_bytes(ms(0), &many);
    let s = a.status();
    assert_eq!(s.reply_overflows, 1);
    assert_eq!(replies(&mut a).len(), ADAPTER_REPLY_QUEUE / 6 * 6);
    assert!(a.flags().contains(StatusFlags::RX_OVERFLOW));
}

#[test]
fn adapter_rx_frames_only_while_open_with_timestamps_after_z1() {
    let mut a = adapter();
    let f = std(0x456, &[0x11, 0x22, 0x33]);
    let mut buf = [0u8; MAX_FRAME_LEN];
    assert_eq!(a.encode_rx_frame(ms(0), &f, &mut buf), 0);
    assert_eq!(a.status().frames_dropped_closed, 1);
    a.handle_bytes(ms(1_000), b"Z1\rO\r");
    assert_eq!(replies(&mut a), b"\r\r");
    assert!(a.timestamps_enabled());
    let mut line = |t| {
        let n = a.encode_rx_frame(ms(t), &f, &mut buf);
        buf[..n].to_vec()
    };
    assert_eq!(line(1_000), b"t45631122330000\r");
    assert_eq!(line(1_000 + 59_999), b"t4563112233EA5F\r");
    assert_eq!(line(1_000 + 60_000), b"t45631122330000\r");
    assert_eq!(line(1_000 + 60_001), b"t45631122330001\r");
    // A short buffer drops the frame and flags it.
    let mut short = [0u8; 4];
    assert_eq!(a.encode_rx_frame(ms(2_000), &f, &mut short), 0);
    assert_eq!(a.status().frames_dropped_buffer, 1);
    a.handle_bytes(ms(3_000), b"F\r");
    assert_eq!(replies(&mut a), b"F02\r");
}

#[test]
fn adapter_stores_acceptance_code_and_mask() {
    let mut a = adapter();
    assert_eq!(a.acceptance_mask(), 0xFFFF_FFFF);
    a.handle_bytes(ms(0), b"M12345678\rm000007ff\r");
    assert_eq!(replies(&mut a), b"\r\r");
    assert_eq!(
        (a.acceptance_code(), a.acceptance_mask()),
        (0x1234_5678, 0x7FF)
    );
}

#[test]
fn adapter_overlong_line_rings_bel() {
    let mut a = adapter();
    let mut bytes = vec![b'S'; LINE_CAPACITY + 1];
    bytes.extend_from_slice(b"\rV\r");
    a.handle_bytes(ms(0), &bytes);
    assert_eq!(replies(&mut a), b"\x07V1013\r");
    assert_eq!(a.status().overlong_lines, 1);
}

#[test]
fn adapter_config_rejects_invalid_values() {
    let base = AdapterConfig::default();
    let cases: Vec<(AdapterConfig, &str)> = vec![
        (
            AdapterConfig {
                hardware_version: 100,
                ..base.clone()
            },
            "hardware_version",
        ),
        (
            AdapterConfig {
                software_version: 255,
                ..base.clone()
            },
            "software_version",
        ),
        (
            AdapterConfig {
                firmware_major: 100,
                ..base.clone()
            },
            "firmware_major",
        ),
        (
            AdapterConfig {
                firmware_minor: 100,
                ..base.clone()
            },
            "firmware_minor",
        ),
        (
            AdapterConfig {
                serial_number: "A12".into(),
                ..base.clone()
            },
            "serial_number",
        ),
        (
            AdapterConfig {
                serial_number: "A1234".into(),
                ..base.clone()
            },
            "serial_number",
        ),
        (
            AdapterConfig {
                serial_number: "A 12".into(),
                ..base.clone()
            },
            "serial_number",
        ),
        (
            AdapterConfig {
                serial_number: "A12é".into(),
                ..base.clone()
            },
            "serial_number",
        ),
    ];
    for (cfg, field) in cases {
        let err = Adapter::new(&cfg).unwrap_err();
        assert!(err.to_string().contains(field), "{field}: {err}");
    }
    assert!(base.validate().is_ok());
}

#[test]
fn adapter_config_reads_toml_and_rejects_unknown_fields() {
    let cfg: AdapterConfig =
        toml::from_str("serial_number = \"B777\"\ns7 = \"canable750k\"\nack_style = \"canable1\"")
            .unwrap();
    assert_eq!(cfg.serial_number, "B777");
    assert_eq!(cfg.s7, S7::Canable750k);
    assert_eq!(cfg.ack_style, AckStyle::Canable1);
    assert_eq!(cfg.hardware_version, 10);
    assert!(toml::from_str::<AdapterConfig>("serial = \"B777\"").is_err());
    assert!(toml::from_str::<ClientConfig>("bitrate = 1").is_err());
}

#[test]
fn client_config_rejects_bitrates_without_a_code() {
    let cases = [
        (
            ClientConfig {
                bitrate_bps: 1,
                ..Default::default()
            },
            1,
        ),
        (
            ClientConfig {
                bitrate_bps: 83_333,
                ..Default::default()
            },
            83_333,
        ),
        (
            ClientConfig {
                bitrate_bps: 750_000,
                ..Default::default()
            },
            750_000,
        ),
        (
            ClientConfig {
                bitrate_bps: 800_000,
                s7: S7::Canable750k,
                ..Default::default()
            },
            800_000,
        ),
    ];
    for (cfg, bps) in cases {
        let err = Client::new(&cfg).unwrap_err();
        assert!(matches!(err, ConfigError::Bitrate { bitrate_bps, .. } if bitrate_bps == bps));
        assert!(err.to_string().contains("bitrate_bps"));
    }
    assert_eq!(
        ClientConfig::default()
            .validate()
            .unwrap()
            .map(|c| c.code()),
        Some(6)
    );
    let keep = ClientConfig {
        bitrate_bps: 0,
        ..Default::default()
    };
    assert_eq!(keep.validate().unwrap(), None);
}

fn client(cfg: ClientConfig) -> Client {
    Client::new(&cfg).unwrap()
}

fn transmit(c: &mut Client) -> Vec<u8> {
    let mut buf = [0u8; 1024];
    let n = c.poll_transmit(&mut buf);
    buf[..n].to_vec()
}

#[test]
fn client_open_sequence_bytes() {
    let mut c = client(ClientConfig::default());
    c.open().unwrap();
    assert_eq!(transmit(&mut c), b"C\rS6\rO\r");
    assert_eq!(c.state(), ClientState::Opening);
    let mut c = client(ClientConfig {
        bitrate_bps: 1_000_000,
        timestamps: true,
        listen_only: true,
        ..Default::default()
    });
    c.open().unwrap();
    assert_eq!(transmit(&mut c), b"C\rS8\rZ1\rL\r");
    let mut c = client(ClientConfig {
        bitrate_bps: 0,
        ..Default::default()
    });
    c.open().unwrap();
    assert_eq!(transmit(&mut c), b"C\rO\r");
    c.close().unwrap();
    assert_eq!(transmit(&mut c), b"C\r");
    assert_eq!(c.state(), ClientState::Closed);
}

#[test]
fn client_opens_on_cr_and_sends_with_z_acks() {
    let mut c = client(ClientConfig::default());
    assert_eq!(c.send(&std(1, &[])), Err(Error::ChannelNotOpen));
    c.open().unwrap();
    transmit(&mut c);
    // The adapter was already closed: BEL to C is harmless.
    c.handle_bytes(ms(0), b"\x07\r\r");
    assert!(c.is_open());
    c.send(&std(0x456, &[0x11, 0x22, 0x33])).unwrap();
    c.send(&CanFrame::extended(0x12AB_CDEF, &[0xAA, 0x55]).unwrap())
        .unwrap();
    assert_eq!(transmit(&mut c), b"t4563112233\rT12ABCDEF2AA55\r");
    assert_eq!(c.replies_outstanding(), 2);
    c.handle_bytes(ms(1), b"z\rt1230\rZ\r");
    let s = c.status();
    assert_eq!(
        (s.ok_replies, s.bel_replies, s.unexpected_replies),
        (4, 1, 0)
    );
    assert_eq!(s.open_failures, 0);
    assert_eq!(c.replies_outstanding(), 0);
    let rx = c.poll_frame().unwrap();
    assert_eq!(
        (rx.at, rx.frame, rx.timestamp_ms),
        (ms(1), std(0x123, &[]), None)
    );
}

#[test]
fn client_open_refused_returns_to_closed() {
    let mut c = client(ClientConfig::default());
    c.open().unwrap();
    c.handle_bytes(ms(0), b"\r\r\x07");
    assert_eq!(c.state(), ClientState::Closed);
    assert_eq!(c.status().open_failures, 1);
}

#[test]
fn client_listen_only_refuses_to_send() {
    let mut c = client(ClientConfig {
        listen_only: true,
        ..Default::default()
    });
    c.open().unwrap();
    c.handle_bytes(ms(0), b"\r\r\r");
    assert!(c.is_open());
    assert_eq!(c.send(&std(1, &[])), Err(Error::ListenOnly));
}

#[test]
fn client_reads_version_serial_and_flags() {
    let mut c = client(ClientConfig::default());
    c.request_version().unwrap();
    c.request_serial_number().unwrap();
    c.request_flags().unwrap();
    assert_eq!(transmit(&mut c), b"V\rN\rF\r");
    c.handle_bytes(ms(0), b"V1013\rNA123\rFA4\r");
    assert_eq!(c.version(), Some(&b"1013"[..]));
    assert_eq!(c.version_decimal(), Some((10, 13)));
    assert_eq!(c.serial_number(), Some(&b"A123"[..]));
    assert_eq!(c.flags(), Some(StatusFlags(0xA4)));
    assert_eq!(c.status().unexpected_replies, 0);
    c.handle_bytes(ms(0), b"V1A13\r");
    assert_eq!(c.version_decimal(), None);
    assert_eq!(c.status().unexpected_replies, 1, "no V was outstanding");
}

#[test]
fn client_counts_bad_lines_and_bels() {
    let mut c = client(ClientConfig::default());
    c.handle_bytes(ms(0), b"t12\rX\r\x07\rt1239\r");
    let s = c.status();
    assert_eq!(s.lines, 5);
    assert_eq!(s.bad_lines, 3);
    assert_eq!(s.bel_replies, 1);
    assert_eq!(s.unexpected_replies, 1);
    assert_eq!(s.lines, s.lines_handled + s.bad_lines);
}

#[test]
fn client_forgets_unanswered_commands_and_reports_a_full_queue() {
    let mut c = client(ClientConfig::default());
    c.open().unwrap();
    c.handle_bytes(ms(0), b"\r\r\r");
    transmit(&mut c);
    let f = CanFrame::extended(0x1FFF_FFFF, &[0xFF; 8]).unwrap();
    for _ in 0..=CLIENT_IN_FLIGHT {
        c.send(&f).unwrap();
        transmit(&mut c);
    }
    assert_eq!(c.status().missing_replies, 1);
    assert_eq!(c.replies_outstanding(), CLIENT_IN_FLIGHT);
    // Without draining, the transmit queue fills.
    let per = encoded_len(&f, false);
    for _ in 0..CLIENT_TX_QUEUE / per {
        c.send(&f).unwrap();
    }
    let free = CLIENT_TX_QUEUE % per;
    assert_eq!(c.send(&f), Err(Error::TxQueueFull { needed: per, free }));
}

/// Runs the client against the adapter until neither has bytes to move.
fn pump(c: &mut Client, a: &mut Adapter, now: SimTime) {
    let mut buf = [0u8; 1024];
    loop {
        let n = c.poll_transmit(&mut buf);
        a.handle_bytes(now, &buf[..n]);
        let m = a.poll_reply(&mut buf);
        c.handle_bytes(now, &buf[..m]);
        if n == 0 && m == 0 {
            break;
        }
    }
}

#[test]
fn client_and_adapter_talk_to_each_other() {
    let mut a = adapter();
    let mut c = client(ClientConfig {
        timestamps: true,
        ..Default::default()
    });
    c.open().unwrap();
    pump(&mut c, &mut a, ms(10));
    assert!(c.is_open());
    assert_eq!(a.state(), AdapterState::Open);
    assert_eq!(a.bitrate_bps(), Some(500_000));
    let cmd = std(0x100, &[1, 2, 3, 4, 5, 6, 7, 8]);
    c.send(&cmd).unwrap();
    pump(&mut c, &mut a, ms(11));
    assert_eq!(a.poll_frame(), Some(cmd));
    let reply = std(0x200, &[9]);
    let mut buf = [0u8; MAX_FRAME_LEN];
    let n = a.encode_rx_frame(ms(12), &reply, &mut buf);
    c.handle_bytes(ms(12), &buf[..n]);
    let rx = c.poll_frame().unwrap();
    assert_eq!((rx.frame, rx.timestamp_ms), (reply, Some(2)));
    let s = c.status();
    assert_eq!(
        (s.bel_replies, s.unexpected_replies, s.bad_lines),
        (0, 0, 0)
    );
}

fn any_frame() -> impl Strategy<Value = CanFrame> {
    (
        any::<bool>(),
        any::<bool>(),
        any::<u32>(),
        proptest::collection::vec(any::<u8>(), 0..=8),
    )
        .prop_map(|(ext, rtr, id, data)| {
            let id: firmware_sim::util::frame::Id = if ext {
                ExtendedId::new(id & 0x1FFF_FFFF).unwrap().into()
            } else {
                StandardId::new((id & 0x7FF) as u16).unwrap().into()
            };
            if rtr {
                CanFrame::new_remote(id, data.len()).unwrap()
            } else {
                CanFrame::new(id, &data).unwrap()
            }
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn decode_inverts_encode(f in any_frame(), ts in proptest::option::of(0u16..60_000)) {
        let line = encode(&f, ts);
        prop_assert_eq!(line.len(), encoded_len(&f, ts.is_some()));
        let d = decode_frame(&line).unwrap();
        prop_assert_eq!(d.frame, f);
        prop_assert_eq!(d.timestamp_ms, ts);
        // Lower-casing everything after the frame letter decodes to the same frame.
        let mut lower = line.clone();
        lower[1..].make_ascii_lowercase();
        prop_assert_eq!(decode_frame(&lower).unwrap(), d);
    }

    #[test]
    fn decode_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..40)) {
        let _ = decode_frame(&bytes);
    }

    #[test]
    fn adapter_answers_every_line_of_random_bytes(
        chunks in proptest::collection::vec(
            proptest::collection::vec(
                prop_oneof![
                    4 => any::<u8>(),
                    2 => Just(b'\r'),
                    1 => proptest::sample::select(b"tTrRSsOLCFZVvNMm0123456789ABCDEF".to_vec()),
                ],
                0..80,
            ),
            0..8,
        )
    ) {
        let mut a = adapter();
        let mut terminators = 0u64;
        for (i, chunk) in chunks.iter().enumerate() {
            terminators += chunk.iter().filter(|&&b| b == CR || b == BEL).count() as u64;
            a.handle_bytes(ms(i as u64), chunk);
            let r = replies(&mut a);
            for b in r {
                prop_assert!(b == CR || b == BEL || b.is_ascii_alphanumeric());
            }
            let mut buf = [0u8; MAX_FRAME_LEN];
            let _ = a.encode_rx_frame(ms(i as u64), &std(0x7FF, &[0xFF; 8]), &mut buf);
            while a.poll_frame().is_some() {}
        }
        let s = a.status();
        prop_assert_eq!(s.lines, terminators);
        prop_assert_eq!(s.ok_replies + s.bel_replies, s.lines);
    }

    #[test]
    fn client_handles_or_counts_every_line_of_random_bytes(
        bytes in proptest::collection::vec(
            prop_oneof![
                4 => any::<u8>(),
                2 => Just(b'\r'),
                1 => Just(BEL),
                1 => proptest::sample::select(b"tTrRzZFVN0123456789ABCDEF".to_vec()),
            ],
            0..300,
        )
    ) {
        let mut c = client(ClientConfig { timestamps: true, ..Default::default() });
        c.open().unwrap();
        let terminators = bytes.iter().filter(|&&b| b == CR || b == BEL).count() as u64;
        for chunk in bytes.chunks(17) {
            c.handle_bytes(ms(0), chunk);
            let _ = c.send(&std(0x100, &[1]));
            let _ = transmit(&mut c);
        }
        let s = c.status();
        prop_assert_eq!(s.lines, terminators);
        prop_assert_eq!(s.lines_handled + s.bad_lines, s.lines);
        prop_assert!(s.frames_received + s.rx_overflows <= s.lines_handled);
    }
}
