//! JSON Schemas of the channels (schema encoding `jsonschema`).
//!
//! Only plain `type`s are used (object, array, number, integer, boolean, string): that is
//! what Foxglove's JSON Schema reader understands for message-path completion. Non-finite
//! floats are written as `null`, which the schemas mention in their descriptions.

use serde_json::{Value, json};

use super::encode::JOINT_NAMES;
use super::payload::{EventKind, Topic};

fn num(desc: &str) -> Value {
    json!({"type": "number", "description": desc})
}

fn int(desc: &str) -> Value {
    json!({"type": "integer", "description": desc})
}

fn vec3(desc: &str, unit: &str) -> Value {
    json!({
        "type": "object",
        "description": desc,
        "properties": {
            "x": num(unit), "y": num(unit), "z": num(unit),
        },
        "required": ["x", "y", "z"],
    })
}

fn time() -> Value {
    json!({
        "type": "object",
        "description": "Simulated time since the start of the run",
        "properties": {
            "sec": {"type": "integer", "minimum": 0, "description": "whole seconds"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999,
                     "description": "nanoseconds within the second"},
        },
        "required": ["sec", "nsec"],
    })
}

fn frame_id(desc: &str) -> Value {
    json!({"type": "string", "description": desc})
}

fn object(title: &str, desc: &str, properties: Value) -> Value {
    let required: Vec<Value> = properties
        .as_object()
        .map(|m| m.keys().map(|k| Value::String(k.clone())).collect())
        .unwrap_or_default();
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": desc,
        "type": "object",
        "properties": properties,
        "required": required,
    })
}

/// The schema name and JSON Schema text of a topic.
pub(crate) fn schema_for(topic: Topic) -> (&'static str, Vec<u8>) {
    // Exhaustive: a new topic must be given a schema here.
    let (name, schema) = match topic {
        Topic::FtMeasured
        | Topic::FtTrue
        | Topic::CmdTwist
        | Topic::ToolTwist
        | Topic::ToolPose
        | Topic::JointState
        | Topic::PolicyTerms
        | Topic::Contact
        | Topic::ContactEstimate => state_schema(topic),
        Topic::Timing
        | Topic::CanRx
        | Topic::CanTx
        | Topic::Events
        | Topic::Stats
        | Topic::Faults => run_schema(topic),
    };
    // Serialising a Value into a Vec cannot fail.
    (name, serde_json::to_vec(&schema).unwrap_or_default())
}

/// The schemas of the run's state: wrenches, twists, pose, joints, policy terms, contact.
fn state_schema(topic: Topic) -> (&'static str, Value) {
    match topic {
        Topic::FtMeasured | Topic::FtTrue => (
            "hilbench.WrenchStamped",
            object(
                "hilbench.WrenchStamped",
                "Wrench exerted by the environment on the tool, in the F/T sensor frame, \
                 moments about the sensor origin. Non-finite values are null.",
                json!({
                    "timestamp": time(),
                    "frame_id": frame_id("always \"ft_sensor\""),
                    "force": vec3("force", "N"),
                    "torque": vec3("moment about the sensor origin", "N m"),
                }),
            ),
        ),
        Topic::CmdTwist => (
            "hilbench.TwistStamped",
            object(
                "hilbench.TwistStamped",
                "Commanded twist. Non-finite values are null.",
                json!({
                    "timestamp": time(),
                    "frame_id": frame_id("frame of both vectors: \"tool\" or \"base\""),
                    "linear": vec3("linear velocity", "m/s"),
                    "angular": vec3("angular velocity", "rad/s"),
                }),
            ),
        ),
        Topic::ToolTwist => (
            "hilbench.TwistStamped",
            object(
                "hilbench.TwistStamped",
                "Executed tool twist: J(q) qdot of the joint angles and velocities the arm \
                 reported, in the frame /cmd/twist is commanded in. Non-finite values are null.",
                json!({
                    "timestamp": time(),
                    "frame_id": frame_id("frame of both vectors: \"tool\" or \"base\""),
                    "linear": vec3("linear velocity", "m/s"),
                    "angular": vec3("angular velocity", "rad/s"),
                }),
            ),
        ),
        Topic::ToolPose => (
            "foxglove.PoseInFrame",
            object(
                "foxglove.PoseInFrame",
                "Tool pose in the parent frame (foxglove.PoseInFrame shape)",
                json!({
                    "timestamp": time(),
                    "frame_id": frame_id("parent frame, normally \"base\""),
                    "pose": {
                        "type": "object",
                        "properties": {
                            "position": vec3("tool origin", "m"),
                            "orientation": {
                                "type": "object",
                                "description": "unit quaternion",
                                "properties": {
                                    "x": num("-"), "y": num("-"), "z": num("-"), "w": num("-"),
                                },
                                "required": ["x", "y", "z", "w"],
                            },
                        },
                        "required": ["position", "orientation"],
                    },
                }),
            ),
        ),
        Topic::JointState => (
            "hilbench.JointState",
            object(
                "hilbench.JointState",
                "Arm joint state, joint 1 (base) first",
                json!({
                    "timestamp": time(),
                    "name": {"type": "array", "items": {"type": "string"},
                             "description": JOINT_NAMES.join(", ")},
                    "position": {"type": "array", "items": num("rad"),
                                 "minItems": 6, "maxItems": 6},
                    "velocity": {"type": "array", "items": num("rad/s"),
                                 "minItems": 6, "maxItems": 6},
                }),
            ),
        ),
        Topic::PolicyTerms => policy_terms_schema(),
        Topic::Contact | Topic::ContactEstimate => (
            "hilbench.Contact",
            object(
                "hilbench.Contact",
                "Contact state: ground truth on /truth/contact, a controller's estimate on /estimate/contact",
                json!({
                    "timestamp": time(),
                    "in_contact": {"type": "boolean"},
                    "depth_m": num("penetration depth (m)"),
                    "misalignment_rad": num("approach axis vs surface normal (rad)"),
                }),
            ),
        ),
        // Not reached: `schema_for` sends every topic to its group.
        _ => ("hilbench.Unknown", json!({})),
    }
}

