//! Behaviour of the sensor-plate contact model: what the F/T sensor reads when the tool presses,
//! tilts, slides and spins against the constraint surfaces, in both contact laws.

use firmware_sim::Twist;
use firmware_sim::plant::contact;
use firmware_sim::plant::surface;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, Unit, UnitQuaternion, Vector3};
use proptest::prelude::*;

const K: f64 = 3000.0;
const R: f64 = 0.035;

fn model(kind: contact::ModelKind) -> contact::Model {
    contact::Model::new(contact::Params {
        model: kind,
        ..contact::Params::default()
    })
    .expect("defaults are valid")
}

fn physical() -> contact::Model {
    model(contact::ModelKind::Physical)
}

fn paper() -> contact::Model {
    model(contact::ModelKind::Paper)
}

fn table() -> surface::Surface {
    surface::Surface::new(surface::Shape::Plane, Isometry3::identity()).expect("plane")
}

fn bottle() -> surface::Surface {
    surface::Surface::new(
        surface::Shape::Cylinder {
            radius_m: 0.035,
            half_height_m: 0.1,
        },
        Isometry3::identity(),
    )
    .expect("cylinder")
}

/// A tool orientation whose approach axis `+z_e` points along `dir`.
fn facing(dir: &Vector3<f64>) -> UnitQuaternion<f64> {
    let up = if dir.normalize().z.abs() < 0.9 {
        Vector3::z()
    } else {
        Vector3::x()
    };
    UnitQuaternion::face_towards(dir, &up)
}

/// Tool pointing straight down (`+z_e` = base `-z`).
fn down() -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0)
}

fn at(p: Point3<f64>, rot: UnitQuaternion<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::from(p.coords), rot)
}

fn still() -> Twist {
    Twist::zero()
}

fn pose_strategy() -> impl Strategy<Value = Isometry3<f64>> {
    (
        prop::array::uniform3(-0.5f64..0.5),
        prop::array::uniform3(-3.1f64..3.1),
    )
        .prop_map(|(t, r)| {
            Isometry3::from_parts(
                Translation3::new(t[0], t[1], t[2]),
                UnitQuaternion::from_euler_angles(r[0], r[1], r[2]),
            )
        })
}

/// Tool pointing down, tilted by `tilt` about the tool-frame axis at `azimuth` in its x-y plane.
fn tilted(tilt: f64, azimuth: f64) -> UnitQuaternion<f64> {
    let axis = Unit::new_normalize(Vector3::new(azimuth.cos(), azimuth.sin(), 0.0));
    down() * UnitQuaternion::from_axis_angle(&axis, tilt)
}

