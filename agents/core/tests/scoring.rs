//! What a user of the scorer cares about: frontal views at the right
//! distance score best, obstacles hide what they hide, captured parts stop
//! counting, 2D and 3D agree, and bad input is a typed error.

use bestshot_core::camera::CameraParams;
use bestshot_core::gp::{FitBounds, GpParams};
use bestshot_core::math::Vector;
use bestshot_core::metric::MetricParams;
use bestshot_core::occupancy::{OccupancyQuery, StaticOccupancy};
use bestshot_core::scorer::{Method, Scorer};
use bestshot_core::target::Target;
use bestshot_core::CoreError;
use nalgebra::{Vector2, Vector3};

/// A 10 m wide, 1 m deep wall whose front face is `y = 0`, facing -y.
fn wall_2d() -> Target<2> {
    let poly = vec![Vector2::new(-5.0, 0.0), Vector2::new(5.0, 0.0), Vector2::new(5.0, 1.0), Vector2::new(-5.0, 1.0)];
    Target::from_polygons(&[poly], 0.25).unwrap()
}

fn camera_2d() -> CameraParams {
    CameraParams { fov_deg: vec![90.0], range: 30.0, rays: vec![256], capture_radius: 0.2, obstacle_radius: Some(0.2) }
}

fn gp() -> GpParams {
    GpParams { sigma_l: 0.4, ..GpParams::default() }
}

fn scorer_2d(method: Method) -> Scorer<2> {
    Scorer::new(wall_2d(), &camera_2d(), MetricParams::default(), gp(), method).unwrap()
}

/// Distance from the front face at which the 10 m face spans beta = 0.8 of 90 degrees.
fn beta_distance() -> f64 {
    5.0 / (0.8f64 * 45.0).to_radians().tan()
}

const LOOK: Vector2<f64> = Vector2::new(0.0, 0.0);

#[test]
fn frontal_view_at_beta_distance_scores_best() {
    for method in [Method::Fast, Method::Reference] {
        let s = scorer_2d(method);
        let d = beta_distance();
        let frontal = s.score(&Vector2::new(0.0, -d), &LOOK).unwrap();
        assert!(frontal.gamma_d > 0.99, "{method:?} {frontal:?}");
        assert!(frontal.gamma_s > 0.97, "{method:?} {frontal:?}");
        // Oblique views at the same distance are more distorted.
        for deg in [50.0f64, 65.0] {
            let a = deg.to_radians();
            let oblique = s.score(&Vector2::new(d * a.sin(), -d * a.cos()), &LOOK).unwrap();
            assert!(oblique.gamma_d < frontal.gamma_d - 0.01, "{deg} deg: {oblique:?} vs {frontal:?}");
        }
        let very_oblique = s.score(&Vector2::new(14.0, -3.0), &LOOK).unwrap();
        assert!(very_oblique.gamma_d < 0.8, "{very_oblique:?}");
        // Much closer: the target overflows the frame; much farther: it is small.
        let close = s.score(&Vector2::new(0.0, -2.0), &LOOK).unwrap();
        let far = s.score(&Vector2::new(0.0, -20.0), &LOOK).unwrap();
        assert!(close.gamma_s < 0.6 && far.gamma_s < 0.2, "{close:?} {far:?}");
        assert!(frontal.g > close.g && frontal.g > far.g);
    }
}

fn occupancy_with_box(lo: Vector2<f64>, hi: Vector2<f64>) -> StaticOccupancy<2> {
    let mut map = StaticOccupancy::new(Vector2::new(-20.0, -20.0), Vector2::new(20.0, 20.0), 0.25).unwrap();
    map.fill_where(|c| c.x >= lo.x && c.x <= hi.x && c.y >= lo.y && c.y <= hi.y);
    map
}

