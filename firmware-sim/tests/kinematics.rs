//! The Mico chain against independent references: Kinova's Denavit-Hartenberg table, finite
//! differences, known poses; URDF loading errors; damped least squares on the real Jacobian.

use std::f64::consts::PI;

use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use proptest::prelude::*;

use firmware_sim::arm::chain;
use firmware_sim::arm::kinematics::{self, Kinematics};

const DEG: f64 = PI / 180.0;

/// Kinova's own Mico model: classic DH, `A_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)` with
/// `theta_i = sign_i q_i + offset_i`, written out from the published table independently of the
/// URDF (link lengths D1..D6, lateral offset e2, 60 deg wrist).
fn kinova_dh_fk(q: &Vector6<f64>) -> Isometry3<f64> {
    let (d1, d2, d3, d4, d5, d6, e2) = (0.2755, 0.29, 0.1233, 0.0741, 0.0741, 0.160, 0.0070);
    let aa = 30.0 * DEG; // half the wrist angle
    let k = aa.sin() / (2.0 * aa).sin();
    // (a, d, alpha, theta)
    let rows = [
        (0.0, d1, PI / 2.0, -q[0]),
        (d2, 0.0, PI, q[1] - PI / 2.0),
        (0.0, -e2, PI / 2.0, q[2] + PI / 2.0),
        (0.0, -(d3 + k * d4), 2.0 * aa, q[3]),
        (0.0, -(k * d4 + k * d5), 2.0 * aa, q[4] - PI),
        (0.0, -(k * d5 + d6), PI, q[5] + PI / 2.0),
    ];
    rows.iter()
        .fold(Isometry3::identity(), |t, &(a, d, alpha, theta)| {
            t * Isometry3::rotation(Vector3::z() * theta)
                * Isometry3::translation(a, 0.0, d)
                * Isometry3::rotation(Vector3::x() * alpha)
        })
}

/// Any configuration the arm can take: continuous joints over two turns, 2 and 3 in their stops.
fn reachable_q() -> impl Strategy<Value = Vector6<f64>> {
    let turn = -2.0 * PI..2.0 * PI;
    (
        turn.clone(),
        50.0 * DEG..310.0 * DEG,
        35.0 * DEG..325.0 * DEG,
        turn.clone(),
        turn.clone(),
        turn,
    )
        .prop_map(|(a, b, c, d, e, f)| Vector6::new(a, b, c, d, e, f))
}

fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        a.rotation.angle_to(&b.rotation),
    )
}

/// Central finite differences of the FK: linear part from positions, angular part from the
/// rotation log of `R(q + h e_i) R(q - h e_i)^T`.
fn finite_difference_jacobian(chain: &chain::Chain, q: &Vector6<f64>, h: f64) -> Matrix6<f64> {
    let mut j = Matrix6::zeros();
    for i in 0..6 {
        let mut qp = *q;
        let mut qm = *q;
        qp[i] += h;
        qm[i] -= h;
        let (tp, tm) = (chain.fk(&qp), chain.fk(&qm));
        let v = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
        let w = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&v);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&w);
    }
    j
}