fn assert_no_contact(out: &contact::Output) {
    assert!(!out.in_contact);
    assert!(!out.invalid_input);
    assert_eq!(out.points_in_contact, 0);
    assert_eq!(out.depth_m, 0.0);
    assert_eq!(out.wrench_sensor.to_vector(), nalgebra::Vector6::zeros());
    assert_eq!(out.wrench_base.to_vector(), nalgebra::Vector6::zeros());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn flat_aligned_press_reads_k_times_depth_identically_in_both_modes(
        plane_pose in pose_strategy(),
        xy in prop::array::uniform2(-0.2f64..0.2),
        yaw in -3.1f64..3.1,
        depth in 1e-5f64..0.01,
    ) {
        let surface = surface::Surface::new(surface::Shape::Plane, plane_pose).expect("plane");
        let rot = plane_pose.rotation * down() * UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        let pose = at(plane_pose * Point3::new(xy[0], xy[1], -depth), rot);
        let a = physical().evaluate(&surface, &pose, &still());
        let b = paper().evaluate(&surface, &pose, &still());
        prop_assert!((a.wrench_sensor.to_vector() - b.wrench_sensor.to_vector()).norm() < 1e-9,
            "physical {:?} vs paper {:?}", a.wrench_sensor, b.wrench_sensor);
        prop_assert!((a.wrench_sensor.force_n - Vector3::new(0.0, 0.0, -K * depth)).norm() < 1e-9);
        prop_assert!(a.wrench_sensor.torque_nm.norm() < 1e-9);
        prop_assert!(a.in_contact && b.in_contact);
        prop_assert_eq!(a.points_in_contact as usize, contact::Model::QUADRATURE_POINTS);
        prop_assert!((a.depth_m - depth).abs() < 1e-12);
        prop_assert!(a.misalignment_rad < 1e-7 && b.misalignment_rad < 1e-7);
        let foot = plane_pose * Point3::new(xy[0], xy[1], 0.0);
        prop_assert!((a.contact_point_base - foot).norm() < 1e-12);
        prop_assert!((b.contact_point_base - foot).norm() < 1e-12);
    }

    #[test]
    fn misalignment_moment_agrees_between_modes_and_turns_the_tool_toward_alignment(
        tilt in 0.02f64..0.3,
        azimuth in 0.0f64..std::f64::consts::TAU,
        depth in 0.001f64..0.004,
    ) {
        let surface = table();
        let pose = at(Point3::new(0.1, -0.2, -depth), tilted(tilt, azimuth));
        let mut torques = Vec::new();
        for m in [physical(), paper()] {
            let out = m.evaluate(&surface, &pose, &still());
            prop_assert!(out.in_contact);
            prop_assert!((out.misalignment_rad - tilt).abs() < 1e-9);
            let tau = out.wrench_sensor.torque_nm;
            prop_assert!(tau.norm() > 1e-3, "{:?}", m.params().model);
            // Yield a little to the measured moment, as a compliant wrist would.
            let axis = Unit::new_normalize(tau);
            let yielded = pose * UnitQuaternion::from_axis_angle(&axis, 1e-3);
            let after = m.evaluate(&surface, &yielded, &still());
            prop_assert!(after.misalignment_rad < out.misalignment_rad - 5e-4,
                "{:?}: {} -> {}", m.params().model, out.misalignment_rad, after.misalignment_rad);
            torques.push(tau);
        }
        let cos = torques[0].dot(&torques[1]) / (torques[0].norm() * torques[1].norm());
        prop_assert!(cos > 0.95, "physical and paper moments differ in direction: cos = {cos}");
    }

    #[test]
    fn a_tilted_plate_on_the_bottle_side_is_turned_toward_alignment_in_both_modes(
        tilt in 0.03f64..0.3,
        azimuth in 0.0f64..std::f64::consts::TAU,
        depth in 0.001f64..0.004,
    ) {
        let axis = Unit::new_normalize(Vector3::new(azimuth.cos(), azimuth.sin(), 0.0));
        let rot = facing(&-Vector3::x()) * UnitQuaternion::from_axis_angle(&axis, tilt);
        let pose = at(Point3::new(0.035 - depth, 0.0, 0.0), rot);
        // On a curved side the contact patch slides around the curve as the plate turns, so
        // alignment is judged where it matters for the grasp: the approach axis against the
        // inward normal at the surface point nearest the plate centre.
        let off_axis = |pose: &Isometry3<f64>| {
            let n = bottle().query(&Point3::from(pose.translation.vector)).normal_base;
            let z_e = pose.rotation * Vector3::z();
            z_e.cross(&n).norm().atan2(-z_e.dot(&n))
        };
        for m in [physical(), paper()] {
            let out = m.evaluate(&bottle(), &pose, &still());
            prop_assert!(out.in_contact);
            let tau = out.wrench_sensor.torque_nm;
            let yielded = pose * UnitQuaternion::from_axis_angle(&Unit::new_normalize(tau), 1e-3);
            prop_assert!(off_axis(&yielded) < off_axis(&pose),
                "{:?}: {} -> {}", m.params().model, off_axis(&pose), off_axis(&yielded));
        }
    }

    #[test]
    fn sliding_friction_opposes_the_slip_and_is_bounded_by_mu_times_normal_force(
        depth in 0.0005f64..0.01,
        heading in 0.0f64..std::f64::consts::TAU,
        speed in 1e-5f64..0.3,
        lugre in any::<bool>(),
    ) {
        // Stateless: LuGre's steady sliding (exactly mu F_n), or the regularised law.
        let m = contact::Model::new(contact::Params {
            friction_model: if lugre {
                contact::FrictionModel::Lugre
            } else {
                contact::FrictionModel::Regularised
            },
            ..contact::Params::default()
        })
        .expect("valid");
        let mu = m.params().friction_coefficient;
        let v_reg = m.params().friction_regularisation_mps;
        let v = Vector3::new(heading.cos(), heading.sin(), 0.0) * speed;
        let twist = Twist { linear_mps: v, angular_radps: Vector3::zeros() };
        let out = m.evaluate(&table(), &at(Point3::new(0.0, 0.0, -depth), down()), &twist);
        let f = out.wrench_base.force_n;
        let f_t = Vector3::new(f.x, f.y, 0.0);
        prop_assert!((f.z - K * depth).abs() < 1e-9, "sliding changes the normal force");
        prop_assert!(f_t.dot(&v) < 0.0);
        prop_assert!(f_t.cross(&v).norm() <= 1e-9 * f_t.norm() * speed);
        prop_assert!(f_t.norm() <= mu * f.z * (1.0 + 1e-12));
        if lugre {
            prop_assert!((f_t.norm() - mu * f.z).abs() <= 1e-12 * mu * f.z);
        } else if speed >= 10.0 * v_reg {
            prop_assert!(f_t.norm() >= 0.99 * mu * f.z);
        }
        // Rigid sliding of a flat plate: friction acts in the plate plane, no moment about
        // the normal, and F_z still reads -K d in the sensor.
        prop_assert!(out.wrench_base.torque_nm.z.abs() < 1e-12);
        prop_assert!((out.wrench_sensor.force_n.z + K * depth).abs() < 1e-9);
    }

    #[test]
    fn stepped_friction_is_bounded_by_the_stribeck_level_plus_bristle_damping(
        depth in 0.0005f64..0.01,
        velocities in prop::collection::vec(prop::array::uniform2(-0.1f64..0.1), 1..100),
        dt in 1e-4f64..0.02,
    ) {
        // sigma2 = 0 and no Stribeck peak: |F_t| <= mu F_n + sigma1 |dz/dt|, and the bristle
        // rate is at most the slip speed plus the relaxation of a full deflection in one step.
        let m = physical();
        let p = *m.params();
        let mut state = contact::State::new();
        let mut x = Point3::new(0.0, 0.0, -depth);
        for v in velocities {
            let v = Vector3::new(v[0], v[1], 0.0);
            x += v * dt;
            let twist = Twist { linear_mps: v, angular_radps: Vector3::zeros() };
            let out = m.step(&mut state, &table(), &at(x, down()), &twist, dt);
            prop_assert!(out.in_contact);
            let f = out.wrench_base.force_n;
            let coulomb = p.friction_coefficient * f.z;
            let z_dot_max = v.norm() + 2.0 * coulomb / p.tangential_stiffness_n_per_m / dt;
            prop_assert!(f.xy().norm() <= coulomb + p.bristle_damping_n_s_per_m * z_dot_max + 1e-12);
            prop_assert!((f.z - K * depth).abs() < 1e-9, "friction changes the normal force");
        }
    }
}

