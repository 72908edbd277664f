//! Tests of the cannelloni codecs, batcher, receiver and stream decoder.

use super::*;
use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::frame::ExtendedId;
use firmware_sim::util::frame::StandardId;
use firmware_sim::util::time::SimTime;
use proptest::prelude::*;

/// protocols.md §3.1 computed example: seq 7; std 0x123 `11 22 33`; ext 0x12345678 `AA`;
/// FD std 0x456, 12 bytes, BRS.
const EXAMPLE: &[u8] = &[
    0x02, 0x00, 0x07, 0x00, 0x03, // header
    0x00, 0x00, 0x01, 0x23, 0x03, 0x11, 0x22, 0x33, // std
    0x92, 0x34, 0x56, 0x78, 0x01, 0xAA, // ext
    0x00, 0x00, 0x04, 0x56, 0x8C, 0x01, 0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09,
    0x0A, 0x0B, // FD
];

fn classic_pair() -> [CanFrame; 2] {
    [
        CanFrame::standard(0x123, &[0x11, 0x22, 0x33]).unwrap(),
        CanFrame::extended(0x1234_5678, &[0xAA]).unwrap(),
    ]
}

#[test]
fn decodes_the_documented_example_and_reports_the_fd_frame() {
    let p = Packet::parse(EXAMPLE).unwrap();
    assert_eq!((p.seq(), p.count()), (7, 3));
    let items: Vec<_> = p.frames().collect();
    let [a, b] = classic_pair();
    assert_eq!(
        items,
        vec![
            Ok(a),
            Ok(b),
            Err(Error::FdFrame {
                frame: 2,
                can_id: 0x456,
                len: 12,
                flags: 0x01
            })
        ]
    );
    assert!(items[2].unwrap_err().is_skipped_frame());
    assert!(items[2].unwrap_err().to_string().contains("CAN FD"));
    let mut rx = Receiver::new();
    let mut got = Vec::new();
    assert_eq!(rx.handle_packet(EXAMPLE, |f| got.push(f)), Ok(2));
    assert_eq!(got, classic_pair());
    let s = rx.status();
    assert_eq!(
        (s.packets, s.frames, s.fd_frames, s.truncated_packets),
        (1, 2, 1, 0)
    );
}

#[test]
fn encodes_the_documented_classic_frames() {
    let mut out = [0u8; 64];
    let n = encode_packet(7, &classic_pair(), &mut out).unwrap();
    let mut want = EXAMPLE[..19].to_vec();
    want[4] = 2; // two frames instead of three
    assert_eq!(&out[..n], &want[..]);
    let mut e = Encoder::new(1472).unwrap();
    e.set_next_seq(7);
    for f in classic_pair() {
        assert!(e.push(&f));
    }
    assert_eq!(e.finish(), Some(&want[..]));
    assert_eq!(e.next_seq(), 8);
    assert_eq!(e.finish(), None, "nothing pushed since");
}

#[test]
fn remote_frames_keep_the_dlc_and_omit_data() {
    let r = CanFrame::new_remote(ExtendedId::new(0x1ABC).unwrap(), 4).unwrap();
    let mut out = [0u8; 16];
    let n = encode_frame(&r, &mut out).unwrap();
    assert_eq!(&out[..n], &[0xC0, 0x00, 0x1A, 0xBC, 0x04]);
    let mut pkt = vec![2, 0, 0, 0, 1];
    pkt.extend_from_slice(&out[..n]);
    let got: Vec<_> = Packet::parse(&pkt).unwrap().frames().collect();
    assert_eq!(got, vec![Ok(r)]);
}

#[test]
fn truncation_names_the_field_and_offset() {
    let cut = |n: usize| -> Vec<Result<CanFrame, Error>> {
        Packet::parse(&EXAMPLE[..n]).unwrap().frames().collect()
    };
    // Inside the first frame's data.
    assert_eq!(
        cut(11),
        vec![Err(Error::Truncated {
            what: "data",
            frame: 0,
            offset: 10,
            needed: 3,
            available: 1
        })]
    );
    // Inside the second frame's id: the first frame is still delivered.
    let items = cut(15);
    assert_eq!(items[0], Ok(classic_pair()[0]));
    assert_eq!(
        items[1],
        Err(Error::Truncated {
            what: "can_id",
            frame: 1,
            offset: 13,
            needed: 4,
            available: 2
        })
    );
    // Missing the FD flags byte and the len byte.
    assert!(matches!(
        cut(24).last(),
        Some(Err(Error::Truncated {
            what: "CAN FD flags",
            offset: 24,
            ..
        }))
    ));
    assert!(matches!(
        cut(23).last(),
        Some(Err(Error::Truncated {
            what: "len",
            offset: 23,
            ..
        }))
    ));
    assert_eq!(
        Packet::parse(&EXAMPLE[..4]).unwrap_err(),
        Error::Truncated {
            what: "header",
            frame: 0,
            offset: 0,
            needed: 5,
            available: 4
        }
    );
    let msg = cut(11)[0].unwrap_err().to_string();
    assert!(
        msg.contains("data") && msg.contains("frame 0") && msg.contains("byte 10"),
        "{msg}"
    );
    let mut rx = Receiver::new();
    assert_eq!(rx.handle_packet(&EXAMPLE[..15], |_| {}), Ok(1));
    assert_eq!(rx.status().truncated_packets, 1);
}

