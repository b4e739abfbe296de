//! The Delta robot in scene renders (GPU tests): its arms, forearm
//! parallelograms and nacelle are drawn where its kinematics puts them,
//! they hide the pattern's dots as the truth says, and a pose its arms
//! cannot reach is an error naming the arm.
//!
//! The view, eye-to-hand: the camera is fixed to the base's frame, beside
//! the robot and above its nacelle, looking down at the pattern on the
//! nacelle's top face (between the forearms) from about 1 m. From below
//! the pattern (on the nacelle's underside) nothing of the robot could
//! ever hide it, since every part lies above the nacelle; from straight
//! above the base would hide the nacelle. From the side and above, the
//! base, all three arms and parallelograms are in view, and the forearms
//! of the arm facing the camera cross in front of the pattern.

mod common;

use common::*;
use jointfree_kinematics::{Delta, DeltaDesign};
use jointfree_render::{Linkage, PatternLook, RenderError, RobotLook};
use jointfree_scene::{Camera, Pattern, Polarity};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

fn design() -> DeltaDesign {
    DeltaDesign { base_radius: 0.2, nacelle_radius: 0.08, arm: 0.25, forearm: 0.6 }
}

/// A 3 x 3 grid 5 cm across: its plate (9.25 cm) fits between the forearm
/// rods at the nacelle (their inner edges 7.7 cm from the centre).
fn delta_look() -> PatternLook {
    PatternLook { pattern: Pattern::grid(3, 0.025, 0.005, 0.0075, Polarity::Dark), plate_level: 0.85, dot_level: 0.10 }
}

/// The design's Delta seen by a camera `distance` from the home nacelle
/// (every arm at 0.5 rad), at `azimuth` from leg 0 about the base's axis
/// and `elevation` above the nacelle, looking at the point `aim_z` on the
/// axis (base frame; the base's plane is z = 0, the nacelle 0.615 m
/// below). The pattern frame sits 1 cm above the nacelle's centre, turned
/// 0.3 rad about its axis, printed face up. Returns the Delta in the
/// sensor frames, camera_from_base and camera_from_pattern at home.
fn delta_view(azimuth: f64, elevation: f64, distance: f64, aim_z: f64) -> (Delta, Isometry3<f64>, Isometry3<f64>) {
    let base_from_nacelle = design().home(0.5).expect("reachable home");
    let nacelle = base_from_nacelle.translation.vector;
    let eye = nacelle + Vector3::new(elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin()) * distance;
    // OpenCV axes: z along the view, x right (z × up), y down.
    let z = (Vector3::new(0.0, 0.0, aim_z) - eye).normalize();
    let x = z.cross(&Vector3::z()).normalize();
    let y = z.cross(&x);
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z])));
    let camera_from_base = Isometry3::from_parts(Translation3::from(eye), rotation).inverse();
    let nacelle_from_pattern = Isometry3::new(Vector3::new(0.0, 0.0, 0.01), Vector3::new(0.0, 0.0, 0.3));
    let delta = Delta::from_design(&design(), &camera_from_base, &nacelle_from_pattern.inverse()).expect("valid design");
    (delta, camera_from_base, camera_from_base * base_from_nacelle * nacelle_from_pattern)
}

fn forearm_half_width(robot: &RobotLook) -> f64 {
    match &robot.linkage {
        Linkage::Delta(d) => d.forearm_half_width,
        Linkage::Hexapod => panic!("a Delta's look"),
    }
}

