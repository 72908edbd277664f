//! `hil/can/hilbench.dbc` against the codecs: every arm signal decoded by a generic DBC
//! decoder (bits, byte order, sign, factor, offset straight from the DBC) must equal what the
//! arm codec decodes from the same frame, and the NETCANOEM messages must decode the byte
//! layouts of the NETCANOEM protocol (big-endian, interleaved strain gauges, float matrix).

use std::collections::BTreeMap;

use can_dbc::{ByteOrder, Comment, Dbc, Message, MessageId, NumericValue, Signal, ValueType};
use firmware_sim::arm::proto;
use firmware_sim::ft::netcanoem;
use firmware_sim::{CanFrame, Rng};

fn load_dbc() -> Dbc {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../hil/can/hilbench.dbc");
    let text = std::fs::read_to_string(path).expect("hil/can/hilbench.dbc is readable");
    Dbc::try_from(text.as_str()).expect("hilbench.dbc parses")
}

fn message(dbc: &Dbc, id: u16) -> &Message {
    dbc.messages
        .iter()
        .find(|m| m.id == MessageId::Standard(id))
        .unwrap_or_else(|| panic!("DBC has no message {id:#05X}"))
}

fn is_float32(dbc: &Dbc, id: u16, sig: &Signal) -> bool {
    matches!(
        dbc.extended_value_type_for_signal(MessageId::Standard(id), &sig.name),
        Some(can_dbc::SignalExtendedValueType::IEEEfloat32Bit)
    )
}

/// Bit positions of a signal, most significant first, in the DBC's bit numbering
/// (bit `b` of byte `k` is `8k + b`).
fn bit_positions(sig: &Signal) -> Vec<usize> {
    let len = sig.size as usize;
    let start = sig.start_bit as usize;
    match sig.byte_order {
        // Intel: the start bit is the LSB, bits ascend.
        ByteOrder::LittleEndian => (0..len).rev().map(|i| start + i).collect(),
        // Motorola: the start bit is the MSB; walk down within a byte, then to bit 7 of the
        // next byte.
        ByteOrder::BigEndian => {
            let mut pos = start;
            let mut out = Vec::with_capacity(len);
            for _ in 0..len {
                out.push(pos);
                pos = if pos % 8 == 0 { pos + 15 } else { pos - 1 };
            }
            out
        }
    }
}

fn raw_bits(sig: &Signal, data: &[u8]) -> u64 {
    bit_positions(sig).into_iter().fold(0u64, |acc, pos| {
        (acc << 1) | u64::from((data[pos / 8] >> (pos % 8)) & 1)
    })
}

fn set_raw_bits(sig: &Signal, data: &mut [u8], raw: u64) {
    let pos = bit_positions(sig);
    let len = pos.len();
    for (i, p) in pos.into_iter().enumerate() {
        let bit = (raw >> (len - 1 - i)) & 1;
        data[p / 8] = (data[p / 8] & !(1 << (p % 8))) | ((bit as u8) << (p % 8));
    }
}

/// The physical value of `sig` in `data`, computed only from the DBC definition.
fn dbc_decode(dbc: &Dbc, id: u16, sig: &Signal, data: &[u8]) -> f64 {
    let raw = raw_bits(sig, data);
    let len = sig.size as u32;
    let value = if is_float32(dbc, id, sig) {
        f64::from(f32::from_bits(raw as u32))
    } else if sig.value_type == ValueType::Signed && len < 64 && (raw >> (len - 1)) & 1 == 1 {
        (raw | !((1u64 << len) - 1)) as i64 as f64
    } else {
        raw as f64
    };
    value * sig.factor + sig.offset
}

fn num(v: NumericValue) -> f64 {
    match v {
        NumericValue::Uint(u) => u as f64,
        NumericValue::Int(i) => i as f64,
        NumericValue::Double(d) => d,
    }
}