fn sigma_min(j: &Matrix6<f64>) -> f64 {
    j.svd(false, false).singular_values.min()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn fk_agrees_with_kinovas_dh_table(q in reachable_q()) {
        let chain = chain::Chain::mico();
        let (dp_m, dr_rad) = pose_error(&chain.fk(&q), &kinova_dh_fk(&q));
        prop_assert!(dp_m < 0.5e-3, "position differs by {dp_m} m at {q:?}");
        prop_assert!(dr_rad < 1e-3, "orientation differs by {dr_rad} rad at {q:?}");
    }

    #[test]
    fn dh_end_frame_and_urdf_tool_frame_have_identical_orientation(q in reachable_q()) {
        // The two models differ only in two small lengths, never in a rotation: no constant
        // frame offset is needed between the DH end frame and the URDF end_effector frame.
        let chain = chain::Chain::mico();
        let (_, dr_rad) = pose_error(&chain.fk(&q), &kinova_dh_fk(&q));
        prop_assert!(dr_rad < 1e-9, "orientation differs by {dr_rad} rad at {q:?}");
    }

    #[test]
    fn jacobian_matches_finite_differences_of_fk(q in reachable_q()) {
        let chain = chain::Chain::mico();
        let (pose, j) = chain.fk_jacobian(&q);
        let (dp_m, dr_rad) = pose_error(&pose, &chain.fk(&q));
        prop_assert!(dp_m < 1e-15 && dr_rad < 1e-12);
        let fd = finite_difference_jacobian(&chain, &q, 1e-6);
        let err = (j - fd).abs().max();
        prop_assert!(err < 1e-7, "max |J - J_fd| = {err} at {q:?}\nJ = {j}\nJ_fd = {fd}");
    }

    #[test]
    fn loading_arbitrary_text_returns_an_error_instead_of_panicking(text in ".{0,200}") {
        prop_assert!(chain::Chain::from_urdf_str(&text, "base", "end_effector").is_err());
    }

    #[test]
    fn loading_a_mangled_mico_urdf_never_panics(cut in 0usize..4000, junk in "[<>/\"= a-z0-9.]{0,12}") {
        let cut = cut.min(chain::MICO_URDF.len());
        let cut = (0..=cut).rev().find(|&i| chain::MICO_URDF.is_char_boundary(i)).unwrap_or(0);
        let text = format!("{}{}{}", &chain::MICO_URDF[..cut], junk, &chain::MICO_URDF[cut..]);
        // Ok or Err are both fine; the point is that it returns.
        let _ = chain::Chain::from_urdf_str(&text, chain::MICO_BASE_LINK, chain::MICO_TIP_LINK);
    }
}

#[test]
fn straight_up_configuration_puts_the_tool_almost_a_metre_above_the_base() {
    let chain = chain::Chain::mico();
    let q = Vector6::new(180.0, 180.0, 180.0, 0.0, 0.0, 0.0) * DEG;
    let pose = chain.fk(&q);
    let expect = Vector3::new(0.0, -0.0671, 0.977);
    let err = (pose.translation.vector - expect).norm();
    assert!(err < 1e-3, "tool at {:?}", pose.translation.vector);
    // tool +z points straight up in this pose
    let approach = pose.rotation * Vector3::z();
    assert!(
        (approach - Vector3::z()).norm() < 1e-9,
        "approach {approach:?}"
    );
}

#[test]
fn ready_configuration_points_the_tool_down_in_front_of_the_base() {
    let chain = chain::Chain::mico();
    let q = Vector6::from(chain::MICO_READY_Q);
    let (pose, j) = chain.fk_jacobian(&q);
    let approach = pose.rotation * Vector3::z();
    let tilt_rad = approach.angle(&-Vector3::z());
    assert!(
        tilt_rad < 1e-3,
        "tool tilted {tilt_rad} rad from straight down"
    );
    let p = pose.translation.vector;
    assert!(
        (p - Vector3::new(0.0, -0.40, 0.25)).norm() < 1e-6,
        "tool at {p:?}"
    );
    // tool x along base +x
    assert!((pose.rotation * Vector3::x() - Vector3::x()).norm() < 1e-6);
    assert!(chain.within_limits(&q));
    let lim = chain.joint_limits();
    for i in [1, 2] {
        let (lo, hi) = (
            lim[i].lower_rad.unwrap_or(f64::NAN),
            lim[i].upper_rad.unwrap_or(f64::NAN),
        );
        let margin = (q[i] - lo).min(hi - q[i]);
        assert!(
            margin > 80.0 * DEG,
            "joint {} only {} deg inside its limits",
            i + 1,
            margin / DEG
        );
    }
    let s = sigma_min(&j);
    assert!(s > 0.06, "sigma_min {s}");
    let svd = j.svd(false, false).singular_values;
    assert!(svd.max() / s < 30.0, "condition number {}", svd.max() / s);
}

#[test]
fn increasing_joint_1_turns_the_pose_clockwise_seen_from_above() {
    let chain = chain::Chain::mico();
    let q = Vector6::from(chain::MICO_READY_Q);
    let mut q2 = q;
    q2[0] += 0.1;
    let (a, b) = (chain.fk(&q), chain.fk(&q2));
    let turned = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -0.1) * a.translation.vector;
    assert!((turned - b.translation.vector).norm() < 1e-12);
}

