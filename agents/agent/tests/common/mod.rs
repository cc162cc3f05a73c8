//! What the agent's integration tests share.

use bestshot_core::camera::CameraParams;
use bestshot_core::gp::GpParams;
use bestshot_core::metric::MetricParams;
use bestshot_core::scorer::{Method, Scorer};
use bestshot_core::target::Target;
use nalgebra::Vector2;

/// The scorer of a 10 m x 1 m wall across y = 30 (x from 15 to 25), seen
/// by a 90-degree camera of 25 m range and 64 rays.
pub fn wall_scorer() -> Scorer<2> {
    let wall =
        vec![Vector2::new(15.0, 30.0), Vector2::new(25.0, 30.0), Vector2::new(25.0, 31.0), Vector2::new(15.0, 31.0)];
    let target = Target::from_polygons(&[wall], 0.5).unwrap();
    let camera = CameraParams {
        fov_deg: vec![90.0],
        range: 25.0,
        rays: vec![64],
        capture_radius: 0.4,
        obstacle_radius: Some(0.75),
    };
    Scorer::new(target, &camera, MetricParams::default(), GpParams::default(), Method::Fast).unwrap()
}