/// What the codec says each DBC signal of `frame` is, in the DBC's units.
fn codec_signals(frame: &CanFrame) -> BTreeMap<String, f64> {
    let decoded = proto::Frame::decode(frame).expect("frame decodes");
    let id = frame.standard_id().expect("standard id");
    let mut m = BTreeMap::new();
    let mut put = |name: &str, v: f64| {
        m.insert(name.to_string(), v);
    };
    put("COUNTER", f64::from(decoded.counter.get()));
    put("CRC", f64::from(proto::frame_crc(id, frame.data())));
    let put3 = |put: &mut dyn FnMut(&str, f64), names: [&str; 3], v: [f64; 3]| {
        for i in 0..3 {
            put(names[i], v[i]);
        }
    };
    match decoded.message {
        proto::Message::TwistLinear { linear_mps, frame } => {
            put3(&mut put, ["VX", "VY", "VZ"], linear_mps.into());
            put("FRAME", f64::from(frame.raw()));
        }
        proto::Message::TwistAngular { angular_radps } => {
            put3(&mut put, ["WX", "WY", "WZ"], angular_radps.into());
        }
        proto::Message::Control(r) => put("REQUEST", f64::from(r.raw())),
        proto::Message::Status(s) => {
            use proto::{Faults as Fa, Flags as Fl};
            let b = |x: bool| if x { 1.0 } else { 0.0 };
            put("MODE", f64::from(s.mode.raw()));
            put("FLT_KINEMATICS", b(s.faults.contains(Fa::KINEMATICS)));
            put("FLT_STATE", b(s.faults.contains(Fa::STATE)));
            put("FLT_JOINT", b(s.faults.contains(Fa::JOINT)));
            put("FLT_ESTOP", b(s.faults.contains(Fa::ESTOP)));
            put("FLG_WATCHDOG", b(s.flags.contains(Fl::WATCHDOG)));
            put("FLG_NEAR_SINGULAR", b(s.flags.contains(Fl::NEAR_SINGULAR)));
            put("FLG_JOINT_LIMIT", b(s.flags.contains(Fl::JOINT_LIMIT)));
            put(
                "FLG_JOINT_SPEED_CLAMPED",
                b(s.flags.contains(Fl::JOINT_SPEED_CLAMPED)),
            );
            put(
                "FLG_CARTESIAN_SPEED_CLAMPED",
                b(s.flags.contains(Fl::CARTESIAN_SPEED_CLAMPED)),
            );
            put("FLG_FIFO_OVERFLOW", b(s.flags.contains(Fl::FIFO_OVERFLOW)));
            put("FLG_FIFO_EMPTY", b(s.flags.contains(Fl::FIFO_EMPTY)));
            put("REJ_CRC", f64::from(s.rejected_crc));
            put("REJ_COUNTER", f64::from(s.rejected_counter));
            put("REJ_FORMAT", f64::from(s.rejected_format));
        }
        proto::Message::JointPositions {
            group,
            position_rad,
        } => {
            let k = group.first_index();
            let names = [
                ["Q1", "Q2", "Q3"],
                ["", "", ""],
                ["", "", ""],
                ["Q4", "Q5", "Q6"],
            ][k];
            put3(&mut put, names, position_rad.map(f64::to_degrees).into());
        }
        proto::Message::JointVelocities {
            group,
            velocity_radps,
        } => {
            let k = group.first_index();
            let names = [
                ["QD1", "QD2", "QD3"],
                ["", "", ""],
                ["", "", ""],
                ["QD4", "QD5", "QD6"],
            ][k];
            put3(&mut put, names, velocity_radps.map(f64::to_degrees).into());
        }
        proto::Message::ToolPosition { position_m } => {
            put3(&mut put, ["X", "Y", "Z"], position_m.into());
        }
        proto::Message::ToolOrientation { rpy_rad } => {
            put3(&mut put, ["ROLL", "PITCH", "YAW"], rpy_rad.into());
        }
    }
    m
}

/// A valid frame of each kind, to modify one signal at a time.
fn typical_frame(kind: proto::MessageKind) -> CanFrame {
    use nalgebra::Vector3;
    let z = Vector3::zeros();
    let msg = match kind {
        proto::MessageKind::TwistLinear => proto::Message::TwistLinear {
            linear_mps: z,
            frame: proto::TwistFrame::Base,
        },
        proto::MessageKind::TwistAngular => proto::Message::TwistAngular { angular_radps: z },
        proto::MessageKind::Control => proto::Message::Control(proto::ControlRequest::Enable),
        proto::MessageKind::Status => proto::Message::Status(Default::default()),
        proto::MessageKind::JointPositions(group) => proto::Message::JointPositions {
            group,
            position_rad: z,
        },
        proto::MessageKind::JointVelocities(group) => proto::Message::JointVelocities {
            group,
            velocity_radps: z,
        },
        proto::MessageKind::ToolPosition => proto::Message::ToolPosition { position_m: z },
        proto::MessageKind::ToolOrientation => proto::Message::ToolOrientation { rpy_rad: z },
    };
    proto::Frame::new(msg, proto::AliveCounter::default())
        .encode()
        .expect("typical frame encodes")
}

