//! Hand-written JSON encoding of records into a reused buffer.
//!
//! Numbers go through serde_json's formatter (ryu for floats, itoa for integers), so a float
//! reads back bit-exactly. JSON has no NaN or infinity: a non-finite float is written as
//! `null`. Keys are fixed ASCII identifiers and are written without escaping; the only
//! caller-supplied text (an event's `detail`) is escaped.

use firmware_sim::util::time::SimTime;
use serde_json::ser::{CompactFormatter, Formatter};

use super::payload::{
    CanRecord, ContactRecord, EventRecord, JointStateRecord, PolicyTermsRecord, PoseRecord, Record,
    TimingRecord, Topic, TwistRecord, WrenchRecord,
};

/// Joint names written with `/arm/joint_state`, joint 1 (base) first.
pub(crate) const JOINT_NAMES: [&str; 6] = [
    "joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6",
];

/// The recorder's own counters, written once to `/stats`.
pub(crate) struct StatsPayload<'a> {
    pub(crate) dropped_records: u64,
    pub(crate) records_written: u64,
    pub(crate) per_topic: &'a [u64; Topic::COUNT],
}

/// Appends JSON to a buffer it never shrinks.
pub(crate) struct JsonBuf {
    buf: Vec<u8>,
}

impl JsonBuf {
    pub(crate) fn with_capacity(n: usize) -> Self {
        JsonBuf {
            buf: Vec::with_capacity(n),
        }
    }

    pub(crate) fn as_bytes(&self) -> &[u8] {
        &self.buf
    }

    #[inline]
    fn raw(&mut self, s: &str) {
        self.buf.extend_from_slice(s.as_bytes());
    }

    #[inline]
    fn f64(&mut self, v: f64) {
        if v.is_finite() {
            // Writing into a Vec cannot fail.
            let _ = CompactFormatter.write_f64(&mut self.buf, v);
        } else {
            self.raw("null");
        }
    }

    #[inline]
    fn u64(&mut self, v: u64) {
        let _ = CompactFormatter.write_u64(&mut self.buf, v);
    }

    #[inline]
    fn i64(&mut self, v: i64) {
        let _ = CompactFormatter.write_i64(&mut self.buf, v);
    }

    #[inline]
    fn bool(&mut self, v: bool) {
        self.raw(if v { "true" } else { "false" });
    }

    /// A quoted, escaped string.
    fn string(&mut self, s: &str) {
        self.buf.push(b'"');
        for &b in s.as_bytes() {
            match b {
                b'"' => self.raw("\\\""),
                b'\\' => self.raw("\\\\"),
                b'\n' => self.raw("\\n"),
                b'\r' => self.raw("\\r"),
                b'\t' => self.raw("\\t"),
                0x00..=0x1f => {
                    const HEX: &[u8; 16] = b"0123456789abcdef";
                    self.raw("\\u00");
                    self.buf.push(HEX[usize::from(b >> 4)]);
                    self.buf.push(HEX[usize::from(b & 0xf)]);
                }
                // UTF-8 continuation and lead bytes pass through: `s` is valid UTF-8.
                _ => self.buf.push(b),
            }
        }
        self.buf.push(b'"');
    }

    fn vec3(&mut self, v: &[f64; 3]) {
        self.raw("{\"x\":");
        self.f64(v[0]);
        self.raw(",\"y\":");
        self.f64(v[1]);
        self.raw(",\"z\":");
        self.f64(v[2]);
        self.buf.push(b'}');
    }

    fn f64_array(&mut self, v: &[f64]) {
        self.buf.push(b'[');
        for (i, x) in v.iter().enumerate() {
            if i > 0 {
                self.buf.push(b',');
            }
            self.f64(*x);
        }
        self.buf.push(b']');
    }

