//! Scenes shared by the benches (and `examples/raycast_workload.rs`).

use bestshot_core::camera::{Camera, CameraParams};
use bestshot_core::gp::GpParams;
use bestshot_core::math::{Frame, Vector};
use bestshot_core::occupancy::StaticOccupancy;
use bestshot_core::target::Target;
use nalgebra::{Vector2, Vector3};

/// The paper's 3D target (`deploy/scenarios/paper-3d.toml`): a 10 x 1 x
/// 10 m box, its points `resolution` apart.
#[allow(dead_code)]
pub fn target(resolution: f64) -> Target<3> {
    Target::from_boxes(&[(Vector3::new(10.0, 20.0, 0.0), Vector3::new(20.0, 21.0, 10.0))], resolution, Some(0.0))
        .unwrap()
}

/// The paper-3d missions' GP (`[gp]` of `deploy/missions/paper-3d.toml`)
/// at the length scale `sigma_l` (theirs is 0.5 m).
#[allow(dead_code)]
pub fn gp(sigma_l: f64) -> GpParams {
    GpParams { sigma_n: 0.2, sigma_l, sigma_f: 1.0, ..GpParams::default() }
}

/// The paper's 3D obstacle, in front of the target, on a 0.5 m map.
#[allow(dead_code)]
pub fn obstacles() -> StaticOccupancy<3> {
    let mut map = StaticOccupancy::new(Vector3::zeros(), Vector3::new(30.0, 30.0, 40.0), 0.5).unwrap();
    map.fill_where(|c| c.x >= 11.0 && c.x <= 15.0 && c.y >= 14.0 && c.y <= 15.0 && c.z <= 6.0);
    map
}

/// The paper's 3D camera with `rays` x `rays` rays.
#[allow(dead_code)]
pub fn camera(rays: usize) -> CameraParams {
    CameraParams {
        fov_deg: vec![90.0, 90.0],
        range: 25.0,
        rays: vec![rays, rays],
        capture_radius: 0.4,
        obstacle_radius: Some(0.45),
    }
}

/// Candidate viewpoints in front of the target, some behind the obstacle.
#[allow(dead_code)]
pub fn candidates() -> Vec<Vector3<f64>> {
    (0..16)
        .map(|k| {
            let a = -0.9 + 1.8 * (k as f64) / 15.0;
            Vector3::new(15.0 + 9.0 * a.sin(), 20.0 - 9.0 * a.cos(), 3.0 + (k % 4) as f64 * 1.5)
        })
        .collect()
}

/// The candidates and each one's ray directions (`rays` x `rays`, looking
/// at the target's centroid): the views the ray-casting bench casts.
#[allow(dead_code)]
pub fn ray_views(rays: usize) -> (Vec<Vector3<f64>>, Vec<Vec<Vector<3>>>) {
    let look = target(0.5).centroid();
    let cam = Camera::<3>::new(&camera(rays)).unwrap();
    let cands = candidates();
    let dirs = cands
        .iter()
        .map(|p| {
            let mut d = Vec::new();
            cam.ray_directions(&Frame::looking_along(&(look - p)).unwrap(), &mut d);
            d
        })
        .collect();
    (cands, dirs)
}

/// The buildings of `deploy/scenarios/fleet-district.toml` (four, one
/// L-shaped, on a 240 x 160 m site).
#[allow(dead_code)]
pub fn district_buildings() -> Vec<Vec<Vector2<f64>>> {
    let poly = |p: &[(f64, f64)]| p.iter().map(|&(x, y)| Vector2::new(x, y)).collect::<Vec<_>>();
    vec![
        poly(&[(35.0, 30.0), (70.0, 30.0), (70.0, 45.0), (35.0, 45.0)]),
        poly(&[(150.0, 25.0), (175.0, 25.0), (175.0, 50.0), (150.0, 50.0)]),
        poly(&[(30.0, 110.0), (70.0, 110.0), (70.0, 122.0), (30.0, 122.0)]),
        poly(&[(150.0, 100.0), (190.0, 100.0), (190.0, 112.0), (165.0, 112.0), (165.0, 130.0), (150.0, 130.0)]),
    ]
}