fn with_crc(id: u16, mut d: [u8; 8]) -> CanFrame {
    d[7] = proto::frame_crc(id, &d[..7]);
    CanFrame::standard(id, &d).expect("valid frame")
}

#[test]
fn every_arm_message_of_the_codec_is_in_the_dbc_with_dlc_8_and_no_other() {
    let dbc = load_dbc();
    for kind in proto::MessageKind::ALL {
        let m = message(&dbc, kind.id());
        assert_eq!(m.name, kind.dbc_name(), "name of {:#05X}", kind.id());
        assert_eq!(m.size, 8, "{} DLC", m.name);
        let tx = if kind.is_command() { "HOST" } else { "ARM" };
        assert_eq!(m.transmitter.as_deref(), Some(tx), "{} transmitter", m.name);
    }
    for m in &dbc.messages {
        let MessageId::Standard(id) = m.id else {
            panic!("{} has an extended id", m.name)
        };
        if firmware_sim::arm::proto::is_arm_id(id) {
            assert!(
                proto::MessageKind::from_id(id).is_some(),
                "DBC message {} ({id:#05X}) is unknown to the codec",
                m.name
            );
        }
    }
}

#[test]
fn arm_signals_fit_their_frames_without_overlap_and_carry_counter_and_crc() {
    let dbc = load_dbc();
    for kind in proto::MessageKind::ALL {
        let m = message(&dbc, kind.id());
        let mut used = [false; 64];
        for s in &m.signals {
            for p in bit_positions(s) {
                assert!(p < 64, "{}.{} leaves the frame", m.name, s.name);
                assert!(!used[p], "{}.{} overlaps at bit {p}", m.name, s.name);
                used[p] = true;
            }
        }
        let counter = m.signals.iter().find(|s| s.name == "COUNTER").unwrap();
        assert_eq!(
            (
                counter.start_bit,
                counter.size,
                counter.byte_order,
                counter.value_type
            ),
            (48, 4, ByteOrder::LittleEndian, ValueType::Unsigned)
        );
        let crc = m.signals.iter().find(|s| s.name == "CRC").unwrap();
        assert_eq!((crc.start_bit, crc.size), (56, 8));
    }
}

#[test]
fn dbc_decoder_agrees_with_the_arm_codec_on_random_frames() {
    let dbc = load_dbc();
    let mut rng = Rng::seed_from_u64(0xDBC);
    for kind in proto::MessageKind::ALL {
        let m = message(&dbc, kind.id());
        let mut checked = 0;
        let mut attempts = 0;
        while checked < 300 {
            attempts += 1;
            assert!(
                attempts < 100_000,
                "too few random {} frames decode",
                m.name
            );
            let mut d = rng.next_u64().to_le_bytes();
            // Bias towards valid frames half the time: clear reserved bits, keep enums small.
            if rng.uniform() < 0.5 {
                d[6] &= 0x1F;
                match kind {
                    proto::MessageKind::Control => {
                        d[0] &= 0x07;
                        d[1..6].fill(0);
                    }
                    proto::MessageKind::Status => {
                        d[0] &= 0x03;
                        d[1] &= 0x0F;
                        d[2] &= 0x7F;
                    }
                    _ => {}
                }
            }
            let random = with_crc(kind.id(), d);
            let Ok(decoded) = proto::Frame::decode(&random) else {
                continue;
            };
            // The frame the encoder produces from that content.
            let frame = decoded.encode().expect("decoded content re-encodes");
            assert_eq!(frame, random);
            let expected = codec_signals(&frame);
            let names: Vec<&String> = expected.keys().collect();
            let mut dbc_names: Vec<&String> = m.signals.iter().map(|s| &s.name).collect();
            dbc_names.sort();
            assert_eq!(names, dbc_names, "signal set of {}", m.name);
            for s in &m.signals {
                let v = dbc_decode(&dbc, kind.id(), s, frame.data());
                let e = expected[&s.name];
                assert!(
                    (v - e).abs() <= 1e-9 * e.abs().max(1.0),
                    "{}.{}: DBC says {v}, codec says {e}, frame {frame:?}",
                    m.name,
                    s.name
                );
                assert!(
                    v >= num(s.min) - 1e-9 && v <= num(s.max) + 1e-9,
                    "{}.{} = {v} outside the DBC range",
                    m.name,
                    s.name
                );
            }
            checked += 1;
        }
    }
}

