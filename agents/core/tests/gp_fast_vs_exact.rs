//! The fast path (grid ray traversal + local sparse GP) ranks candidates
//! like the reference path (Algorithm 1 + exact dense GP) over a heatmap
//! grid, and its gain stays within 2 % of the exact value (where the gain
//! is 5 target points or more; within 0.1 target points below that), both
//! before and after a photo has been captured.

use bestshot_core::camera::CameraParams;
use bestshot_core::gp::GpParams;
use bestshot_core::math::Vector;
use bestshot_core::metric::MetricParams;
use bestshot_core::occupancy::StaticOccupancy;
use bestshot_core::scorer::{Method, Scorer};
use bestshot_core::stats::spearman;
use bestshot_core::target::Target;
use nalgebra::{Vector2, Vector3};

/// Scores `views` with both scorers and checks the agreement.
fn agree<const D: usize>(fast: &Scorer<D>, exact: &Scorer<D>, views: &[Vector<D>], look: &Vector<D>, label: &str) {
    let mut g_fast = Vec::new();
    let mut g_exact = Vec::new();
    let mut worst: f64 = 0.0;
    let mut worst_at = (0.0, 0.0);
    let mut worst_abs: f64 = 0.0;
    let mut max_gain: f64 = 0.0;
    for p in views {
        let f = fast.score(p, look).unwrap();
        let e = exact.score(p, look).unwrap();
        assert_eq!(f.target_hits, e.target_hits, "{label}: ray casts differ at {p:?}");
        g_fast.push(f.g);
        g_exact.push(e.g);
        max_gain = max_gain.max(e.gain);
        // Relative error where the gain is worth a photo (5 target points or
        // more); below that, the absolute error in target points.
        if e.gain >= 5.0 {
            let err = (f.gain - e.gain).abs() / e.gain;
            if err > worst {
                worst = err;
                worst_at = (e.gain, f.gain);
            }
        } else {
            worst_abs = worst_abs.max((f.gain - e.gain).abs());
        }
    }
    assert!(max_gain > 5.0, "{label}: the grid should see the target");
    let rho = spearman(&g_fast, &g_exact);
    eprintln!(
        "{label}: rank correlation {rho}, worst relative gain error {worst} (exact, fast gain {worst_at:?}), \
         worst absolute error below 5 points {worst_abs}"
    );
    assert!(rho >= 0.99, "{label}: rank correlation {rho}");
    assert!(worst <= 0.02, "{label}: worst relative gain error {worst}");
    assert!(worst_abs <= 0.1, "{label}: worst absolute gain error {worst_abs} target points");
}

