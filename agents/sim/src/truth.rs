//! Exact ray casting against the ground-truth geometry (target shapes and
//! obstacles): what the simulated depth sensor and camera see.
//!
//! Shapes are intersected analytically: segments (2D polygons and facades),
//! discs and vertical cylinders, axis-aligned boxes (slabs) and triangles
//! (Moller-Trumbore, two-sided). Meshes are tested triangle by triangle,
//! which is fine for building-scale models of a few thousand triangles.

use bestshot_core::math::Vector;
use nalgebra::{Vector2, Vector3};

use crate::world::World;
use bestshot_mission::Shape;

/// What a ground-truth ray met.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Surface {
    /// A target shape (index into `World::target_shapes`, or, for 2D
    /// facades, the facade index after the polygons).
    Target,
    /// Obstacle `k` of `World::obstacles`.
    Obstacle(usize),
    /// The ground plane `z = world.mission.lo.z` (3D only).
    Ground,
}

/// A ground-truth hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthHit<const D: usize> {
    /// Distance along the (unit) ray.
    pub t: f64,
    /// Unit surface normal, facing the ray origin.
    pub normal: Vector<D>,
    /// What was hit.
    pub surface: Surface,
}

fn closer<const D: usize>(best: &mut Option<TruthHit<D>>, hit: Option<(f64, Vector<D>)>, surface: Surface) {
    if let Some((t, n)) = hit {
        if best.is_none_or(|b| t < b.t) {
            *best = Some(TruthHit { t, normal: n, surface });
        }
    }
}

/// Ray `o + t d` against segment `a b` (2D); `t` in `[0, max]`.
fn ray_segment(
    o: &Vector2<f64>,
    d: &Vector2<f64>,
    a: &Vector2<f64>,
    b: &Vector2<f64>,
    max: f64,
) -> Option<(f64, Vector2<f64>)> {
    let e = b - a;
    let denom = d.x * e.y - d.y * e.x;
    if denom.abs() < 1e-15 {
        return None;
    }
    let w = a - o;
    let t = (w.x * e.y - w.y * e.x) / denom;
    let s = (w.x * d.y - w.y * d.x) / denom;
    if t >= 0.0 && t <= max && (0.0..=1.0).contains(&s) {
        let mut n = Vector2::new(e.y, -e.x).normalize();
        if n.dot(d) > 0.0 {
            n = -n;
        }
        Some((t, n))
    } else {
        None
    }
}

/// Ray against a disc in the plane (2D) or the side of a vertical cylinder.
fn ray_circle(o: &Vector2<f64>, d: &Vector2<f64>, c: &Vector2<f64>, r: f64, max: f64) -> Option<(f64, Vector2<f64>)> {
    let w = o - c;
    let a = d.dot(d);
    if a < 1e-15 {
        return None;
    }
    let b = w.dot(d);
    let k = w.dot(&w) - r * r;
    if k <= 0.0 {
        return Some((0.0, -d.normalize()));
    }
    let disc = b * b - a * k;
    if disc < 0.0 {
        return None;
    }
    let t = (-b - disc.sqrt()) / a;
    (t >= 0.0 && t <= max).then(|| (t, (w + d * t).normalize()))
}

/// Ray against an axis-aligned box (slab test); inside counts as a hit at 0.
fn ray_box<const D: usize>(
    o: &Vector<D>,
    d: &Vector<D>,
    lo: &Vector<D>,
    hi: &Vector<D>,
    max: f64,
) -> Option<(f64, Vector<D>)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    let mut axis = 0;
    for a in 0..D {
        if d[a].abs() < 1e-15 {
            if o[a] < lo[a] || o[a] > hi[a] {
                return None;
            }
            continue;
        }
        let (mut ta, mut tb) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
        if ta > tb {
            std::mem::swap(&mut ta, &mut tb);
        }
        if ta > t0 {
            t0 = ta;
            axis = a;
        }
        t1 = t1.min(tb);
    }
    if t0 > t1 || t1 < 0.0 || t0 > max {
        return None;
    }
    let mut n = Vector::<D>::zeros();
    if t0 < 0.0 {
        return Some((0.0, -d.normalize()));
    }
    n[axis] = -d[axis].signum();
    Some((t0, n))
}