/// Mutations: the occlusion test skipping the forearm rods (every third
/// rod, the arms only, in `occluded_by`, robot/occlusion.rs) marks dots 0
/// and 8 visible while a forearm covers part of them: fails at dot 0's
/// pixel (119, 104) (scene 16509 vs pattern 55705); the rods' radius halved
/// there fails the same way.
#[test]
fn forearms_hide_dots_and_the_truth_says_so() {
    // The arm facing the camera (leg 0): its parallelogram rises from the
    // nacelle between the camera and the pattern.
    let (delta, _, p) = delta_view(0.0, 45f64.to_radians(), 1.0, -0.6);
    let cam = Camera { width: 320, height: 240, fx: 1000.0, fy: 1000.0, cx: 159.7, cy: 119.6, distortion: [0.0; 5] };
    let mut r = renderer(&cam);
    let l = delta_look();
    let robot = RobotLook::delta(&delta, &l.pattern);
    let f = r.render_scene(&l, &robot, &p, &exact16(), 0).expect("scene");
    let clean = r.render_pattern(&l, &p, &exact16(), 0).expect("pattern");
    let hidden: Vec<usize> = f.truth.dots.iter().filter(|d| !d.visible).map(|d| d.id).collect();
    eprintln!("hidden dots: {hidden:?}; image {}", dump(&f.image, "delta-occlusion"));
    assert_dots_match_their_visibility(&f, &clean, &l, &cam, &p);
    // Each rod of the parallelogram covers part of a dot: 0 and 8.
    assert!(!hidden.is_empty() && hidden.len() < 9, "a forearm should hide some dots, not all: {hidden:?}");
}

/// The README's view: the camera between legs 0 and 1, 50° above the
/// nacelle, 1 m from it, the whole robot in a 640 x 480 image.
fn readme_view() -> (Delta, Isometry3<f64>, Isometry3<f64>, Camera) {
    let (delta, camera_from_base, p) = delta_view(60f64.to_radians(), 50f64.to_radians(), 1.0, -0.33);
    (delta, camera_from_base, p, Camera { width: 640, height: 480, fx: 400.0, fy: 400.0, cx: 319.5, cy: 239.5, distortion: [0.0; 5] })
}

/// The grey at the pixel nearest the projection of `x` (camera frame).
fn grey_at(img: &jointfree_scene::GrayImage, cam: &Camera, x: &Vector3<f64>) -> (f64, (u32, u32)) {
    let px = cam.project(&Point3::from(*x)).expect("in front of the camera");
    let (u, v) = (px.x.round(), px.y.round());
    assert!(u >= 0.0 && v >= 0.0 && u < cam.width as f64 && v < cam.height as f64, "{x:?} projects outside the image at {px:?}");
    (img.get(u as u32, v as u32) as f64 / img.max_value as f64, (u as u32, v as u32))
}