#[test]
fn fast_gp_agrees_with_exact_gp_in_2d() {
    let poly = vec![Vector2::new(-5.0, 0.0), Vector2::new(5.0, 0.0), Vector2::new(5.0, 3.0), Vector2::new(-5.0, 3.0)];
    let target = Target::from_polygons(&[poly], 0.25).unwrap();
    let camera =
        CameraParams { fov_deg: vec![90.0], range: 25.0, rays: vec![128], capture_radius: 0.2, obstacle_radius: None };
    let gp = GpParams { sigma_l: 0.5, ..GpParams::default() };
    let mut map = StaticOccupancy::new(Vector2::new(-15.0, -15.0), Vector2::new(15.0, 15.0), 0.25).unwrap();
    map.fill_where(|c| (c - Vector2::new(-2.0, -3.0)).norm() < 1.0);
    let mut fast = Scorer::new(target.clone(), &camera, MetricParams::default(), gp, Method::Fast).unwrap();
    let mut exact = Scorer::new(target, &camera, MetricParams::default(), gp, Method::Reference).unwrap();
    fast.set_obstacles(&map);
    exact.set_obstacles(&map);
    let look = Vector2::new(0.0, 1.5);
    let views: Vec<Vector2<f64>> = (0..18)
        .flat_map(|i| (0..18).map(move |j| Vector2::new(-13.5 + i as f64 * 1.6, -13.5 + j as f64 * 1.6)))
        .filter(|p| !(p.x.abs() < 5.5 && p.y > -0.5 && p.y < 3.5) && (p - Vector2::new(-2.0, -3.0)).norm() > 1.3)
        .collect();
    agree(&fast, &exact, &views, &look, "2d, nothing captured");
    // Capture one photo from the front-left, then compare again.
    let shot = exact.view(&Vector2::new(-4.0, -7.0), &look).unwrap();
    fast.capture(&shot.samples).unwrap();
    exact.capture(&shot.samples).unwrap();
    agree(&fast, &exact, &views, &look, "2d, one photo captured");
    // Weighted gains (a fleet robot's region at full weight, the rest at
    // half) agree too; weights of 1 are the paper's gain to the bit.
    let plain: Vec<f64> = views.iter().map(|p| fast.score(p, &look).unwrap().g).collect();
    let n = fast.target().len();
    fast.weigh_gain(Some(vec![1.0; n])).unwrap();
    for (p, g) in views.iter().zip(&plain) {
        assert_eq!(fast.score(p, &look).unwrap().g, *g, "at {p:?}");
    }
    let w: Vec<f64> = fast.target().points.iter().map(|x| if x.y < 0.5 { 1.0 } else { 0.5 }).collect();
    fast.weigh_gain(Some(w.clone())).unwrap();
    exact.weigh_gain(Some(w)).unwrap();
    agree(&fast, &exact, &views, &look, "2d, one photo captured, weighted");
    let lower = views.iter().zip(&plain).filter(|(p, g)| fast.score(p, &look).unwrap().g < **g - 1e-9).count();
    assert!(lower > 0, "no view lost weight");
    let err = fast.weigh_gain(Some(vec![1.0; n - 1])).unwrap_err().to_string();
    assert!(err.contains("gain.weights") && err.contains("target points"), "{err}");
    assert!(fast.weigh_gain(Some(vec![-1.0; n])).is_err());
}

#[test]
fn fast_gp_agrees_with_exact_gp_in_3d() {
    agree_3d(None);
}

#[test]
fn fast_gp_agrees_with_exact_gp_with_the_normal_gate() {
    agree_3d(Some(0.5));
}

fn agree_3d(normal_gate: Option<f64>) {
    let target =
        Target::from_boxes(&[(Vector3::new(-3.0, 0.0, 0.0), Vector3::new(3.0, 1.0, 4.0))], 0.5, Some(0.0)).unwrap();
    let camera = CameraParams {
        fov_deg: vec![90.0, 90.0],
        range: 25.0,
        rays: vec![16, 16],
        capture_radius: 0.4,
        obstacle_radius: None,
    };
    let gp = GpParams { sigma_l: 0.8, normal_gate, ..GpParams::default() };
    let mut fast = Scorer::new(target.clone(), &camera, MetricParams::default(), gp, Method::Fast).unwrap();
    let mut exact = Scorer::new(target, &camera, MetricParams::default(), gp, Method::Reference).unwrap();
    let look = Vector3::new(0.0, 0.5, 2.0);
    let views: Vec<Vector3<f64>> = (0..9)
        .flat_map(|i| (0..9).map(move |j| Vector3::new(-10.0 + i as f64 * 2.5, -10.0 + j as f64 * 2.5, 2.0)))
        .filter(|p| !(p.x.abs() < 3.5 && p.y > -0.5 && p.y < 1.5))
        .collect();
    agree(&fast, &exact, &views, &look, "3d, nothing captured");
    let shot = exact.view(&Vector3::new(2.0, -5.0, 2.0), &look).unwrap();
    fast.capture(&shot.samples).unwrap();
    exact.capture(&shot.samples).unwrap();
    agree(&fast, &exact, &views, &look, "3d, one photo captured");
}