    /// Opens the object with `"timestamp":{"sec":..,"nsec":..}`.
    fn open_stamped(&mut self, t: SimTime) {
        let ns = t.as_nanos();
        self.raw("{\"timestamp\":{\"sec\":");
        self.u64(ns / 1_000_000_000);
        self.raw(",\"nsec\":");
        self.u64(ns % 1_000_000_000);
        self.buf.push(b'}');
    }

    /// Replaces the buffer's content with the JSON of `record` at `time`.
    pub(crate) fn encode(&mut self, time: SimTime, record: &Record) {
        self.buf.clear();
        match record {
            Record::FtMeasured(w) | Record::FtTrue(w) => self.wrench(time, w),
            Record::CmdTwist(t) | Record::ToolTwist(t) => self.twist(time, t),
            Record::ToolPose(p) => self.pose(time, p),
            Record::JointState(j) => self.joint_state(time, j),
            Record::PolicyTerms(p) => self.policy_terms(time, p),
            Record::Contact(c) | Record::ContactEstimate(c) => self.contact(time, c),
            Record::Timing(t) => self.timing(time, t),
            Record::CanRx(c) => self.can(c, "rx"),
            Record::CanTx(c) => self.can(c, "tx"),
            Record::Event(e) => self.event(time, e),
            Record::Fault(f) => self.fault(time, f),
        }
    }

    fn wrench(&mut self, time: SimTime, w: &WrenchRecord) {
        self.open_stamped(time);
        self.raw(",\"frame_id\":\"ft_sensor\",\"force\":");
        self.vec3(&w.force_n);
        self.raw(",\"torque\":");
        self.vec3(&w.torque_nm);
        self.buf.push(b'}');
    }

    fn twist(&mut self, time: SimTime, t: &TwistRecord) {
        self.open_stamped(time);
        self.raw(",\"frame_id\":");
        self.string(t.frame.as_str());
        self.raw(",\"linear\":");
        self.vec3(&t.linear_mps);
        self.raw(",\"angular\":");
        self.vec3(&t.angular_radps);
        self.buf.push(b'}');
    }

    fn pose(&mut self, time: SimTime, p: &PoseRecord) {
        self.open_stamped(time);
        self.raw(",\"frame_id\":");
        self.string(p.frame.as_str());
        self.raw(",\"pose\":{\"position\":");
        self.vec3(&p.position_m);
        let [x, y, z, w] = p.orientation_xyzw;
        self.raw(",\"orientation\":{\"x\":");
        self.f64(x);
        self.raw(",\"y\":");
        self.f64(y);
        self.raw(",\"z\":");
        self.f64(z);
        self.raw(",\"w\":");
        self.f64(w);
        self.raw("}}}");
    }

    fn joint_state(&mut self, time: SimTime, j: &JointStateRecord) {
        self.open_stamped(time);
        self.raw(
            ",\"name\":[\"joint_1\",\"joint_2\",\"joint_3\",\"joint_4\",\"joint_5\",\"joint_6\"]",
        );
        self.raw(",\"position\":");
        self.f64_array(&j.position_rad);
        self.raw(",\"velocity\":");
        self.f64_array(&j.velocity_radps);
        self.buf.push(b'}');
    }

    fn policy_terms(&mut self, time: SimTime, p: &PolicyTermsRecord) {
        self.open_stamped(time);
        self.raw(",\"gate\":");
        self.f64(p.gate);
        self.raw(",\"force_error_y_n\":");
        self.f64(p.force_error_y_n);
        self.raw(",\"force_error_z_n\":");
        self.f64(p.force_error_z_n);
        self.raw(",\"tau_x_nm\":");
        self.f64(p.tau_x_nm);
        self.raw(",\"tau_y_nm\":");
        self.f64(p.tau_y_nm);
        self.raw(",\"wrench\":{\"force\":");
        self.vec3(&p.wrench_force_n);
        self.raw(",\"torque\":");
        self.vec3(&p.wrench_torque_nm);
        self.raw("},\"twist\":{\"linear\":");
        self.vec3(&p.twist_linear_mps);
        self.raw(",\"angular\":");
        self.vec3(&p.twist_angular_radps);
        self.raw("}}");
    }

