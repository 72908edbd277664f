//! Property tests of the constraint surfaces: gradient, normals, depth, closest point, pose
//! invariance, and the bounds the contact model relies on.
//!
//! Points are drawn in the shape's local frame and then placed with a random pose, so they can
//! be kept away from the places where `phi` is not differentiable: the sphere's centre; the
//! cylinder's axis, its rim edge and its inner ridge (inside, where a cap and the side are
//! equally near); a superquadric's centre and its local coordinate planes (with an exponent
//! above 1 the second derivative is unbounded there, so a finite difference is not accurate).

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

use firmware_sim::plant::surface;

fn pose() -> impl Strategy<Value = Isometry3<f64>> {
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

fn shape() -> impl Strategy<Value = surface::Shape> {
    prop_oneof![
        Just(surface::Shape::Plane),
        (0.02f64..0.3).prop_map(|radius_m| surface::Shape::Sphere { radius_m }),
        (0.02f64..0.2, 0.02f64..0.3).prop_map(|(radius_m, half_height_m)| {
            surface::Shape::Cylinder {
                radius_m,
                half_height_m,
            }
        }),
        (
            prop::array::uniform3(0.02f64..0.3),
            0.1f64..2.0,
            0.1f64..2.0
        )
            .prop_map(|(half_extents_m, e1, e2)| surface::Shape::Superquadric {
                half_extents_m,
                e1,
                e2
            }),
    ]
}

/// A direction, not normalised, with every component at least 0.1 in magnitude.
fn direction() -> impl Strategy<Value = Vector3<f64>> {
    let c = prop_oneof![-1.0f64..-0.1, 0.1f64..1.0];
    (c.clone(), c.clone(), c).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

/// A local point in a band around the surface (scale factor 0.3 to 3 of the surface along a
/// ray from the centre, or plus/minus 0.3 m from a plane).
fn local_point(shape: &surface::Shape) -> BoxedStrategy<Vector3<f64>> {
    match *shape {
        surface::Shape::Plane => prop::array::uniform3(-0.3f64..0.3)
            .prop_map(|a| Vector3::new(a[0], a[1], a[2]))
            .boxed(),
        surface::Shape::Sphere { radius_m } => (direction(), 0.3f64..3.0)
            .prop_map(move |(d, s)| d.normalize() * radius_m * s)
            .boxed(),
        surface::Shape::Cylinder {
            radius_m,
            half_height_m,
        } => (
            0.0f64..std::f64::consts::TAU,
            0.0f64..3.0 * radius_m,
            -3.0 * half_height_m..3.0 * half_height_m,
        )
            .prop_map(|(a, rho, z)| Vector3::new(rho * a.cos(), rho * a.sin(), z))
            .boxed(),
        surface::Shape::Superquadric { half_extents_m, .. } => (direction(), 0.3f64..3.0)
            .prop_map(move |(d, s)| {
                let d = d.normalize() * s;
                Vector3::new(
                    d.x * half_extents_m[0],
                    d.y * half_extents_m[1],
                    d.z * half_extents_m[2],
                )
            })
            .boxed(),
    }
}

/// True when `p` (local) is at least `margin` away from every kink of `phi`.
fn smooth_at(shape: &surface::Shape, p: &Vector3<f64>, margin: f64) -> bool {
    match *shape {
        surface::Shape::Plane => true,
        surface::Shape::Sphere { radius_m } => p.norm() > 0.2 * radius_m,
        surface::Shape::Cylinder {
            radius_m,
            half_height_m,
        } => {
            let rho = p.x.hypot(p.y);
            let dr = rho - radius_m;
            let dz = p.z.abs() - half_height_m;
            let near_ridge = dr < 0.0 && dz < 0.0 && (dr - dz).abs() < margin;
            let near_edge = dr.hypot(dz) < margin;
            // The boundaries of the region beyond the edge: C1 only, keep FD off them too.
            let near_edge_region =
                (dr.abs() < margin && dz > 0.0) || (dz.abs() < margin && dr > 0.0);
            rho > margin && !near_ridge && !near_edge && !near_edge_region
        }
        surface::Shape::Superquadric { .. } => true, // ensured by `direction()`
    }
}

fn place(shape: surface::Shape, pose: Isometry3<f64>) -> surface::Surface {
    surface::Surface::new(shape, pose).expect("strategy only produces valid shapes")
}

fn case() -> impl Strategy<Value = (surface::Shape, Isometry3<f64>, Vector3<f64>)> {
    shape().prop_flat_map(|s| (Just(s), pose(), local_point(&s)))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn gradient_matches_central_finite_differences((shape, pose, local) in case()) {
        prop_assume!(smooth_at(&shape, &local, 2e-3));
        let s = place(shape, pose);
        let p = pose * Point3::from(local);
        let g = s.gradient(&p);
        let h = 1e-7;
        let mut fd = Vector3::zeros();
        for k in 0..3 {
            let mut e = Vector3::zeros();
            e[k] = h;
            fd[k] = (s.phi(&(p + e)) - s.phi(&(p - e))) / (2.0 * h);
        }
        prop_assert!((fd - g).norm() <= 1e-5 * (1.0 + g.norm()),
            "analytic {g:?} vs finite difference {fd:?} at local {local:?}");
    }

    #[test]
    fn normals_are_unit_and_depth_follows_the_sign_of_phi((shape, pose, local) in case()) {
        let s = place(shape, pose);
        let p = pose * Point3::from(local);
        let q = s.query(&p);
        prop_assert!((q.normal_base.norm() - 1.0).abs() < 1e-12);
        let phi = s.phi(&p);
        prop_assert!(q.depth_m >= 0.0);
        if phi > 0.0 {
            prop_assert_eq!(q.depth_m, 0.0);
            prop_assert!(q.signed_distance_m > 0.0);
            prop_assert!(s.penetration(&p).is_none());
        } else if phi < 0.0 {
            prop_assert!(q.depth_m > 0.0);
            prop_assert!(s.penetration(&p).is_some());
        }
    }

    #[test]
    fn closest_point_is_on_the_surface_and_along_the_normal((shape, pose, local) in case()) {
        let s = place(shape, pose);
        let p = pose * Point3::from(local);
        let q = s.query(&p);
        prop_assert!(s.phi(&q.closest_point_base).abs() < 1e-9,
            "phi at closest point = {}", s.phi(&q.closest_point_base));
        if matches!(shape, surface::Shape::Superquadric { .. }) {
            return Ok(()); // approximate projection: see the next property
        }
        // Exact shapes: the point is the closest point moved by the signed distance along the
        // normal (inside: p = closest - depth * normal).
        let rebuilt = q.closest_point_base + q.normal_base * q.signed_distance_m;
        prop_assert!((rebuilt - p).norm() < 1e-12, "{rebuilt:?} vs {p:?}");
        if q.depth_m > 0.0 {
            let inside = q.closest_point_base - q.normal_base * q.depth_m;
            prop_assert!((inside - p).norm() < 1e-12);
        }
        prop_assert!((q.signed_distance_m - s.phi(&p)).abs() < 1e-12);
    }

    #[test]
    fn superquadric_projection_is_accurate_for_small_penetrations(
        half_extents_m in prop::array::uniform3(0.02f64..0.3),
        e1 in 0.1f64..=1.0,
        e2 in 0.1f64..=1.0,
        pose in pose(),
        dir in direction(),
        frac in 0.0f64..0.02,
    ) {
        let shape = surface::Shape::Superquadric { half_extents_m, e1, e2 };
        let local = place(shape, Isometry3::identity());
        // A point on the surface (radial projection), pushed inward along the normal.
        let d = Point3::from(Vector3::new(
            dir.x * half_extents_m[0], dir.y * half_extents_m[1], dir.z * half_extents_m[2]));
        let on = local.query(&d).closest_point_base;
        let n = local.gradient(&on).normalize();
        let scale = half_extents_m.iter().copied().fold(f64::INFINITY, f64::min);
        let depth = frac * scale;
        let s = place(shape, pose);
        let p = pose * (on - n * depth);
        let q = s.query(&p);
        // Never farther than the surface point we started from, and orthogonal.
        prop_assert!(q.depth_m <= depth + 1e-12, "{} > {depth}", q.depth_m);
        let rebuilt = q.closest_point_base - q.normal_base * q.depth_m;
        prop_assert!((rebuilt - p).norm() <= 1e-3 * depth + 1e-12,
            "residual {} for depth {depth}", (rebuilt - p).norm());
        // The contact model's one-step estimate agrees to second order.
        if depth > 0.0 {
            if let Some(fast) = s.penetration(&p) {
                prop_assert!((fast.depth_m - q.depth_m).abs() <= 0.1 * depth + 1e-12,
                    "fast {} vs iterated {}", fast.depth_m, q.depth_m);
            }
        }
    }

    #[test]
    fn fast_query_equals_query_for_exact_shapes_and_has_unit_normals((shape, pose, local) in case()) {
        let s = place(shape, pose);
        let p = pose * Point3::from(local);
        let fast = s.query_fast(&p);
        prop_assert!((fast.normal_base.norm() - 1.0).abs() < 1e-12);
        prop_assert_eq!(fast.signed_distance_m < 0.0, s.phi(&p) < 0.0);
        if !matches!(shape, surface::Shape::Superquadric { .. }) {
            prop_assert_eq!(fast, s.query(&p));
        }
    }

    #[test]
    fn queries_are_invariant_under_a_change_of_base_frame(
        (shape, pose, local) in case(),
        extra in pose(),
    ) {
        let a = place(shape, pose);
        let b = place(shape, extra * pose);
        let p = pose * Point3::from(local);
        let (qa, qb) = (a.query(&p), b.query(&(extra * p)));
        prop_assert!((qa.signed_distance_m - qb.signed_distance_m).abs() < 1e-9);
        prop_assert!((qa.depth_m - qb.depth_m).abs() < 1e-9);
        prop_assert!((extra.rotation * qa.normal_base - qb.normal_base).norm() < 1e-9);
        prop_assert!((extra * qa.closest_point_base - qb.closest_point_base).norm() < 1e-9);
        prop_assert!((a.phi(&p) - b.phi(&(extra * p))).abs() < 1e-9);
        let g = a.gradient(&p);
        prop_assert!((extra.rotation * g - b.gradient(&(extra * p))).norm() <= 1e-9 * (1.0 + g.norm()));
    }

    #[test]
    fn clearance_bound_never_exceeds_the_distance_to_any_surface_point(
        (shape, pose, local) in case(),
        dir in direction(),
        far in 0.3f64..3.0,
    ) {
        let s = place(shape, pose);
        let p = pose * Point3::from(local);
        // Any point of the surface: the closest point of some other query point.
        let other = place(shape, Isometry3::identity())
            .query(&Point3::from(dir * far * 0.3))
            .closest_point_base;
        let on = pose * other;
        prop_assert!(s.phi(&on).abs() < 1e-9);
        prop_assert!(s.clearance_lower_bound_m(&p) <= (p - on).norm() + 1e-12);
    }
}

#[test]
fn plane_normal_is_the_local_z_axis_in_the_base_frame() {
    let pose = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 0.1),
        UnitQuaternion::from_euler_angles(std::f64::consts::FRAC_PI_2, 0.0, 0.0),
    );
    let s = place(surface::Shape::Plane, pose);
    // Rolled by 90 degrees the local +z points along base -y.
    let q = s.query(&Point3::new(0.3, -0.02, 0.5));
    assert!((q.normal_base - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
    assert!((q.signed_distance_m - 0.02).abs() < 1e-12);
    assert!((q.closest_point_base - Point3::new(0.3, 0.0, 0.5)).norm() < 1e-12);
}