#[test]
fn dls_realises_a_twist_exactly_at_the_ready_configuration() {
    let chain = chain::Chain::mico();
    let (_, j) = chain.fk_jacobian(&Vector6::from(chain::MICO_READY_Q));
    let twist = Vector6::new(0.02, -0.01, 0.03, 0.05, -0.1, 0.2);
    let s = kinematics::dls(&j, &twist, 0.02, 0.05);
    assert!(!s.near_singular, "sigma_min {}", s.sigma_min);
    assert_eq!(s.damping, 0.0);
    let err = (j * s.qdot_radps - twist).norm();
    assert!(err < 1e-12, "twist error {err}");
}

/// Bisects on the sign of det J along joint `i` between `lo` and `hi` (a bracket of a sign
/// change) and returns the singular configuration.
fn singular_along(
    chain: &chain::Chain,
    q: Vector6<f64>,
    i: usize,
    lo: f64,
    hi: f64,
) -> Vector6<f64> {
    let det = |x: f64| {
        let mut qq = q;
        qq[i] = x;
        chain.fk_jacobian(&qq).1.determinant()
    };
    let (mut a, mut b) = (lo, hi);
    assert!(
        det(a) * det(b) < 0.0,
        "no sign change of det J on joint {} in [{lo}, {hi}]",
        i + 1
    );
    for _ in 0..100 {
        let m = 0.5 * (a + b);
        if det(a) * det(m) <= 0.0 {
            b = m;
        } else {
            a = m;
        }
    }
    let mut out = q;
    out[i] = 0.5 * (a + b);
    out
}

#[test]
fn dls_stays_bounded_at_elbow_and_wrist_singularities() {
    let chain = chain::Chain::mico();
    let ready = Vector6::from(chain::MICO_READY_Q);
    // Elbow: along joint 3 from the ready pose det J changes sign near 194 deg. With this
    // non-spherical wrist the angle depends on joints 4 and 5 (with joint 4 at 0 it is the
    // straight elbow, 180 deg). Wrist: along joint 5 det J changes sign near -5 deg, where the
    // axes of joints 4 and 6 are nearly parallel (at exactly 0 they are parallel).
    let elbow = singular_along(&chain, ready, 2, 160.0 * DEG, 200.0 * DEG);
    let wrist = singular_along(&chain, ready, 4, -20.0 * DEG, 20.0 * DEG);
    let to_wrist_rad = (chain::MICO_READY_Q[4] - wrist[4]).abs();
    assert!(
        to_wrist_rad > 100.0 * DEG,
        "ready pose only {} deg from it",
        to_wrist_rad / DEG
    );
    let mut straight = ready;
    straight[2] = PI;
    straight[3] = 0.0;
    assert!(sigma_min(&chain.fk_jacobian(&straight).1) < 1e-9);
    let (threshold, lambda_max) = (0.02_f64, 0.05_f64);
    // DLS gain per singular direction is at most max(1/threshold, 1/(2 lambda_max)).
    let gain_bound = (1.0 / threshold).max(1.0 / (2.0 * lambda_max));
    for (name, q) in [("elbow", elbow), ("wrist", wrist)] {
        let (_, j) = chain.fk_jacobian(&q);
        assert!(
            sigma_min(&j) < 1e-9,
            "{name}: not singular, sigma_min {}",
            sigma_min(&j)
        );
        // Push along the direction the arm cannot move in, and along everything at once.
        let svd = j.svd(true, false);
        let u = svd.u.expect("u requested");
        let (k, _) = svd.singular_values.argmin();
        let bad_direction: Vector6<f64> = u.column(k).into_owned() * 0.05;
        for twist in [bad_direction, Vector6::repeat(0.05)] {
            let s = kinematics::dls(&j, &twist, threshold, lambda_max);
            assert!(s.near_singular, "{name}");
            assert!(s.qdot_radps.iter().all(|v| v.is_finite()), "{name}");
            assert!(
                s.qdot_radps.norm() <= gain_bound * twist.norm() + 1e-12,
                "{name}: |qdot| = {}",
                s.qdot_radps.norm()
            );
        }
    }
}

