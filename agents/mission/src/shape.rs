//! Solid shapes of a mission's target and of a world's obstacles: what
//! they contain (the simulator's collision and inside tests) and, in
//! `bestshot-sim`, what rays they stop.

use bestshot_core::math::Vector;
use bestshot_core::mesh::TriangleMesh;
use nalgebra::Vector2;

/// A solid shape: part of a target, or a ground-truth obstacle.
#[derive(Debug, Clone)]
pub enum Shape<const D: usize> {
    /// 2D polygon.
    Polygon(Vec<Vector2<f64>>),
    /// Axis-aligned box.
    Box(Vector<D>, Vector<D>),
    /// Disc (2D) or vertical cylinder from `z0` to `z1` (3D).
    Circle {
        /// Centre in the ground plane.
        center: Vector2<f64>,
        /// Radius.
        radius: f64,
        /// 3D height range.
        height: (f64, f64),
    },
    /// Triangle mesh (3D).
    Mesh(TriangleMesh),
    /// An open polyline (a 2D facade target): walls without an inside.
    Facade(Vec<Vector2<f64>>),
}

impl<const D: usize> Shape<D> {
    /// Whether `x` lies inside the shape (meshes: never; they are rasterized
    /// by their surface).
    pub fn contains(&self, x: &Vector<D>) -> bool {
        match self {
            Shape::Polygon(poly) => point_in_polygon(poly, &Vector2::new(x[0], x[1])),
            Shape::Box(lo, hi) => (0..D).all(|a| x[a] >= lo[a] && x[a] <= hi[a]),
            Shape::Circle { center, radius, height } => {
                let inside = (Vector2::new(x[0], x[1]) - center).norm() <= *radius;
                inside && (D == 2 || (x[2] >= height.0 && x[2] <= height.1))
            }
            Shape::Mesh(_) | Shape::Facade(_) => false,
        }
    }
}

/// Even-odd point-in-polygon test.
pub fn point_in_polygon(poly: &[Vector2<f64>], p: &Vector2<f64>) -> bool {
    let mut inside = false;
    let n = poly.len();
    let mut j = n - 1;
    for i in 0..n {
        let (a, b) = (poly[i], poly[j]);
        if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
            inside = !inside;
        }
        j = i;
    }
    inside
}