#[test]
fn dbc_min_and_max_are_exactly_the_codec_limits() {
    let dbc = load_dbc();
    for kind in proto::MessageKind::ALL {
        let m = message(&dbc, kind.id());
        let base: [u8; 8] = typical_frame(kind).data().try_into().unwrap();
        for s in m.signals.iter().filter(|s| s.name != "CRC") {
            let len = s.size as u32;
            let (lo_bits, hi_bits) = match s.value_type {
                ValueType::Signed => (-(1i64 << (len - 1)), (1i64 << (len - 1)) - 1),
                ValueType::Unsigned => (0, (1i64 << len) - 1),
            };
            let to_raw = |v: f64| ((v - s.offset) / s.factor).round() as i64;
            let (raw_min, raw_max) = (to_raw(num(s.min)), to_raw(num(s.max)));
            let decodes = |raw: i64| {
                let mut d = base;
                set_raw_bits(s, &mut d, raw as u64 & ((1u64 << len) - 1));
                proto::Frame::decode(&with_crc(kind.id(), d)).is_ok()
            };
            assert!(decodes(raw_min), "{}.{} min refused", m.name, s.name);
            assert!(decodes(raw_max), "{}.{} max refused", m.name, s.name);
            if raw_min > lo_bits {
                assert!(
                    !decodes(raw_min - 1),
                    "{}.{} accepts below min",
                    m.name,
                    s.name
                );
            }
            if raw_max < hi_bits {
                assert!(
                    !decodes(raw_max + 1),
                    "{}.{} accepts above max",
                    m.name,
                    s.name
                );
            }
        }
    }
}

#[test]
fn dbc_value_tables_name_the_codec_enums() {
    let dbc = load_dbc();
    let table = |id: u16, sig: &str| -> Vec<(i64, String)> {
        dbc.value_descriptions_for_signal(MessageId::Standard(id), sig)
            .unwrap_or_else(|| panic!("no VAL_ for {sig}"))
            .iter()
            .map(|v| (v.id, v.description.clone()))
            .collect()
    };
    for (raw, name) in table(0x180, "MODE") {
        let mode = proto::Mode::from_raw(raw as u8).expect("MODE value in codec");
        assert_eq!(format!("{mode:?}").to_uppercase(), name);
    }
    for (raw, name) in table(0x104, "REQUEST") {
        let r = proto::ControlRequest::from_raw(raw as u8).expect("REQUEST value in codec");
        assert_eq!(
            format!("{r:?}").to_uppercase(),
            name.replace('_', ""),
            "REQUEST {raw}"
        );
    }
    for (raw, name) in table(0x100, "FRAME") {
        let f = proto::TwistFrame::from_raw(raw as u8).expect("FRAME value in codec");
        assert_eq!(format!("{f:?}").to_uppercase(), name);
    }
    assert_eq!(table(0x180, "MODE").len(), 3);
    assert_eq!(table(0x104, "REQUEST").len(), 4);
    assert_eq!(table(0x100, "FRAME").len(), 2);
}

fn decode_all(dbc: &Dbc, id: u16, data: &[u8]) -> BTreeMap<String, f64> {
    let m = message(dbc, id);
    assert_eq!(
        m.size as usize,
        data.len(),
        "{} DLC in the DBC vs the NETCANOEM layout",
        m.name
    );
    m.signals
        .iter()
        .map(|s| (s.name.clone(), dbc_decode(dbc, id, s, data)))
        .collect()
}