#[test]
fn wrong_version_and_op_code_are_rejected() {
    let mut p = EXAMPLE.to_vec();
    p[0] = 1;
    assert_eq!(
        Packet::parse(&p).unwrap_err(),
        Error::WrongVersion { got: 1 }
    );
    p[0] = 2;
    p[1] = 1; // ACK
    assert_eq!(
        Packet::parse(&p).unwrap_err(),
        Error::WrongOpCode { got: 1 }
    );
    let mut rx = Receiver::new();
    let mut n = 0;
    assert!(rx.handle_packet(&p, |_| n += 1).is_err());
    assert_eq!((n, rx.status().bad_headers, rx.status().packets), (0, 1, 0));
}

#[test]
fn count_zero_is_ignored_whatever_follows() {
    let p = [2, 0, 9, 0, 0, 0xFF, 0xFF];
    assert_eq!(Packet::parse(&p).unwrap().frames().count(), 0);
    let mut rx = Receiver::new();
    assert_eq!(rx.handle_packet(&p, |_| panic!("no frame expected")), Ok(0));
    assert_eq!(rx.status().empty_packets, 1);
    assert_eq!(rx.status().last_error, None);
}

#[test]
fn skipped_and_trailing_frames_are_reported() {
    let mut p = vec![2, 0, 0, 0, 4];
    p.extend_from_slice(&[0x20, 0, 0, 0x04, 8, 0, 0, 0, 0, 0, 0, 0, 0]); // error frame
    p.extend_from_slice(&[0, 0, 0x08, 0x00, 0]); // 11-bit id 0x800
    p.extend_from_slice(&[0, 0, 0, 1, 9, 0, 0, 0, 0, 0, 0, 0, 0, 0]); // classic len 9
    p.extend_from_slice(&[0, 0, 0, 2, 1, 0x42]); // good
    p.extend_from_slice(&[0xEE, 0xEE]); // trailing
    let items: Vec<_> = Packet::parse(&p).unwrap().frames().collect();
    assert_eq!(
        items,
        vec![
            Err(Error::ErrorFrame {
                frame: 0,
                can_id: 0x2000_0004
            }),
            Err(Error::IdOutOfRange {
                frame: 1,
                can_id: 0x800
            }),
            Err(Error::BadLength { frame: 2, len: 9 }),
            Ok(CanFrame::standard(2, &[0x42]).unwrap()),
            Err(Error::TrailingBytes {
                offset: 43,
                extra: 2
            }),
        ]
    );
    // A length above 64 stops the packet.
    let p = [2, 0, 0, 0, 2, 0, 0, 0, 1, 0xC1, 0, 0, 0, 0];
    let items: Vec<_> = Packet::parse(&p).unwrap().frames().collect();
    assert_eq!(
        items,
        vec![Err(Error::LengthTooLarge {
            frame: 0,
            offset: 5,
            len: 65
        })]
    );
}

#[test]
fn receiver_counts_sequence_gaps_across_the_wrap() {
    let mut rx = Receiver::new();
    for seq in [254u8, 255, 0, 2] {
        let mut out = [0u8; 32];
        let n = encode_packet(seq, &classic_pair()[..1], &mut out).unwrap();
        rx.handle_packet(&out[..n], |_| {}).unwrap();
    }
    assert_eq!(rx.status().seq_gaps, 1);
    assert_eq!(rx.status().frames, 4);
}

#[test]
fn encoder_fills_to_the_mtu_payload_and_wraps_seq() {
    assert_eq!(udp_payload_len(1500, false), 1472);
    assert_eq!(udp_payload_len(1500, true), 1452);
    let mut e = Encoder::new(1472).unwrap();
    let f = CanFrame::standard(0x7FF, &[0xFF; 8]).unwrap();
    let mut n = 0;
    while e.push(&f) {
        n += 1;
    }
    assert_eq!(n, (1472 - 5) / 13);
    assert!(e.is_full());
    assert!(
        e.push(&CanFrame::standard(1, &[]).unwrap()),
        "a 5-byte frame still fits"
    );
    assert!(e.len() <= 1472);
    e.set_next_seq(255);
    assert_eq!(
        e.finish().map(|p| (p[2], p.len())),
        Some((255, 5 + n * 13 + 5))
    );
    assert_eq!(e.next_seq(), 0);
    assert!(e.is_empty());
    assert!(matches!(
        Encoder::new(17),
        Err(Error::PayloadSize { got: 17, .. })
    ));
    assert!(Encoder::new(18).is_ok());
    assert!(Encoder::new(65_508).is_err());
}