#[test]
fn spinning_on_the_surface_meets_a_friction_moment_against_the_spin() {
    let twist = Twist {
        linear_mps: Vector3::zeros(),
        angular_radps: Vector3::new(0.0, 0.0, 0.5),
    };
    let out = physical().evaluate(&table(), &at(Point3::new(0.0, 0.0, -0.003), down()), &twist);
    assert!(out.wrench_base.torque_nm.z < -0.01, "{:?}", out.wrench_base);
    // Bounded by mu F_n times the plate radius.
    assert!(out.wrench_base.torque_nm.z.abs() <= 0.3 * K * 0.003 * R);
    assert!(out.wrench_base.force_n.xy().norm() < 1e-12);
}

#[test]
fn damping_adds_to_pressing_and_a_retracting_plate_never_pulls() {
    let m = physical();
    let c = m.params().damping_n_s_per_m;
    let pose = at(Point3::new(0.0, 0.0, -0.001), down());
    let pressing = Twist {
        linear_mps: Vector3::new(0.0, 0.0, -0.01),
        angular_radps: Vector3::zeros(),
    };
    let out = m.evaluate(&table(), &pose, &pressing);
    assert!((out.wrench_base.force_n.z - (K * 0.001 + c * 0.01)).abs() < 1e-9);
    let retracting = Twist {
        linear_mps: Vector3::new(0.0, 0.0, 1.0),
        angular_radps: Vector3::zeros(),
    };
    let out = m.evaluate(&table(), &pose, &retracting);
    assert!(out.in_contact);
    assert_eq!(out.wrench_base.force_n, Vector3::zeros());
}