#[test]
fn non_finite_joint_values_give_non_finite_output_without_panicking() {
    let chain = chain::Chain::mico();
    let q = Vector6::new(f64::NAN, 3.0, 2.0, f64::INFINITY, 0.0, 0.0);
    let (pose, j) = chain.fk_jacobian(&q);
    assert!(!pose.translation.vector.iter().all(|v| v.is_finite()));
    assert!(!j.iter().all(|v| v.is_finite()));
    assert!(!chain.within_limits(&q));
}

/// A small valid chain: `n_movable` continuous joints l0 -> l1 -> ... then a fixed tool joint.
fn toy_urdf(n_movable: usize, joint_type: &str) -> String {
    let mut s = String::from("<robot name=\"toy\"><link name=\"l0\"/>");
    for i in 1..=n_movable {
        s += &format!(
            "<link name=\"l{i}\"/><joint name=\"j{i}\" type=\"{joint_type}\"><parent link=\"l{}\"/>\
             <child link=\"l{i}\"/><origin xyz=\"0 0 0.1\"/><axis xyz=\"0 1 0\"/>\
             <limit lower=\"-1\" upper=\"1\" effort=\"1\" velocity=\"1\"/></joint>",
            i - 1
        );
    }
    s += &format!(
        "<link name=\"tool\"/><joint name=\"jt\" type=\"fixed\"><parent link=\"l{n_movable}\"/>\
         <child link=\"tool\"/><origin xyz=\"0 0 0.05\"/></joint></robot>"
    );
    s
}

#[test]
fn loading_reports_what_is_wrong_with_the_urdf() {
    let five = toy_urdf(5, "revolute");
    let seven = toy_urdf(7, "revolute");
    let prismatic = toy_urdf(6, "prismatic");
    let swapped_limits = chain::MICO_URDF.replace(
        "lower=\"0.8726646259971648\" upper=\"5.410520681182422\"",
        "lower=\"5.410520681182422\" upper=\"0.8726646259971648\"",
    );
    let zero_speed = chain::MICO_URDF.replace(
        "effort=\"20\" velocity=\"0.8377580409572782\"",
        "effort=\"20\" velocity=\"0\"",
    );
    let nan_origin = chain::MICO_URDF.replace("xyz=\"0 -0.290 0\"", "xyz=\"0 NaN 0\"");
    let zero_axis = chain::MICO_URDF.replacen("<axis xyz=\"0 0 1\"/>", "<axis xyz=\"0 0 0\"/>", 1);
    let two_parents =
        chain::MICO_URDF.replace("<child link=\"link_1\"/>", "<child link=\"link_2\"/>");
    let cases: [(&str, &str, &str, &str); 12] = [
        (
            "malformed XML",
            "<robot name=\"x\"><link name=\"a\"></robot",
            "a",
            "a",
        ),
        ("not a robot", "<html><body/></html>", "a", "b"),
        (
            "missing tip link",
            chain::MICO_URDF,
            chain::MICO_BASE_LINK,
            "gripper",
        ),
        (
            "missing base link",
            chain::MICO_URDF,
            "world",
            chain::MICO_TIP_LINK,
        ),
        (
            "tip above base",
            chain::MICO_URDF,
            chain::MICO_TIP_LINK,
            chain::MICO_BASE_LINK,
        ),
        ("five joints", &five, "l0", "tool"),
        ("seven joints", &seven, "l0", "tool"),
        ("prismatic joint", &prismatic, "l0", "tool"),
        (
            "swapped limits",
            &swapped_limits,
            chain::MICO_BASE_LINK,
            chain::MICO_TIP_LINK,
        ),
        (
            "zero speed limit",
            &zero_speed,
            chain::MICO_BASE_LINK,
            chain::MICO_TIP_LINK,
        ),
        (
            "NaN origin",
            &nan_origin,
            chain::MICO_BASE_LINK,
            chain::MICO_TIP_LINK,
        ),
        (
            "zero axis",
            &zero_axis,
            chain::MICO_BASE_LINK,
            chain::MICO_TIP_LINK,
        ),
    ];
    for (what, text, base, tip) in cases {
        let err = chain::Chain::from_urdf_str(text, base, tip).expect_err(what);
        let ok = match (what, &err) {
            ("malformed XML", chain::Error::Parse { .. }) => true,
            // urdf-rs reads any root element as a robot; it then has no links
            ("not a robot", chain::Error::MissingLink { known, .. }) => known == "none",
            ("missing tip link", chain::Error::MissingLink { role, link, .. }) => {
                *role == "tip" && link == "gripper"
            }
            ("missing base link", chain::Error::MissingLink { role, link, .. }) => {
                *role == "base" && link == "world"
            }
            ("tip above base", chain::Error::NoPath { link, .. }) => link == "root",
            ("five joints", chain::Error::JointCount { found, .. }) => *found == 5,
            ("seven joints", chain::Error::JointCount { found, .. }) => *found == 7,
            ("prismatic joint", chain::Error::UnsupportedJoint { joint, kind }) => {
                joint == "j1" && kind == "prismatic"
            }
            ("swapped limits", chain::Error::InvalidLimit { joint, .. }) => joint == "joint_2",
            ("zero speed limit", chain::Error::InvalidLimit { joint, .. }) => joint == "joint_4",
            ("NaN origin", chain::Error::InvalidGeometry { joint, what }) => {
                joint == "joint_3" && *what == "origin"
            }
            ("zero axis", chain::Error::InvalidGeometry { joint, what }) => {
                joint == "joint_1" && *what == "axis"
            }
            _ => false,
        };
        assert!(ok, "{what}: unexpected error {err:?}");
        assert!(!err.to_string().is_empty());
    }
    let err =
        chain::Chain::from_urdf_str(&two_parents, chain::MICO_BASE_LINK, chain::MICO_TIP_LINK)
            .expect_err("two parents");
    assert!(
        matches!(&err, chain::Error::NotATree { link } if link == "link_2"),
        "{err:?}"
    );
}