fn ms(m: u64) -> SimTime {
    SimTime::from_millis(m)
}

#[test]
fn batcher_flushes_on_timeout() {
    let cfg = Config {
        flush_timeout_us: 1000,
        ..Config::default()
    };
    let mut b = Batcher::new(&cfg).unwrap();
    let f = classic_pair()[0];
    assert_eq!(b.poll(ms(0)), Flush::Later);
    assert_eq!(b.deadline(), None);
    assert_eq!(b.push(SimTime::from_micros(100), &f), Ok(Flush::Later));
    assert_eq!(b.push(SimTime::from_micros(900), &f), Ok(Flush::Later));
    assert_eq!(b.deadline(), Some(SimTime::from_micros(1_100)));
    assert_eq!(b.poll(SimTime::from_micros(1_099)), Flush::Later);
    assert_eq!(b.poll(SimTime::from_micros(1_100)), Flush::Now);
    let pkt = b.flush().unwrap().to_vec();
    let got: Vec<_> = Packet::parse(&pkt).unwrap().frames().collect();
    assert_eq!(got, vec![Ok(f), Ok(f)]);
    assert_eq!(b.deadline(), None);
    assert_eq!(b.flush(), None);
    assert_eq!(b.next_seq(), 1);
}

#[test]
fn batcher_flushes_on_count_and_size() {
    let cfg = Config {
        max_frames_per_packet: 3,
        ..Default::default()
    };
    let mut b = Batcher::new(&cfg).unwrap();
    let f = classic_pair()[1];
    assert_eq!(b.push(ms(0), &f), Ok(Flush::Later));
    assert_eq!(b.push(ms(0), &f), Ok(Flush::Later));
    assert_eq!(b.push(ms(0), &f), Ok(Flush::Now));
    assert_eq!(b.flush().map(|p| p[4]), Some(3));
    // By size: a 576-byte MTU holds (548 - 5) / 13 = 41 full frames.
    let cfg = Config {
        mtu_bytes: 576,
        flush_timeout_us: 10_000_000,
        ..Default::default()
    };
    let mut b = Batcher::new(&cfg).unwrap();
    let full = CanFrame::extended(1, &[0; 8]).unwrap();
    for _ in 0..40 {
        assert_eq!(b.push(ms(0), &full), Ok(Flush::Later));
    }
    assert_eq!(b.push(ms(0), &full), Ok(Flush::Now));
    // Ignoring Now until the frame no longer fits drops it.
    let mut dropped = 0;
    for _ in 0..2 {
        if b.push(ms(0), &full).is_err() {
            dropped += 1;
        }
    }
    assert_eq!((dropped, b.dropped_frames()), (2, 2));
    let pkt = b.flush().unwrap();
    assert!(pkt.len() <= 548);
    assert_eq!(u16::from_be_bytes([pkt[3], pkt[4]]), 41);
}

#[test]
fn batcher_with_zero_timeout_is_due_at_once() {
    let cfg = Config {
        flush_timeout_us: 0,
        ..Default::default()
    };
    let mut b = Batcher::new(&cfg).unwrap();
    assert_eq!(b.push(ms(5), &classic_pair()[0]), Ok(Flush::Now));
}

#[test]
fn config_rejects_invalid_values() {
    let cases = [
        (
            Config {
                mtu_bytes: 575,
                ..Default::default()
            },
            "mtu_bytes",
        ),
        (
            Config {
                mtu_bytes: 0,
                ..Default::default()
            },
            "mtu_bytes",
        ),
        (
            Config {
                flush_timeout_us: 10_000_001,
                ..Default::default()
            },
            "flush_timeout_us",
        ),
        (
            Config {
                max_frames_per_packet: 0,
                ..Default::default()
            },
            "max_frames_per_packet",
        ),
    ];
    for (cfg, field) in cases {
        let err = Batcher::new(&cfg).unwrap_err();
        assert!(err.to_string().contains(field), "{field}: {err}");
    }
    let cfg: Config = toml::from_str("mtu_bytes = 9000\nipv6 = true").unwrap();
    assert_eq!(cfg.payload_bytes(), 8952);
    assert_eq!(cfg.flush_timeout_us, 200);
    assert!(toml::from_str::<Config>("mtu = 1500").is_err());
}