#[test]
fn no_contact_gives_a_zero_wrench_in_both_modes() {
    for m in [physical(), paper()] {
        // Hovering 5 mm above the table, aligned and slightly tilted.
        for rot in [down(), tilted(0.1, 0.3)] {
            let out = m.evaluate(&table(), &at(Point3::new(0.0, 0.0, 0.005), rot), &still());
            assert_no_contact(&out);
            // The geometry still describes the nearest surface point.
            assert!((out.normal_base - Vector3::z()).norm() < 1e-12);
            assert!((out.contact_point_base - Point3::origin()).norm() < 1e-12);
        }
        // Far from the bottle, moving.
        let twist = Twist {
            linear_mps: Vector3::new(0.1, 0.0, 0.0),
            angular_radps: Vector3::new(0.0, 1.0, 0.0),
        };
        let out = m.evaluate(
            &bottle(),
            &at(Point3::new(0.3, 0.0, 0.0), facing(&-Vector3::x())),
            &twist,
        );
        assert_no_contact(&out);
        assert!((out.contact_point_base - Point3::new(0.035, 0.0, 0.0)).norm() < 1e-12);
    }
}

#[test]
fn a_tilted_plate_touching_with_its_rim_only_is_in_physical_contact_but_not_in_paper_contact() {
    // Centre 5.5 mm above the table, tilted 0.2 rad about the tool x axis: the rim point on
    // the tool y axis is r sin(0.2) - 5.5 mm = 1.5 mm deep, its neighbours 45 degrees away
    // stay above the table (r sin(0.2) cos(45 deg) = 4.9 mm).
    let pose = at(Point3::new(0.0, 0.0, 0.0055), tilted(0.2, 0.0));
    let rim_depth = R * 0.2f64.sin() - 0.0055;
    let a = physical().evaluate(&table(), &pose, &still());
    assert!(a.in_contact);
    assert_eq!(a.points_in_contact, 1);
    assert!((a.depth_m - rim_depth).abs() < 1e-12);
    assert!(a.wrench_sensor.force_n.z < 0.0);
    // Contact at the lowest rim point: moment = lever x force, lever of length r.
    let f = a.wrench_base.force_n;
    assert!(
        (a.wrench_base.torque_nm.norm() - R * 0.2f64.cos() * f.norm()).abs() < 1e-3 * f.norm() * R
    );
    // A lateral force appears in the sensor frame because the tool is misaligned: the table
    // pushes straight up, which the tilted sensor sees partly sideways.
    let lateral = a.wrench_sensor.force_n.xy().norm();
    assert!(lateral > 0.01);
    assert!((lateral - f.norm() * 0.2f64.sin()).abs() < 1e-12);
    assert_no_contact(&paper().evaluate(&table(), &pose, &still()));
}

#[test]
fn pressing_the_bottle_side_near_the_cap_edge_gives_a_lateral_force() {
    let m = physical();
    let into_side = facing(&-Vector3::x());
    let depth = 0.004;
    // Mid-height: the side's curvature is about the bottle axis only, so forces balance.
    let mid = m.evaluate(
        &bottle(),
        &at(Point3::new(0.035 - depth, 0.0, 0.0), into_side),
        &still(),
    );
    assert!(mid.in_contact);
    assert!(mid.wrench_sensor.force_n.z < 0.0);
    assert!(
        mid.wrench_sensor.force_n.xy().norm() < 1e-9,
        "{:?}",
        mid.wrench_sensor
    );
    // 2 mm below the cap: plate points within 4 mm of the cap are pushed out through it.
    let edge = m.evaluate(
        &bottle(),
        &at(Point3::new(0.035 - depth, 0.0, 0.098), into_side),
        &still(),
    );
    assert!(edge.in_contact);
    assert!(edge.wrench_base.force_n.z > 0.1, "{:?}", edge.wrench_base);
    assert!(
        edge.wrench_sensor.force_n.xy().norm() > 0.1,
        "{:?}",
        edge.wrench_sensor
    );
    // ... and the plate, half of it above the cap, feels a moment tipping it off the edge.
    assert!(edge.wrench_sensor.torque_nm.norm() > 0.01);
    assert!(edge.wrench_sensor.force_n.z < 0.0);
}