#[test]
fn error_messages_name_the_problem() {
    let err = chain::Chain::from_urdf_str(chain::MICO_URDF, chain::MICO_BASE_LINK, "gripper")
        .expect_err("missing");
    let msg = err.to_string();
    assert!(
        msg.contains("gripper") && msg.contains("end_effector"),
        "{msg}"
    );
    let err =
        chain::Chain::from_urdf_str(&toy_urdf(5, "continuous"), "l0", "tool").expect_err("five");
    assert!(err.to_string().contains("5 movable joints"), "{err}");
}

#[test]
fn a_chain_with_a_fixed_root_joint_and_a_deeper_base_loads_the_same_arm() {
    // Starting at `root` (one fixed identity joint above `base`) gives the same kinematics.
    let from_root =
        chain::Chain::from_urdf_str(chain::MICO_URDF, "root", chain::MICO_TIP_LINK).expect("loads");
    let mico = chain::Chain::mico();
    let q = Vector6::from(chain::MICO_READY_Q);
    let (a, b) = (from_root.fk_jacobian(&q), mico.fk_jacobian(&q));
    assert!((a.1 - b.1).abs().max() < 1e-15);
    assert_eq!(from_root.joint_names(), mico.joint_names());
    // and a translated root moves the pose by exactly that much
    let shifted = chain::MICO_URDF.replace(
        "<origin xyz=\"0 0 0\" rpy=\"0 0 0\"/>",
        "<origin xyz=\"0.5 0 0.1\" rpy=\"0 0 0\"/>",
    );
    let shifted =
        chain::Chain::from_urdf_str(&shifted, "root", chain::MICO_TIP_LINK).expect("loads");
    let d = shifted.fk(&q).translation.vector - mico.fk(&q).translation.vector;
    assert!((d - Vector3::new(0.5, 0.0, 0.1)).norm() < 1e-12);
}

// ---- inverse kinematics ----

fn ready_pose(chain: &chain::Chain) -> Isometry3<f64> {
    chain.fk(&Vector6::from(chain::MICO_READY_Q))
}