#[test]
fn tcp_stream_decodes_across_arbitrary_splits() {
    let mut stream = TCP_HANDSHAKE.to_vec();
    stream.extend_from_slice(&EXAMPLE[5..]);
    for split in 1..stream.len() {
        let mut d = StreamDecoder::new();
        let mut got = Vec::new();
        d.feed(&stream[..split], |r| got.push(r));
        d.feed(&stream[split..], |r| got.push(r));
        let [a, b] = classic_pair();
        assert_eq!(got.len(), 3, "split {split}");
        assert_eq!((got[0], got[1]), (Ok(a), Ok(b)));
        assert!(matches!(
            got[2],
            Err(Error::FdFrame {
                frame: 2,
                len: 12,
                ..
            })
        ));
        assert!(d.handshake_done() && !d.is_failed());
        assert_eq!(d.pending(), 0);
        assert_eq!((d.status().frames, d.status().fd_frames), (2, 1));
    }
}

#[test]
fn tcp_stream_fails_on_a_bad_handshake_or_length() {
    let mut d = StreamDecoder::new();
    let mut got = Vec::new();
    d.feed(b"CANNELLONIv2\x00\x00\x00\x01\x00", |r| got.push(r));
    assert_eq!(
        got,
        vec![Err(Error::BadHandshake {
            got: *b"CANNELLONIv2"
        })]
    );
    assert!(d.is_failed());
    assert_eq!(d.status().bytes_after_failure, 5);
    let mut d = StreamDecoder::without_handshake();
    let mut got = Vec::new();
    d.feed(&[0, 0, 0, 1, 1, 0x55, 0, 0, 0, 2, 0x7F, 0, 0], |r| {
        got.push(r)
    });
    assert_eq!(
        got,
        vec![
            Ok(CanFrame::standard(1, &[0x55]).unwrap()),
            Err(Error::LengthTooLarge {
                frame: 1,
                offset: 6,
                len: 127
            })
        ]
    );
    assert!(d.is_failed());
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
                ExtendedId::new(id & ID_MASK).unwrap().into()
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
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn packet_round_trip(seq in any::<u8>(), frames in proptest::collection::vec(any_frame(), 0..40)) {
        let mut out = vec![0u8; 1024];
        let n = encode_packet(seq, &frames, &mut out).unwrap();
        let p = Packet::parse(&out[..n]).unwrap();
        prop_assert_eq!(p.seq(), seq);
        prop_assert_eq!(usize::from(p.count()), frames.len());
        let got: Result<Vec<_>, _> = p.frames().collect();
        prop_assert_eq!(got.unwrap(), frames.clone());
        // The same frames through the TCP stream decoder.
        let mut d = StreamDecoder::without_handshake();
        let mut streamed = Vec::new();
        d.feed(&out[HEADER_LEN..n], |r| streamed.push(r.unwrap()));
        prop_assert_eq!(streamed, frames);
    }

    #[test]
    fn encoder_never_exceeds_its_payload(
        payload in 18usize..400,
        frames in proptest::collection::vec(any_frame(), 0..80),
    ) {
        let mut e = Encoder::new(payload).unwrap();
        let mut sent = Vec::new();
        let mut decoded = Vec::new();
        for f in &frames {
            if !e.push(f) {
                let pkt = e.finish().unwrap();
                prop_assert!(pkt.len() <= payload);
                decoded.extend(Packet::parse(pkt).unwrap().frames().map(Result::unwrap));
                prop_assert!(e.push(f));
            }
            sent.push(*f);
        }
        if let Some(pkt) = e.finish() {
            prop_assert!(pkt.len() <= payload);
            decoded.extend(Packet::parse(pkt).unwrap().frames().map(Result::unwrap));
        }
        prop_assert_eq!(decoded, sent);
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..200), header in any::<bool>()) {
        let mut bytes = bytes;
        if header && bytes.len() >= 2 {
            bytes[0] = 2;
            bytes[1] = 0;
        }
        let mut rx = Receiver::new();
        let _ = rx.handle_packet(&bytes, |_| {});
        if let Ok(p) = Packet::parse(&bytes) {
            prop_assert!(p.frames().count() <= usize::from(p.count()) + 1);
        }
        let mut d = StreamDecoder::new();
        d.feed(&bytes, |_| {});
        let mut d = StreamDecoder::without_handshake();
        d.feed(&bytes, |_| {});
        prop_assert_eq!(d.status().bytes, bytes.len() as u64);
        prop_assert!(d.pending() < MAX_WIRE_FRAME);
    }
}