fn expect(dbc: &Dbc, id: u16, data: &[u8], want: &[(&str, f64)]) {
    let got = decode_all(dbc, id, data);
    assert_eq!(got.len(), want.len(), "signal count of {id:#05X}");
    for (name, v) in want {
        assert_eq!(got.get(*name), Some(v), "{id:#05X} {name}");
    }
}

#[test]
fn netcanoem_messages_decode_the_documented_big_endian_layouts() {
    let dbc = load_dbc();
    // READ_SG response part 1 (op 0x0, DLC 8): status u16, SG0, SG2, SG4 as big-endian i16.
    expect(
        &dbc,
        0x200,
        &[0x80, 0x00, 0x01, 0x02, 0xFF, 0xFE, 0x80, 0x00],
        &[
            ("STATUS", 32768.0),
            ("SG0", 258.0),
            ("SG2", -2.0),
            ("SG4", -32768.0),
        ],
    );
    // READ_SG response part 2 (op 0x1, DLC 6): SG1, SG3, SG5.
    expect(
        &dbc,
        0x201,
        &[0x7F, 0xFF, 0x00, 0x01, 0xFF, 0xFF],
        &[("SG1", 32767.0), ("SG3", 1.0), ("SG5", -1.0)],
    );
    // READ_MATRIX responses (ops 0x2-0x4): float32 big-endian column pairs.
    expect(
        &dbc,
        0x202,
        &[0x3F, 0x80, 0x00, 0x00, 0xC0, 0x00, 0x00, 0x00],
        &[("C0", 1.0), ("C1", -2.0)],
    );
    expect(
        &dbc,
        0x203,
        &[0x3E, 0x80, 0x00, 0x00, 0x42, 0xC8, 0x00, 0x00],
        &[("C2", 0.25), ("C3", 100.0)],
    );
    expect(
        &dbc,
        0x204,
        &[0xBF, 0xC0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00],
        &[("C4", -1.5), ("C5", 0.0)],
    );
    // READ_SERIAL_NUMBER (op 0x5): 8 ASCII characters.
    let serial = b"FT123456";
    let want: Vec<(String, f64)> = (0..8)
        .map(|i| (format!("SERIAL_{i}"), f64::from(serial[i])))
        .collect();
    let want_ref: Vec<(&str, f64)> = want.iter().map(|(n, v)| (n.as_str(), *v)).collect();
    expect(&dbc, 0x205, serial, &want_ref);
    // SET_ACTIVE_CALIBRATION echo (op 0x6, DLC 1).
    expect(&dbc, 0x206, &[0x03], &[("CALIBRATION", 3.0)]);
    // READ_COUNTS_PER_UNIT (op 0x7): u32 counts/force, u32 counts/torque.
    expect(
        &dbc,
        0x207,
        &[0x00, 0x0F, 0x42, 0x40, 0x00, 0x00, 0x03, 0xE8],
        &[
            ("COUNTS_PER_FORCE", 1_000_000.0),
            ("COUNTS_PER_TORQUE", 1000.0),
        ],
    );
    // READ_UNIT_CODES (op 0x8, DLC 2) and READ_ADC_VOLTAGES (op 0x9, DLC 2).
    expect(
        &dbc,
        0x208,
        &[0x02, 0x03],
        &[("FORCE_UNIT", 2.0), ("TORQUE_UNIT", 3.0)],
    );
    expect(&dbc, 0x209, &[0x12, 0x34], &[("ADC_VOLTAGE", 4660.0)]);
    // RESET (op 0xC): request only, DLC 0, no signals.
    expect(&dbc, 0x20C, &[], &[]);
    expect(&dbc, 0x20D, &[0x7F], &[("NEW_BASE_ID", 127.0)]);
    expect(&dbc, 0x20E, &[0x03], &[("BAUD_DIVISOR", 3.0)]);
    // READ_FIRMWARE_VERSION (op 0xF, DLC 4): major u8, minor u8, build u16.
    expect(
        &dbc,
        0x20F,
        &[0x02, 0x01, 0x01, 0x05],
        &[("MAJOR", 2.0), ("MINOR", 1.0), ("BUILD", 261.0)],
    );
}