/// `ready_pose` tilted in the tool frame by `rx` about tool x, then `ry` about tool y, and
/// shifted by `shift_m` in the base frame.
fn tilted_target(chain: &chain::Chain, rx: f64, ry: f64, shift_m: Vector3<f64>) -> Isometry3<f64> {
    let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), rx)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), ry);
    let mut target = ready_pose(chain) * Isometry3::from_parts(Translation3::identity(), tilt);
    target.translation.vector += shift_m;
    target
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn ik_reaches_tilted_and_shifted_ready_poses_within_tolerance_and_limits(
        // the envelope documented at chain::MICO_READY_Q: +rx folds the 60 degree wrist
        rx in -30.0 * DEG..8.0 * DEG,
        ry in -30.0 * DEG..30.0 * DEG,
        dx in -0.01..0.01f64,
        dy in -0.01..0.01f64,
        dz in -0.01..0.01f64,
    ) {
        let chain = chain::Chain::mico();
        let target = tilted_target(&chain, rx, ry, Vector3::new(dx, dy, dz));
        let opts = chain::IkOptions::default();
        let q = chain
            .inverse_kinematics(&target, &Vector6::from(chain::MICO_READY_Q), &opts)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert!(chain.within_limits(&q), "q = {q:?} leaves the joint limits");
        let (dp, dr) = pose_error(&chain.fk(&q), &target);
        prop_assert!(dp <= opts.position_tolerance_m, "position error {dp} m");
        prop_assert!(dr <= opts.orientation_tolerance_rad, "orientation error {dr} rad");
    }

    #[test]
    fn ik_reaches_30_degree_tilts_about_both_tool_axes_from_a_lower_pose_nearer_the_base(
        rx in -30.0 * DEG..30.0 * DEG,
        ry in -30.0 * DEG..30.0 * DEG,
    ) {
        // Tool straight down 0.225 m in front of the base at 0.275 m, tool x along base +x: its
        // wrist sits mid-way between the two joint-5 singularities (joint 5 at 89 deg), so the
        // full +-30 deg square is reachable, unlike from chain::MICO_READY_Q.
        let chain = chain::Chain::mico();
        let seed = Vector6::new(
            4.444743835828186,
            3.226045656351281,
            1.3870758090948674,
            5.827475154856316,
            1.5508340877799334,
            5.5598300102993035,
        );
        let start = chain.fk(&seed);
        prop_assert!((start.translation.vector - Vector3::new(0.0, -0.225, 0.275)).norm() < 1e-9);
        let tilt = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), rx)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), ry);
        let target = start * Isometry3::from_parts(Translation3::identity(), tilt);
        let q = chain
            .inverse_kinematics(&target, &seed, &chain::IkOptions::default())
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert!(chain.within_limits(&q));
        let (dp, dr) = pose_error(&chain.fk(&q), &target);
        prop_assert!(dp <= 1e-6 && dr <= 1e-6, "{dp} m {dr} rad");
    }

    #[test]
    fn ik_result_is_within_limits_or_an_error_for_any_fk_pose(q_goal in reachable_q()) {
        // Every pose the arm can take, seeded from the ready configuration: whether or not the
        // solver finds it from there, it must not return a configuration outside the limits.
        let chain = chain::Chain::mico();
        let target = chain.fk(&q_goal);
        match chain.inverse_kinematics(&target, &Vector6::from(chain::MICO_READY_Q), &chain::IkOptions::default()) {
            Ok(q) => {
                prop_assert!(chain.within_limits(&q));
                let (dp, dr) = pose_error(&chain.fk(&q), &target);
                prop_assert!(dp <= 1e-6 && dr <= 1e-6, "{dp} m {dr} rad");
            }
            Err(e) => prop_assert!(
                matches!(e, chain::Error::IkNotConverged { .. }),
                "unexpected error {e}"
            ),
        }
    }
}

#[test]
fn ik_reports_tilts_toward_the_base_beyond_the_wrist_fold_as_not_converged() {
    // 15 and 30 deg about +tool x from the ready pose would fold the wrist past its 120 deg
    // limit: no configuration of the arm reaches these (checked offline on all four branches).
    let chain = chain::Chain::mico();
    for rx_deg in [15.0, 30.0] {
        let target = tilted_target(&chain, rx_deg * DEG, 0.0, Vector3::zeros());
        match chain.inverse_kinematics(
            &target,
            &Vector6::from(chain::MICO_READY_Q),
            &chain::IkOptions::default(),
        ) {
            Err(chain::Error::IkNotConverged {
                position_error_m,
                orientation_error_rad,
                ..
            }) => assert!(
                position_error_m > 1e-4 || orientation_error_rad > 1e-4,
                "{position_error_m} m {orientation_error_rad} rad"
            ),
            other => panic!("{rx_deg} deg: expected IkNotConverged, got {other:?}"),
        }
    }
}