/// The schema of the policy's terms.
fn policy_terms_schema() -> (&'static str, Value) {
    (
        "hilbench.PolicyTerms",
        object(
            "hilbench.PolicyTerms",
            "Intermediate terms of the grasping policy (eq. 22), tool frame",
            json!({
                "timestamp": time(),
                "gate": num("gate on the y force term, 1 - alpha tanh(F_ye) (-)"),
                "force_error_y_n": num("F_ye - F_dye (N)"),
                "force_error_z_n": num("F_ze - F_dze (N)"),
                "tau_x_nm": num("moment about tool x (N m)"),
                "tau_y_nm": num("moment about tool y (N m)"),
                "wrench": {
                    "type": "object",
                    "description": "policy wrench F_e^e",
                    "properties": {
                        "force": vec3("force", "N"),
                        "torque": vec3("moment", "N m"),
                    },
                    "required": ["force", "torque"],
                },
                "twist": {
                    "type": "object",
                    "description": "twist requested by the policy",
                    "properties": {
                        "linear": vec3("linear velocity", "m/s"),
                        "angular": vec3("angular velocity", "rad/s"),
                    },
                    "required": ["linear", "angular"],
                },
            }),
        ),
    )
}

/// The schemas of how the run went: timing, CAN frames, events and the recorder's counters.
fn run_schema(topic: Topic) -> (&'static str, Value) {
    match topic {
        Topic::Timing => (
            "hilbench.ExecTiming",
            object(
                "hilbench.ExecTiming",
                "Executor timing of one tick",
                json!({
                    "timestamp": time(),
                    "tick": int("tick number from 0"),
                    "wake_latency_ns": int("actual wake-up minus deadline (ns)"),
                    "task_exec_ns": {"type": "array", "items": int("ns"),
                                     "description": "per-task execution time, schedule order"},
                    "overrun": {"type": "boolean"},
                }),
            ),
        ),
        Topic::CanRx | Topic::CanTx => (
            "hilbench.CanFrame",
            object(
                "hilbench.CanFrame",
                "One classic CAN frame; timestamp is the frame's own bus timestamp",
                json!({
                    "timestamp": time(),
                    "bus": int("bus index"),
                    "direction": {"type": "string", "enum": ["rx", "tx"]},
                    "id": int("raw identifier, 11 or 29 bits"),
                    "extended": {"type": "boolean"},
                    "rtr": {"type": "boolean"},
                    "dlc": int("data length code 0..8"),
                    "data": {"type": "array", "items": int("byte 0..255"), "maxItems": 8},
                    "data_hex": {"type": "string", "description": "payload as upper-case hex"},
                }),
            ),
        ),
        Topic::Events => {
            let kinds: Vec<&str> = EventKind::ALL.iter().map(|k| k.as_str()).collect();
            (
                "hilbench.Event",
                object(
                    "hilbench.Event",
                    "A discrete event",
                    json!({
                        "timestamp": time(),
                        "kind": {"type": "string", "enum": kinds},
                        "code": int("kind-specific code"),
                        "value": num("kind-specific value"),
                        "detail": {"type": "string"},
                    }),
                ),
            )
        }
        Topic::Faults => {
            let kinds: Vec<&str> = firmware_sim::fault::FaultKind::ALL
                .iter()
                .map(|k| k.as_str())
                .collect();
            (
                "hilbench.Fault",
                object(
                    "hilbench.Fault",
                    "An injected fault began or ended (the scenario's [[faults]] entry `index`)",
                    json!({
                        "timestamp": time(),
                        "index": int("position in the scenario's [[faults]], from 1"),
                        "kind": {"type": "string", "enum": kinds},
                        "phase": {"type": "string", "enum": ["start", "end"]},
                        "affected": int("frames (or bytes) the fault had hit by then"),
                    }),
                ),
            )
        }
        Topic::Stats => {
            let mut counts = serde_json::Map::new();
            for t in Topic::ALL {
                if t != Topic::Stats {
                    counts.insert(t.key().to_string(), int(t.name()));
                }
            }
            (
                "hilbench.RecorderStats",
                object(
                    "hilbench.RecorderStats",
                    "The recorder's counters, written once at the end",
                    json!({
                        "timestamp": time(),
                        "dropped_records": int("records dropped because the ring was full"),
                        "records_written": int("messages written before this one"),
                        "messages": {"type": "object", "properties": counts},
                    }),
                ),
            )
        }
        // Not reached: `schema_for` sends every topic to its group.
        _ => ("hilbench.Unknown", json!({})),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_is_an_object_schema_with_timestamp() {
        for t in Topic::ALL {
            let (name, bytes) = schema_for(t);
            let v: Value = serde_json::from_slice(&bytes).expect("schema JSON");
            assert_eq!(v["type"], "object", "{name}");
            assert_eq!(v["title"], name);
            assert!(v["properties"]["timestamp"].is_object(), "{name}");
        }
    }
}