#[test]
fn netcanoem_ids_are_base_0x20_shifted_by_four_plus_opcode_and_shared_ids_are_documented() {
    let dbc = load_dbc();
    let netcan: Vec<&Message> = dbc
        .messages
        .iter()
        .filter(|m| m.name.starts_with("NETCANOEM_"))
        .collect();
    assert!(netcan.len() >= 12);
    for m in &netcan {
        let MessageId::Standard(id) = m.id else {
            panic!("{} extended", m.name)
        };
        assert_eq!(id >> 4, 0x20, "{} base id", m.name);
    }
    let comment = |id: u16| {
        dbc.comments
            .iter()
            .find_map(|c| match c {
                Comment::Message { id: i, comment } if *i == MessageId::Standard(id) => {
                    Some(comment.clone())
                }
                _ => None,
            })
            .unwrap_or_default()
    };
    // Request and response of READ_SG share 0x200 and differ by DLC: the DBC must say so.
    let c = comment(0x200);
    assert!(c.contains("DLC 0") && c.contains("DLC 8"), "{c}");
    for id in [0x202u16, 0x205, 0x207, 0x20F] {
        let c = comment(id);
        assert!(c.contains("REQUEST uses this same id"), "{id:#05X}: {c}");
    }
    // Matrix cells are floats.
    for (id, names) in [
        (0x202u16, ["C0", "C1"]),
        (0x203, ["C2", "C3"]),
        (0x204, ["C4", "C5"]),
    ] {
        for n in names {
            let s = dbc.signal_by_name(MessageId::Standard(id), n).unwrap();
            assert!(is_float32(&dbc, id, s), "{n} is float32");
        }
    }
}

/// The NETCANOEM codec's own frames, decoded with the DBC, give back what was encoded: the DBC
/// and `netcanoem.rs` describe the same bytes.
#[test]
fn dbc_decodes_what_the_netcanoem_codec_encodes() {
    let dbc = load_dbc();
    let base = 0x20;
    let decode = |f: &CanFrame| decode_all(&dbc, f.standard_id().unwrap(), f.data());
    let mut rng = firmware_sim::Rng::seed_from_u64(11);
    for _ in 0..200 {
        let mut g = [0i16; 6];
        for v in &mut g {
            *v = (rng.next_u64() & 0xFFFF) as u16 as i16;
        }
        let status = (rng.next_u64() & 0xFFFF) as u16;
        let [a, b] = netcanoem::SgReading { status, gauges: g }.to_frames(base);
        let da = decode(&a);
        let db = decode(&b);
        assert_eq!(da["STATUS"], f64::from(status));
        for (i, name) in ["SG0", "SG2", "SG4"].iter().enumerate() {
            assert_eq!(da[*name], f64::from(g[2 * i]), "{name}");
        }
        for (i, name) in ["SG1", "SG3", "SG5"].iter().enumerate() {
            assert_eq!(db[*name], f64::from(g[2 * i + 1]), "{name}");
        }
        let c = [
            rng.uniform_range(-1e4, 1e4) as f32,
            rng.uniform_range(-1e4, 1e4) as f32,
        ];
        for part in 0..3u8 {
            let f = netcanoem::Response::MatrixPart {
                part,
                coefficients: c,
            }
            .to_frame(base);
            let d = decode(&f);
            let (n0, n1) = (format!("C{}", 2 * part), format!("C{}", 2 * part + 1));
            assert_eq!(d[&n0], f64::from(c[0]), "{n0}");
            assert_eq!(d[&n1], f64::from(c[1]), "{n1}");
        }
        let cpf = (rng.next_u64() & 0xFFFF_FFFF) as u32;
        let cpt = (rng.next_u64() & 0xFFFF_FFFF) as u32;
        let f = netcanoem::Response::CountsPerUnit {
            counts_per_force: cpf,
            counts_per_torque: cpt,
        }
        .to_frame(base);
        let d = decode(&f);
        assert_eq!(
            (d["COUNTS_PER_FORCE"], d["COUNTS_PER_TORQUE"]),
            (f64::from(cpf), f64::from(cpt))
        );
        let build = (rng.next_u64() & 0xFFFF) as u16;
        let f = netcanoem::Response::FirmwareVersion {
            major: 3,
            minor: 7,
            build,
        }
        .to_frame(base);
        let d = decode(&f);
        assert_eq!(
            (d["MAJOR"], d["MINOR"], d["BUILD"]),
            (3.0, 7.0, f64::from(build))
        );
    }
}