#[test]
fn an_obstacle_lowers_the_gain_by_the_part_it_hides() {
    let d = beta_distance();
    let p = Vector2::new(0.0, -d);
    for method in [Method::Fast, Method::Reference] {
        let mut s = scorer_2d(method);
        let clear = s.score(&p, &LOOK).unwrap();
        let mut last_ratio = 1.0;
        for half_width in [1.0, 2.0, 3.0] {
            // An obstacle 1 m in front of the face, centred on the view.
            s.set_obstacles(&occupancy_with_box(Vector2::new(-half_width, -1.25), Vector2::new(half_width, -0.75)));
            let blocked = s.score(&p, &LOOK).unwrap();
            // The part of the face it hides, as the rays see it.
            let visible = blocked.target_hits as f64 / clear.target_hits as f64;
            let ratio = blocked.gain / clear.gain;
            assert!(
                (ratio - visible).abs() < 0.2,
                "{method:?}, {half_width}: gain ratio {ratio}, visible fraction {visible}"
            );
            assert!(ratio < last_ratio - 0.1, "{method:?}: wider obstacles must hide more: {ratio} after {last_ratio}");
            last_ratio = ratio;
        }
    }
}

/// A robot's map marks the target's own surface occupied: those cells are
/// the target, not obstacles. Maps that differ only there score alike, and
/// an obstacle seen later, or gone again, changes the score as it should
/// (the scorer keeps its ray grid while the obstacles stay the same).
#[test]
fn the_target_s_own_cells_hide_nothing_and_an_obstacle_seen_later_does() {
    let p = Vector2::new(0.0, -beta_distance());
    for method in [Method::Fast, Method::Reference] {
        let mut s = scorer_2d(method);
        let clear = s.score(&p, &LOOK).unwrap();
        // The cells of the wall's front face (its inside is no target point's).
        let wall = |c: &Vector2<f64>| c.x.abs() <= 5.0 && (0.0..=0.25).contains(&c.y);
        let front = |c: &Vector2<f64>| c.x.abs() <= 2.0 && (-1.25..=-0.75).contains(&c.y);
        let map = |f: &dyn Fn(&Vector2<f64>) -> bool| {
            let mut map = StaticOccupancy::new(Vector2::new(-20.0, -20.0), Vector2::new(20.0, 20.0), 0.25).unwrap();
            map.fill_where(f);
            map
        };
        // Whether the obstacles changed, as an agent asks before it scores
        // its swarm again.
        let mut set = |f: &dyn Fn(&Vector2<f64>) -> bool| {
            let m = map(f);
            s.set_occupied_cells(&m.occupied_centers(), m.resolution())
        };
        assert!(set(&|c| wall(c) && c.x < 0.0), "{method:?}: the first map is news");
        assert!(!set(&wall), "{method:?}: more of the wall changed no obstacle");
        assert!(set(&|c| wall(c) || front(c)), "{method:?}: an obstacle seen is a change");
        assert!(set(&wall), "{method:?}: an obstacle gone is a change");
        s.set_obstacles(&map(&|c| wall(c) && c.x < 0.0));
        assert_eq!(s.score(&p, &LOOK).unwrap(), clear, "{method:?}: half the wall seen");
        s.set_obstacles(&map(&wall));
        assert_eq!(s.score(&p, &LOOK).unwrap(), clear, "{method:?}: the whole wall seen");
        s.set_obstacles(&map(&|c| wall(c) || front(c)));
        let blocked = s.score(&p, &LOOK).unwrap();
        assert!(blocked.gain < 0.8 * clear.gain, "{method:?}: {blocked:?} against {clear:?}");
        s.set_obstacles(&map(&wall));
        assert_eq!(s.score(&p, &LOOK).unwrap(), clear, "{method:?}: the obstacle gone again");
    }
}