#[test]
fn ik_from_the_answer_returns_the_seed_unchanged() {
    let chain = chain::Chain::mico();
    let seed = Vector6::from(chain::MICO_READY_Q);
    let q = chain
        .inverse_kinematics(&ready_pose(&chain), &seed, &chain::IkOptions::default())
        .expect("the seed already solves its own pose");
    assert_eq!(q, seed);
}

#[test]
fn ik_reports_the_residual_for_a_target_two_metres_away() {
    let chain = chain::Chain::mico();
    let mut target = ready_pose(&chain);
    target.translation.vector += Vector3::new(2.0, 0.0, 0.0);
    let err = chain
        .inverse_kinematics(
            &target,
            &Vector6::from(chain::MICO_READY_Q),
            &chain::IkOptions::default(),
        )
        .expect_err("the Mico reaches less than 1 m");
    match err {
        chain::Error::IkNotConverged {
            iterations,
            position_error_m,
            orientation_error_rad,
            ..
        } => {
            assert_eq!(iterations, chain::IkOptions::default().max_iterations);
            // the reach is under 1 m, so the tool stays more than 1 m short of a point 2 m out
            assert!(
                position_error_m > 1.0 && position_error_m < 2.5,
                "{position_error_m}"
            );
            assert!(orientation_error_rad.is_finite());
        }
        other => panic!("expected IkNotConverged, got {other}"),
    }
    assert!(err.to_string().contains("did not converge"), "{err}");
}

#[test]
fn ik_rejects_non_finite_targets_and_seeds() {
    let chain = chain::Chain::mico();
    let seed = Vector6::from(chain::MICO_READY_Q);
    let opts = chain::IkOptions::default();
    let mut nan_pos = ready_pose(&chain);
    nan_pos.translation.vector.y = f64::NAN;
    let mut inf_pos = ready_pose(&chain);
    inf_pos.translation.vector.z = f64::INFINITY;
    let nan_rot = Isometry3::from_parts(
        ready_pose(&chain).translation,
        UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 0.0)),
    );
    let long_rot = Isometry3::from_parts(
        ready_pose(&chain).translation,
        UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(2.0, 0.0, 0.0, 0.0)),
    );
    for target in [nan_pos, inf_pos, nan_rot, long_rot] {
        let res = chain.inverse_kinematics(&target, &seed, &opts);
        assert!(
            matches!(res, Err(chain::Error::InvalidIkTarget { .. })),
            "{target:?} gave {res:?}"
        );
    }
    let mut bad_seed = seed;
    bad_seed[4] = f64::NAN;
    assert_eq!(
        chain.inverse_kinematics(&ready_pose(&chain), &bad_seed, &opts),
        Err(chain::Error::InvalidIkSeed { joint: 4 })
    );
}

#[test]
fn ik_clamps_a_seed_outside_the_limits_and_still_converges() {
    let chain = chain::Chain::mico();
    let mut seed = Vector6::from(chain::MICO_READY_Q);
    seed[2] = 400.0 * DEG; // beyond the elbow's 325 deg stop
    let target = tilted_target(&chain, 0.0, 0.0, Vector3::zeros());
    let q = chain
        .inverse_kinematics(&target, &seed, &chain::IkOptions::default())
        .expect("the ready pose is reachable from inside the limits");
    assert!(chain.within_limits(&q));
    let (dp, dr) = pose_error(&chain.fk(&q), &target);
    assert!(dp <= 1e-6 && dr <= 1e-6, "{dp} m {dr} rad");
}

#[test]
fn ik_rejects_invalid_options() {
    let chain = chain::Chain::mico();
    let opts = chain::IkOptions {
        max_iterations: 0,
        ..chain::IkOptions::default()
    };
    let res = chain.inverse_kinematics(
        &ready_pose(&chain),
        &Vector6::from(chain::MICO_READY_Q),
        &opts,
    );
    assert!(matches!(
        res,
        Err(chain::Error::InvalidIkOptions {
            field: "max_iterations",
            ..
        })
    ));
}
