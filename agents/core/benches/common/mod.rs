//! Scenes shared by the benches.

use nalgebra::Vector2;

/// The buildings of `deploy/scenarios/fleet-district.toml` (four, one
/// L-shaped, on a 240 x 160 m site).
pub fn district_buildings() -> Vec<Vec<Vector2<f64>>> {
    let poly = |p: &[(f64, f64)]| p.iter().map(|&(x, y)| Vector2::new(x, y)).collect::<Vec<_>>();
    vec![
        poly(&[(35.0, 30.0), (70.0, 30.0), (70.0, 45.0), (35.0, 45.0)]),
        poly(&[(150.0, 25.0), (175.0, 25.0), (175.0, 50.0), (150.0, 50.0)]),
        poly(&[(30.0, 110.0), (70.0, 110.0), (70.0, 122.0), (30.0, 122.0)]),
        poly(&[(150.0, 100.0), (190.0, 100.0), (190.0, 112.0), (165.0, 112.0), (165.0, 130.0), (150.0, 130.0)]),
    ]
}