#[test]
fn captured_points_have_gain_near_zero() {
    let d = beta_distance();
    for method in [Method::Fast, Method::Reference] {
        let mut s = scorer_2d(method);
        let p = Vector2::new(0.0, -d);
        let first = s.view(&p, &LOOK).unwrap();
        s.capture(&first.samples).unwrap();
        let again = s.score(&p, &LOOK).unwrap();
        assert!(again.gain < 0.03 * first.score.gain, "{method:?}: {} after {}", again.gain, first.score.gain);
        let nearby = s.score(&Vector2::new(0.7, -d - 0.5), &LOOK).unwrap();
        assert!(nearby.gain < 0.1 * first.score.gain, "{method:?}: {} after {}", nearby.gain, first.score.gain);
        // The back of the wall is still worth a photo.
        let back = s.score(&Vector2::new(0.0, 1.0 + d), &Vector2::new(0.0, 1.0)).unwrap();
        assert!(back.gain > 0.8 * first.score.gain, "{method:?}: back {}", back.gain);
        // The belief itself: front points covered, back points not.
        let mu = s.coverage().prior_mean();
        let target = s.target();
        let front: Vec<f64> = (0..target.len()).filter(|&i| target.normals[i].y < -0.5).map(|i| mu[i]).collect();
        let rear: Vec<f64> = (0..target.len()).filter(|&i| target.normals[i].y > 0.5).map(|i| mu[i]).collect();
        let front_mean = front.iter().sum::<f64>() / front.len() as f64;
        assert!(front_mean > 0.9, "{method:?}: front {front:?}");
        assert!(rear.iter().all(|&m| m < 0.05));
    }
}

/// A photo captures only what its picture shows. With the range ending
/// between the wall's target points, a ray still reaches within `c_r` of the
/// first point beyond it, and a ray at the frame's edge passes within `c_r`
/// of the first point outside the field of view: neither gives a sample (the
/// judge would not count them either).
#[test]
fn a_photo_captures_no_point_beyond_its_range_or_frame() {
    for method in [Method::Fast, Method::Reference] {
        let target = wall_2d();
        // Range: from 3 m in front of the wall's middle, the front points
        // are 3 m to sqrt(34) m away; a range of 5.1 m ends 0.1 m short of
        // the point at x = 4.25 and well past x = 4.0.
        let camera = CameraParams { fov_deg: vec![170.0], range: 5.1, ..camera_2d() };
        let s = Scorer::new(target.clone(), &camera, MetricParams::default(), gp(), method).unwrap();
        let from = Vector2::new(0.0, -3.0);
        let view = s.view(&from, &LOOK).unwrap();
        let sampled: Vec<usize> =
            view.samples.iter().filter(|x| x.y > 0.0).filter_map(|x| x.site).map(|i| i as usize).collect();
        let reached = view.hits.iter().any(|h| {
            matches!(h.kind, bestshot_core::raycast::HitKind::Target(i) if (target.points[i as usize] - from).norm() > 5.1)
        });
        assert!(reached, "{method:?}: no ray reaches a sphere beyond the range; the test shows nothing");
        assert!(!sampled.is_empty());
        for &i in &sampled {
            assert!((target.points[i] - from).norm() <= 5.1, "{method:?}: point {i} beyond the range sampled");
        }
        // Field of view: looking straight at the wall from 3 m, the frame's
        // edge falls at x = 3 tan(fov / 2); over a sweep of fields of view
        // it falls near points just outside it.
        let mut shown = 0;
        for k in 0..40 {
            let fov = 50.0 + 0.5 * k as f64;
            let camera = CameraParams { fov_deg: vec![fov], ..camera_2d() };
            let s = Scorer::new(target.clone(), &camera, MetricParams::default(), gp(), method).unwrap();
            let view = s.view(&from, &LOOK).unwrap();
            let edge = 3.0 * (fov / 2.0).to_radians().tan();
            shown += view.hits.iter().any(|h| {
                matches!(h.kind, bestshot_core::raycast::HitKind::Target(i) if target.points[i as usize].x.abs() > edge)
            }) as usize;
            for x in view.samples.iter().filter(|x| x.y > 0.0) {
                assert!(x.x.x.abs() <= edge + 1e-9, "{method:?}, {fov} deg: {:?} outside the frame sampled", x.x);
            }
            assert!(view.samples.iter().any(|x| x.y > 0.0 && x.x.x.abs() > edge - 0.3));
        }
        assert!(shown > 0, "{method:?}: no edge ray reaches a sphere outside the frame; the test shows nothing");
    }
}