    fn contact(&mut self, time: SimTime, c: &ContactRecord) {
        self.open_stamped(time);
        self.raw(",\"in_contact\":");
        self.bool(c.in_contact);
        self.raw(",\"depth_m\":");
        self.f64(c.depth_m);
        self.raw(",\"misalignment_rad\":");
        self.f64(c.misalignment_rad);
        self.buf.push(b'}');
    }

    fn timing(&mut self, time: SimTime, t: &TimingRecord) {
        self.open_stamped(time);
        self.raw(",\"tick\":");
        self.u64(t.tick);
        self.raw(",\"wake_latency_ns\":");
        self.i64(t.wake_latency_ns);
        self.raw(",\"task_exec_ns\":[");
        for (i, ns) in t.tasks().iter().enumerate() {
            if i > 0 {
                self.buf.push(b',');
            }
            self.u64(*ns);
        }
        self.raw("],\"overrun\":");
        self.bool(t.overrun);
        self.buf.push(b'}');
    }

    fn can(&mut self, c: &CanRecord, direction: &str) {
        const HEX: &[u8; 16] = b"0123456789ABCDEF";
        let f = &c.frame;
        self.open_stamped(c.timestamp);
        self.raw(",\"bus\":");
        self.u64(u64::from(c.bus));
        self.raw(",\"direction\":\"");
        self.raw(direction);
        self.raw("\",\"id\":");
        self.u64(u64::from(f.raw_id()));
        self.raw(",\"extended\":");
        self.bool(f.is_extended());
        self.raw(",\"rtr\":");
        self.bool(f.is_remote());
        self.raw(",\"dlc\":");
        self.u64(f.dlc() as u64);
        self.raw(",\"data\":[");
        for (i, b) in f.data().iter().enumerate() {
            if i > 0 {
                self.buf.push(b',');
            }
            self.u64(u64::from(*b));
        }
        self.raw("],\"data_hex\":\"");
        for b in f.data() {
            self.buf.push(HEX[usize::from(b >> 4)]);
            self.buf.push(HEX[usize::from(b & 0xf)]);
        }
        self.raw("\"}");
    }

    fn event(&mut self, time: SimTime, e: &EventRecord) {
        self.open_stamped(time);
        self.raw(",\"kind\":\"");
        self.raw(e.kind.as_str());
        self.raw("\",\"code\":");
        self.u64(u64::from(e.code));
        self.raw(",\"value\":");
        self.f64(e.value);
        self.raw(",\"detail\":");
        self.string(e.detail);
        self.buf.push(b'}');
    }

    fn fault(&mut self, time: SimTime, f: &super::payload::FaultRecord) {
        self.open_stamped(time);
        self.raw(",\"index\":");
        self.u64(u64::from(f.index));
        self.raw(",\"kind\":");
        self.string(f.kind);
        self.raw(",\"phase\":");
        self.string(f.phase);
        self.raw(",\"affected\":");
        self.u64(f.affected);
        self.buf.push(b'}');
    }