/// Moller-Trumbore, two-sided.
fn ray_triangle(o: &Vector3<f64>, d: &Vector3<f64>, tri: [Vector3<f64>; 3], max: f64) -> Option<(f64, Vector3<f64>)> {
    let e1 = tri[1] - tri[0];
    let e2 = tri[2] - tri[0];
    let p = d.cross(&e2);
    let det = e1.dot(&p);
    if det.abs() < 1e-14 {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - tri[0];
    let u = s.dot(&p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(&e1);
    let v = d.dot(&q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = e2.dot(&q) * inv;
    if t < 0.0 || t > max {
        return None;
    }
    let mut n = e1.cross(&e2).normalize();
    if n.dot(d) > 0.0 {
        n = -n;
    }
    Some((t, n))
}

fn v2<const D: usize>(v: &Vector<D>) -> Vector2<f64> {
    Vector2::new(v[0], v[1])
}

fn v3<const D: usize>(v: &Vector<D>) -> Vector3<f64> {
    Vector3::new(v[0], v[1], if D > 2 { v[2] } else { 0.0 })
}

fn lift<const D: usize>(v: &Vector3<f64>) -> Vector<D> {
    Vector::<D>::from_fn(|i, _| v[i])
}

/// The nearest hit of a ray with the segments of a polyline (`closed`:
/// also the segment from the last vertex back to the first), as a
/// `D`-dimensional hit in the ground plane.
fn ray_polyline<const D: usize>(
    o: &Vector<D>,
    d: &Vector<D>,
    points: &[Vector2<f64>],
    closed: bool,
    max: f64,
) -> Option<(f64, Vector<D>)> {
    let (o2, d2) = (v2(o), v2(d));
    let n = points.len();
    let segments = if closed { n } else { n.saturating_sub(1) };
    let mut best: Option<(f64, Vector2<f64>)> = None;
    for i in 0..segments {
        if let Some(h) = ray_segment(&o2, &d2, &points[i], &points[(i + 1) % n], max) {
            if best.is_none_or(|b| h.0 < b.0) {
                best = Some(h);
            }
        }
    }
    best.map(|(t, n)| (t, lift(&Vector3::new(n.x, n.y, 0.0))))
}

/// Intersects one shape.
fn ray_shape<const D: usize>(shape: &Shape<D>, o: &Vector<D>, d: &Vector<D>, max: f64) -> Option<(f64, Vector<D>)> {
    match shape {
        Shape::Polygon(poly) => ray_polyline(o, d, poly, true, max),
        Shape::Box(lo, hi) => ray_box(o, d, lo, hi, max),
        Shape::Circle { center, radius, height } => {
            if D == 2 {
                return ray_circle(&v2(o), &v2(d), center, *radius, max)
                    .map(|(t, n)| (t, lift(&Vector3::new(n.x, n.y, 0.0))));
            }
            let (o3, d3) = (v3(o), v3(d));
            let mut best: Option<(f64, Vector3<f64>)> = None;
            // Side: solve in the ground plane, then check the height.
            let horizontal = Vector2::new(d3.x, d3.y);
            if let Some((t, n)) = ray_circle(&v2(o), &horizontal, center, *radius, max) {
                let z = o3.z + d3.z * t;
                if z >= height.0 && z <= height.1 {
                    best = Some((t, Vector3::new(n.x, n.y, 0.0)));
                }
            }
            // Caps.
            for (z, nz) in [(height.0, -1.0), (height.1, 1.0)] {
                if d3.z.abs() > 1e-15 {
                    let t = (z - o3.z) / d3.z;
                    let p = o3 + d3 * t;
                    if t >= 0.0
                        && t <= max
                        && (Vector2::new(p.x, p.y) - center).norm() <= *radius
                        && best.is_none_or(|b| t < b.0)
                    {
                        best = Some((t, Vector3::new(0.0, 0.0, if d3.z * nz > 0.0 { -nz } else { nz })));
                    }
                }
            }
            best.map(|(t, n)| (t, lift(&n)))
        }
        Shape::Mesh(mesh) => {
            let (o3, d3) = (v3(o), v3(d));
            let mut best: Option<(f64, Vector3<f64>)> = None;
            for tri in &mesh.triangles {
                if let Some(h) = ray_triangle(&o3, &d3, tri.map(|i| mesh.vertices[i]), max) {
                    if best.is_none_or(|b| h.0 < b.0) {
                        best = Some(h);
                    }
                }
            }
            best.map(|(t, n)| (t, lift(&n)))
        }
        Shape::Facade(line) => ray_polyline(o, d, line, false, max),
    }
}

impl<const D: usize> World<D> {
    /// The first ground-truth surface along `origin + t dir` (unit `dir`),
    /// `t <= max`: target, obstacle or (3D) ground.
    pub fn raycast(&self, origin: &Vector<D>, dir: &Vector<D>, max: f64) -> Option<TruthHit<D>> {
        let mut best = None;
        for s in &self.mission.target_shapes {
            closer(&mut best, ray_shape(s, origin, dir, max), Surface::Target);
        }
        for (k, s) in self.obstacles.iter().enumerate() {
            closer(&mut best, ray_shape(s, origin, dir, max), Surface::Obstacle(k));
        }
        if D == 3 && dir[2] < -1e-12 {
            let t = (self.mission.lo[2] - origin[2]) / dir[2];
            if t >= 0.0 && t <= max {
                let mut n = Vector::<D>::zeros();
                n[2] = 1.0;
                closer(&mut best, Some((t, n)), Surface::Ground);
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_hit_where_geometry_says() {
        let o = Vector2::new(0.0, 0.0);
        let d = Vector2::new(1.0, 0.0);
        let (t, n) = ray_segment(&o, &d, &Vector2::new(3.0, -1.0), &Vector2::new(3.0, 1.0), 10.0).unwrap();
        assert!((t - 3.0).abs() < 1e-12 && (n - Vector2::new(-1.0, 0.0)).norm() < 1e-12);
        let (t, _) = ray_circle(&o, &d, &Vector2::new(5.0, 0.0), 1.0, 10.0).unwrap();
        assert!((t - 4.0).abs() < 1e-12);
        assert!(ray_circle(&o, &d, &Vector2::new(5.0, 2.0), 1.0, 10.0).is_none());
        let (t, n) = ray_box(&o, &d, &Vector2::new(2.0, -1.0), &Vector2::new(4.0, 1.0), 10.0).unwrap();
        assert!((t - 2.0).abs() < 1e-12 && n == Vector2::new(-1.0, 0.0));
        assert!(ray_box(&o, &d, &Vector2::new(2.0, -1.0), &Vector2::new(4.0, 1.0), 1.5).is_none());
        let tri = [Vector3::new(2.0, -1.0, -1.0), Vector3::new(2.0, 1.0, -1.0), Vector3::new(2.0, 0.0, 1.0)];
        let (t, _) = ray_triangle(&Vector3::zeros(), &Vector3::x(), tri, 10.0).unwrap();
        assert!((t - 2.0).abs() < 1e-12);
    }
}