#[test]
fn the_normal_gate_keeps_coverage_from_bleeding_through_a_thin_wall() {
    // A 0.5 m thick wall and a long length scale: with the paper's plain
    // kernel, a photo of the front makes the back look partly captured;
    // with the normal gate it does not.
    let poly = vec![Vector2::new(-5.0, 0.0), Vector2::new(5.0, 0.0), Vector2::new(5.0, 0.5), Vector2::new(-5.0, 0.5)];
    let d = beta_distance();
    let mut back_gain = Vec::new();
    for gate in [None, Some(0.5)] {
        for method in [Method::Fast, Method::Reference] {
            let target = Target::from_polygons(std::slice::from_ref(&poly), 0.25).unwrap();
            let gp = GpParams { sigma_l: 0.8, normal_gate: gate, ..GpParams::default() };
            let mut s = Scorer::new(target, &camera_2d(), MetricParams::default(), gp, method).unwrap();
            let back = Vector2::new(0.0, 0.5 + d);
            let before = s.score(&back, &Vector2::new(0.0, 0.5)).unwrap().gain;
            let front = s.view(&Vector2::new(0.0, -d), &LOOK).unwrap();
            s.capture(&front.samples).unwrap();
            let after = s.score(&back, &Vector2::new(0.0, 0.5)).unwrap().gain;
            back_gain.push(after / before);
        }
    }
    assert!(back_gain[0] < 0.9 && back_gain[1] < 0.9, "plain kernel: {back_gain:?}");
    assert!(back_gain[2] > 0.97 && back_gain[3] > 0.97, "gated kernel: {back_gain:?}");
}

#[test]
fn refitting_hyperparameters_after_a_capture_keeps_the_belief_sound() {
    let d = beta_distance();
    for method in [Method::Fast, Method::Reference] {
        let mut s = scorer_2d(method);
        s.set_hyperparameter_fit(Some(FitBounds { sigma_l: [0.2, 1.0], sigma_f: [0.2, 1.0] }));
        let p = Vector2::new(0.0, -d);
        let first = s.view(&p, &LOOK).unwrap();
        s.capture(&first.samples).unwrap();
        let fitted = s.coverage().params();
        assert!(fitted != gp(), "{method:?}: the fit changed nothing");
        assert!((0.2..=1.0).contains(&fitted.sigma_l) && (0.2..=1.0).contains(&fitted.sigma_f), "{fitted:?}");
        assert_eq!(s.coverage().samples().len(), first.samples.len());
        let again = s.score(&p, &LOOK).unwrap();
        assert!(again.gain < 0.05 * first.score.gain, "{method:?}: {} after {}", again.gain, first.score.gain);
        // The fitted parameters explain the photo's samples better.
        let near: Vec<_> = first.samples.iter().copied().filter(|s| s.x.y > -3.0 && s.x.x.abs() < 8.0).collect();
        let nll = |p| bestshot_core::gp::DenseGp::fit(&near, p).unwrap().nll();
        assert!(nll(fitted) < nll(gp()), "{method:?}: {fitted:?}");
    }
}