    /// Replaces the buffer's content with the `/stats` message.
    pub(crate) fn encode_stats(&mut self, time: SimTime, s: &StatsPayload<'_>) {
        self.buf.clear();
        self.open_stamped(time);
        self.raw(",\"dropped_records\":");
        self.u64(s.dropped_records);
        self.raw(",\"records_written\":");
        self.u64(s.records_written);
        self.raw(",\"messages\":{");
        let mut first = true;
        for t in Topic::ALL {
            if t == Topic::Stats {
                continue;
            }
            if !first {
                self.buf.push(b',');
            }
            first = false;
            self.buf.push(b'"');
            self.raw(t.key());
            self.raw("\":");
            self.u64(s.per_topic[t.index()]);
        }
        self.raw("}}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::record::payload::EventKind;
    use crate::record::payload::FrameId;
    use firmware_sim::util::frame::CanFrame;
    use serde_json::{Value, json};

    fn enc(t: SimTime, r: Record) -> Value {
        let mut b = JsonBuf::with_capacity(64);
        b.encode(t, &r);
        serde_json::from_slice(b.as_bytes()).unwrap_or_else(|e| {
            panic!(
                "invalid JSON {e}: {}",
                String::from_utf8_lossy(b.as_bytes())
            )
        })
    }

    #[test]
    fn wrench_encodes_foxglove_vector_fields_and_stamp() {
        let v = enc(
            SimTime(1_500_000_123),
            Record::FtMeasured(WrenchRecord {
                force_n: [1.0, -2.5, -10.0],
                torque_nm: [0.1, 0.2, 0.3],
            }),
        );
        assert_eq!(
            v,
            json!({"timestamp":{"sec":1,"nsec":500_000_123},"frame_id":"ft_sensor",
                "force":{"x":1.0,"y":-2.5,"z":-10.0},"torque":{"x":0.1,"y":0.2,"z":0.3}})
        );
    }

    #[test]
    fn non_finite_floats_become_null() {
        let v = enc(
            SimTime(0),
            Record::Contact(ContactRecord {
                in_contact: true,
                depth_m: f64::NAN,
                misalignment_rad: f64::NEG_INFINITY,
            }),
        );
        assert_eq!(v["depth_m"], Value::Null);
        assert_eq!(v["misalignment_rad"], Value::Null);
        assert_eq!(v["in_contact"], Value::Bool(true));
    }

    #[test]
    fn floats_round_trip_bit_exactly() {
        let x = [0.1 + 0.2, -1e-300, 6.02214076e23];
        let v = enc(
            SimTime(0),
            Record::CmdTwist(TwistRecord {
                linear_mps: x,
                angular_radps: [0.0, -0.0, f64::MIN_POSITIVE],
                frame: FrameId::Tool,
            }),
        );
        assert_eq!(v["linear"]["x"].as_f64(), Some(x[0]));
        assert_eq!(v["linear"]["y"].as_f64(), Some(x[1]));
        assert_eq!(v["linear"]["z"].as_f64(), Some(x[2]));
        assert_eq!(v["angular"]["z"].as_f64(), Some(f64::MIN_POSITIVE));
        assert_eq!(v["frame_id"], "tool");
    }

    #[test]
    fn can_frame_encodes_id_flags_bytes_and_hex() {
        let frame = CanFrame::standard(0x201, &[0xDE, 0xAD, 0x00, 0x7F]).unwrap();
        let v = enc(
            SimTime(5),
            Record::CanTx(CanRecord {
                frame,
                bus: 1,
                timestamp: SimTime(2_000_000_001),
            }),
        );
        assert_eq!(
            v,
            json!({"timestamp":{"sec":2,"nsec":1},"bus":1,"direction":"tx","id":0x201,
                "extended":false,"rtr":false,"dlc":4,"data":[0xDE,0xAD,0,0x7F],"data_hex":"DEAD007F"})
        );
        let remote = CanFrame::new_remote(
            firmware_sim::util::frame::ExtendedId::new(0x1234_5678).unwrap(),
            3,
        )
        .unwrap();
        let v = enc(
            SimTime(5),
            Record::CanRx(CanRecord {
                frame: remote,
                bus: 0,
                timestamp: SimTime(5),
            }),
        );
        assert_eq!(v["extended"], true);
        assert_eq!(v["rtr"], true);
        assert_eq!(v["dlc"], 3);
        assert_eq!(v["data"], json!([]));
        assert_eq!(v["id"], 0x1234_5678);
    }

    #[test]
    fn event_detail_is_escaped() {
        let v = enc(
            SimTime(0),
            Record::Event(EventRecord {
                kind: EventKind::Fault,
                code: 7,
                value: 1.5,
                detail: "bad \"crc\"\\\n\u{1}é",
            }),
        );
        assert_eq!(v["detail"], "bad \"crc\"\\\n\u{1}é");
        assert_eq!(v["kind"], "fault");
        assert_eq!(v["code"], 7);
    }

    #[test]
    fn timing_writes_only_valid_tasks() {
        let v = enc(
            SimTime(0),
            Record::Timing(TimingRecord::new(42, -17, &[100, 200, 300], true)),
        );
        assert_eq!(v["task_exec_ns"], json!([100, 200, 300]));
        assert_eq!(v["wake_latency_ns"], -17);
        assert_eq!(v["tick"], 42);
        assert_eq!(v["overrun"], true);
    }

    #[test]
    fn pose_and_joint_state_and_policy_have_expected_shape() {
        let p = enc(SimTime(0), Record::ToolPose(PoseRecord::default()));
        assert_eq!(p["pose"]["orientation"]["w"], 1.0);
        assert_eq!(p["frame_id"], "base");
        let j = enc(
            SimTime(0),
            Record::JointState(JointStateRecord {
                position_rad: [1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
                velocity_radps: [0.5; 6],
            }),
        );
        assert_eq!(j["position"][5], 6.0);
        assert_eq!(j["name"], json!(JOINT_NAMES));
        let t = enc(
            SimTime(0),
            Record::PolicyTerms(PolicyTermsRecord {
                gate: 0.25,
                twist_angular_radps: [0.0, 0.3, 0.0],
                ..Default::default()
            }),
        );
        assert_eq!(t["gate"], 0.25);
        assert_eq!(t["twist"]["angular"]["y"], 0.3);
        assert_eq!(t["wrench"]["force"]["z"], 0.0);
    }

    /// serde_json's default parser may be off by an ulp on long mantissas, so compare
    /// loosely here and check exactness on the number text with Rust's own parser.
    fn close_or_null(v: &Value, x: f64) -> bool {
        if x.is_finite() {
            v.as_f64()
                .is_some_and(|y| y == x || (y - x).abs() <= x.abs() * 4.0 * f64::EPSILON)
        } else {
            v.is_null()
        }
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(128))]

        #[test]
        fn finite_float_text_parses_back_bit_exactly(x in proptest::num::f64::ANY) {
            let mut b = JsonBuf::with_capacity(32);
            b.f64(x);
            let text = std::str::from_utf8(b.as_bytes()).expect("utf8");
            if x.is_finite() {
                let y: f64 = text.parse().expect("number text");
                proptest::prop_assert_eq!(y.to_bits(), x.to_bits(), "{}", text);
            } else {
                proptest::prop_assert_eq!(text, "null");
            }
        }

        #[test]
        fn any_floats_and_text_encode_to_valid_json_that_round_trips(
            f in proptest::array::uniform6(proptest::num::f64::ANY),
            detail in ".{0,24}",
            code in proptest::num::u32::ANY,
        ) {
            let v = enc(SimTime(u64::MAX), Record::FtTrue(WrenchRecord {
                force_n: [f[0], f[1], f[2]],
                torque_nm: [f[3], f[4], f[5]],
            }));
            for (axis, i) in [("x", 0), ("y", 1), ("z", 2)] {
                proptest::prop_assert!(close_or_null(&v["force"][axis], f[i]));
                proptest::prop_assert!(close_or_null(&v["torque"][axis], f[i + 3]));
            }
            proptest::prop_assert_eq!(&v["timestamp"]["sec"], u64::MAX / 1_000_000_000);
            // Event text is escaped correctly for any string (leaked: tests only).
            let detail: &'static str = Box::leak(detail.into_boxed_str());
            let e = enc(SimTime(0), Record::Event(EventRecord {
                kind: EventKind::Note, code, value: f[0], detail,
            }));
            proptest::prop_assert_eq!(e["detail"].as_str(), Some(detail));
            proptest::prop_assert_eq!(e["code"].as_u64(), Some(u64::from(code)));
        }
    }
}