#[test]
fn pressing_down_on_the_cap_reads_negative_fz_in_both_modes() {
    // A bottle wider than the plate, so the whole plate is on the cap.
    let wide = surface::Surface::new(
        surface::Shape::Cylinder {
            radius_m: 0.05,
            half_height_m: 0.1,
        },
        Isometry3::identity(),
    )
    .expect("cylinder");
    for m in [physical(), paper()] {
        let out = m.evaluate(&wide, &at(Point3::new(0.0, 0.0, 0.098), down()), &still());
        assert!(out.in_contact);
        assert!(out.wrench_sensor.force_n.z < 0.0);
        assert!((out.wrench_sensor.force_n.z + K * 0.002).abs() < 1e-9);
    }
}

#[test]
fn pressing_a_rounded_box_face_reads_nearly_k_times_depth() {
    let sq = surface::Surface::new(
        surface::Shape::Superquadric {
            half_extents_m: [0.12, 0.1, 0.04],
            e1: 0.3,
            e2: 0.3,
        },
        Isometry3::identity(),
    )
    .expect("superquadric");
    let out = physical().evaluate(&sq, &at(Point3::new(0.0, 0.0, 0.038), down()), &still());
    assert!(out.in_contact);
    assert!(
        (out.wrench_sensor.force_n.z + K * 0.002).abs() < 0.01 * K * 0.002,
        "{:?}",
        out.wrench_sensor
    );
    assert!(out.wrench_sensor.torque_nm.norm() < 1e-6);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn pressing_along_the_inward_normal_reads_negative_fz(
        shape in prop_oneof![
            Just(surface::Shape::Plane),
            (0.04f64..0.3).prop_map(|radius_m| surface::Shape::Sphere { radius_m }),
            (0.03f64..0.2, 0.03f64..0.3)
                .prop_map(|(radius_m, half_height_m)| surface::Shape::Cylinder { radius_m, half_height_m }),
            (prop::array::uniform3(0.04f64..0.3), 0.1f64..=1.0, 0.1f64..=1.0)
                .prop_map(|(half_extents_m, e1, e2)| surface::Shape::Superquadric { half_extents_m, e1, e2 }),
        ],
        surface_pose in pose_strategy(),
        probe in prop::array::uniform3(-0.4f64..0.4),
        depth in 0.0005f64..0.005,
    ) {
        let s = surface::Surface::new(shape, surface_pose).expect("valid");
        let q = s.query(&(surface_pose * Point3::new(probe[0], probe[1], probe[2])));
        let pose = at(q.closest_point_base - q.normal_base * depth, facing(&-q.normal_base));
        for m in [physical(), paper()] {
            let out = m.evaluate(&s, &pose, &still());
            prop_assert!(out.wrench_sensor.force_n.z < 0.0, "{:?}: {:?}", m.params().model, out);
        }
    }

    #[test]
    fn non_finite_or_huge_inputs_never_panic_or_give_a_nan_wrench(
        t in prop::array::uniform3(prop_oneof![
            -0.2f64..0.2, Just(f64::NAN), Just(f64::INFINITY), Just(-1e300), Just(1e300)]),
        q in prop::array::uniform4(prop_oneof![-1.0f64..1.0, Just(f64::NAN)]),
        v in prop::array::uniform6(prop_oneof![
            -1.0f64..1.0, Just(f64::NAN), Just(f64::NEG_INFINITY), Just(1e300)]),
        kind in prop_oneof![Just(contact::ModelKind::Physical), Just(contact::ModelKind::Paper)],
    ) {
        let rot = UnitQuaternion::new_unchecked(Quaternion::new(q[0], q[1], q[2], q[3]));
        let pose = Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), rot);
        let twist = Twist::from_vector(&nalgebra::Vector6::from_row_slice(&v));
        for s in [table(), bottle()] {
            let m = model(kind);
            let mut state = contact::State::new();
            let stateless = m.evaluate(&s, &pose, &twist);
            let stepped = m.step(&mut state, &s, &pose, &twist, 1e-3);
            for out in [stateless, stepped] {
                prop_assert!(out.wrench_sensor.is_finite() && out.wrench_base.is_finite());
                prop_assert!(out.depth_m.is_finite() && out.misalignment_rad.is_finite());
                let finite_input = t.iter().chain(&q).chain(&v).all(|x| x.is_finite());
                if !finite_input {
                    prop_assert!(out.invalid_input && !out.in_contact);
                    prop_assert!(state.is_relaxed());
                }
            }
            prop_assert!(state.bristles_m().iter().all(|z| z.iter().all(|c| c.is_finite())));
        }
    }
}