/// Mutations: the forearm rods from A_i ± h n_i instead of C_i ± h n_i
/// (robot/mod.rs `solids`) leaves leg 0's forearm midpoint (205, 308) on
/// the background (0.050): fails; the arm at −q_i leaves the elbow C_0
/// (34, 206) on the background: fails.
#[test]
fn arms_and_forearms_are_where_the_kinematics_puts_them() {
    let (delta, _, p, cam) = readme_view();
    let mut r = renderer(&cam);
    let l = delta_look();
    let robot = RobotLook::delta(&delta, &l.pattern);
    let (arm_radius, arm_level) = match &robot.linkage {
        Linkage::Delta(d) => (d.arm_radius, d.arm_level),
        Linkage::Hexapod => unreachable!(),
    };
    let h = forearm_half_width(&robot);
    let f = r.render_scene(&l, &robot, &p, &exact16(), 0).expect("scene");
    eprintln!("image {}", dump(&f.image, "delta-rods"));
    let q = delta.joint_angles(&p).expect("home is reachable");
    // A rod's grey: its level shaded by 0.35 + 0.65 |cos| of the view.
    let on_rod = |v: f64, level: f64| v >= 0.35 * level - 2e-3 && v <= level + 2e-3;
    let off_rod = |v: f64| (v - robot.background_level).abs() < 1e-3;
    // Just outside a rod: from a point on its axis, across the axis and the
    // line of sight, the radius plus 3 pixels' worth.
    let beside = |x: &Vector3<f64>, axis: &Vector3<f64>, radius: f64, side: f64| x + axis.cross(x).normalize() * side * (radius + 3.0 * x.z / cam.fx);
    // Legs 0 and 1 face the camera; the base hides leg 2's elbow.
    for (i, &qi) in q.iter().enumerate().take(2) {
        let c = delta.elbow(i, qi);
        let (v, px) = grey_at(&f.image, &cam, &c);
        eprintln!("leg {i}: elbow C at {px:?}, grey {v:.4}");
        assert!(on_rod(v, arm_level), "leg {i}: the elbow's pixel {px:?} is {v:.4}, not the arm's (level {arm_level})");
        let along = (c - delta.a[i]).normalize();
        let x = c - along * 3.0 * arm_radius;
        for side in [-1.0, 1.0] {
            let (v, px) = grey_at(&f.image, &cam, &beside(&x, &along, arm_radius, side));
            assert!(off_rod(v), "leg {i}: beside the arm at {px:?} the grey is {v:.4}, not the background's");
        }
        let b = (p * Point3::from(delta.b[i])).coords;
        let n = delta.x[i].cross(&delta.y[i]) * h;
        for (k, s) in [n, -n].iter().enumerate() {
            let mid = (c + b) * 0.5 + s;
            let axis = (b - c).normalize();
            let (v, px) = grey_at(&f.image, &cam, &mid);
            eprintln!("leg {i} forearm rod {k}: midpoint at {px:?}, grey {v:.4}");
            assert!(on_rod(v, robot.leg_level), "leg {i} forearm rod {k}: its midpoint's pixel {px:?} is {v:.4}, not the rod's (level {})", robot.leg_level);
            for side in [-1.0, 1.0] {
                let (v, px) = grey_at(&f.image, &cam, &beside(&mid, &axis, robot.leg_radius, side));
                assert!(off_rod(v), "leg {i} forearm rod {k}: beside it at {px:?} the grey is {v:.4}, not the background's");
            }
        }
    }
    // Nothing hides the pattern from there: every dot is seen, and drawn.
    assert!(f.truth.dots.iter().all(|d| d.visible), "{:?}", f.truth.dots.iter().map(|d| d.visible).collect::<Vec<_>>());
    for d in &f.truth.dots {
        let v = f.image.get(d.center_px.x.round() as u32, d.center_px.y.round() as u32) as f64 / 65535.0;
        assert!((v - l.dot_level).abs() < 0.05, "dot {} centre grey {v}", d.id);
    }
    // The README's picture, 8-bit, when asked for.
    if std::env::var("JOINTFREE_WRITE_DOCS").is_ok_and(|v| v == "1") {
        let spec = jointfree_scene::scenario::ImageSpec { bit_depth: 8, ..exact16() };
        let img = r.render_scene(&l, &robot, &p, &spec, 0).expect("scene").image;
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/delta_scene.png");
        img.save_png(&path).expect("docs/ is writable");
        eprintln!("wrote {}", path.display());
    }
}

/// Mutations: the IKM's error mapped to `InvalidInput` on
/// `camera_from_pattern` (robot/mod.rs `solids`) loses the arm: fails the
/// `matches!`; the IKM's error dropped (`unwrap_or([0.5; 3])`, the arms at
/// home) renders the pose: fails.
#[test]
fn an_unreachable_pose_is_an_error_naming_the_arm() {
    let (delta, camera_from_base, home, cam) = readme_view();
    let mut r = renderer(&cam);
    let l = delta_look();
    let robot = RobotLook::delta(&delta, &l.pattern);
    // The nacelle 0.5 m away from leg 1 (azimuth 120°), along the base's
    // plane: B_1 is 0.87 m from A_1, beyond l + L = 0.85 m; legs 0 and 2
    // still reach (0.76 m).
    let away = camera_from_base.rotation * Vector3::new(120f64.to_radians().cos(), 120f64.to_radians().sin(), 0.0) * -0.5;
    let far = Translation3::from(away) * home;
    assert!(delta.joint_angles(&far).is_err(), "the kinematics must refuse it too");
    // Not `expect_err`: it would print the whole frame.
    let Err(e) = r.render_scene(&l, &robot, &far, &exact16(), 0) else { panic!("leg 1 cannot reach, yet the pose rendered") };
    eprintln!("{e}");
    assert!(matches!(e, RenderError::Unreachable { arm: 1, .. }), "{e:?}");
    assert!(e.to_string().contains("arm 1"), "{e}");
    let Err(e) = jointfree_render::occluded_dots(&l.pattern, &robot, &far) else { panic!("leg 1 cannot reach, yet its dots were tested") };
    assert!(matches!(e, RenderError::Unreachable { arm: 1, .. }), "{e:?}");
    // The renderer is still good for a reachable pose.
    r.render_scene(&l, &robot, &home, &exact16(), 0).expect("home renders");
}