#[test]
fn a_3d_extrusion_ranks_viewpoints_like_the_2d_scene() {
    let height = 10.0;
    let target_3d =
        Target::from_boxes(&[(Vector3::new(-5.0, 0.0, 0.0), Vector3::new(5.0, 1.0, height))], 0.25, Some(0.0)).unwrap();
    let camera_3d = CameraParams {
        fov_deg: vec![90.0, 90.0],
        range: 30.0,
        rays: vec![48, 48],
        capture_radius: 0.2,
        obstacle_radius: Some(0.2),
    };
    let mut s3 = Scorer::new(target_3d, &camera_3d, MetricParams::default(), gp(), Method::Fast).unwrap();
    let mut s2 = scorer_2d(Method::Fast);
    // The same obstacle, 2D and extruded to the full height.
    s2.set_obstacles(&occupancy_with_box(Vector2::new(-4.0, -3.25), Vector2::new(-1.0, -2.75)));
    let mut map3 = StaticOccupancy::new(Vector3::new(-20.0, -20.0, 0.0), Vector3::new(20.0, 20.0, 12.0), 0.25).unwrap();
    map3.fill_where(|c| c.x >= -4.0 && c.x <= -1.0 && c.y >= -3.25 && c.y <= -2.75 && c.z <= height + 1.0);
    s3.set_obstacles(&map3);
    let d = beta_distance();
    let views: Vec<Vector2<f64>> = vec![
        // Clear and frontal; partly behind the obstacle; more behind it;
        // too close; grazing.
        Vector2::new(3.0, -d),
        Vector2::new(-3.0, -d),
        Vector2::new(0.0, -d),
        Vector2::new(0.0, -3.0),
        Vector2::new(11.0, -4.0),
    ];
    let g2: Vec<f64> = views.iter().map(|p| s2.score(p, &LOOK).unwrap().g).collect();
    let g3: Vec<f64> = views
        .iter()
        .map(|p| s3.score(&Vector3::new(p.x, p.y, height / 2.0), &Vector3::new(0.0, 0.0, height / 2.0)).unwrap().g)
        .collect();
    let order = |g: &[f64]| {
        let mut idx: Vec<usize> = (0..g.len()).collect();
        idx.sort_by(|&a, &b| g[b].total_cmp(&g[a]));
        idx
    };
    assert_eq!(order(&g2), order(&g3), "2D G {g2:?}\n3D G {g3:?}");
    // Keep the capture path honest in 3D too.
    let v = s3.view(&Vector3::new(0.0, -d, height / 2.0), &Vector3::new(0.0, 0.0, height / 2.0)).unwrap();
    s3.capture(&v.samples).unwrap();
    assert!(
        s3.score(&Vector3::new(0.0, -d, height / 2.0), &Vector3::new(0.0, 0.0, height / 2.0)).unwrap().gain
            < 0.05 * v.score.gain
    );
}

#[test]
fn invalid_input_is_a_typed_error_not_a_panic() {
    let s = scorer_2d(Method::Fast);
    let nan = Vector2::new(f64::NAN, 0.0);
    assert!(matches!(s.score(&nan, &LOOK), Err(CoreError::Invalid { .. })));
    assert!(matches!(s.score(&LOOK, &nan), Err(CoreError::Invalid { .. })));
    assert!(matches!(s.score(&LOOK, &LOOK), Err(CoreError::Invalid { .. })));
    let zero_fov = CameraParams { fov_deg: vec![0.0], ..camera_2d() };
    let e = Scorer::new(wall_2d(), &zero_fov, MetricParams::default(), gp(), Method::Fast).unwrap_err();
    assert!(e.to_string().contains("camera.fov_deg[0]"), "{e}");
    let empty = Target::<2> { points: vec![], normals: vec![], resolution: 1.0 };
    assert!(Scorer::new(empty, &camera_2d(), MetricParams::default(), gp(), Method::Fast).is_err());
    let bad_gp = GpParams { sigma_n: f64::NAN, ..gp() };
    assert!(Scorer::new(wall_2d(), &camera_2d(), MetricParams::default(), bad_gp, Method::Reference).is_err());
    let bad_metric = MetricParams { q_d: [f64::INFINITY, 0.0, 0.0, 0.0], ..MetricParams::default() };
    assert!(Scorer::new(wall_2d(), &camera_2d(), bad_metric, gp(), Method::Fast).is_err());
    assert!(bestshot_core::mesh::parse_obj("v 1 2\nf 1 2 3\n").is_err());
    let _: Vector<2> = LOOK;
}
