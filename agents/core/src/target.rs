//! The target model: the known geometry to photograph, discretized into
//! target coordinates `T` (the paper's `T in R^{m x n_d}`) with outward
//! normals.
//!
//! Shapes: 2D polygons, 3D axis-aligned boxes and triangle meshes (see
//! [`crate::mesh`] for OBJ/STL parsing). Every shape is sampled at a
//! configurable `resolution` (metres between neighbouring target points).

use nalgebra::{Vector2, Vector3};

use crate::error::CoreError;
use crate::math::{check_finite, Vector};
use crate::mesh::TriangleMesh;

/// The discretized target: `m` points with unit outward normals.
#[derive(Debug, Clone)]
pub struct Target<const D: usize> {
    /// Target coordinates `T`.
    pub points: Vec<Vector<D>>,
    /// Unit outward surface normal at each point.
    pub normals: Vec<Vector<D>>,
    /// The sampling resolution the points were made with.
    pub resolution: f64,
}

impl<const D: usize> Target<D> {
    /// Builds a target from explicit points and normals, validating them.
    pub fn from_points(points: Vec<Vector<D>>, normals: Vec<Vector<D>>, resolution: f64) -> Result<Self, CoreError> {
        check_resolution(resolution)?;
        if points.is_empty() {
            return Err(CoreError::invalid("target", "the target has no points"));
        }
        if points.len() != normals.len() {
            return Err(CoreError::invalid(
                "target.normals",
                format!("{} normals for {} points", normals.len(), points.len()),
            ));
        }
        for (i, (p, n)) in points.iter().zip(&normals).enumerate() {
            check_finite(&format!("target.points[{i}]"), p)?;
            check_finite(&format!("target.normals[{i}]"), n)?;
        }
        let normals = normals
            .into_iter()
            .map(|n| {
                let len = n.norm();
                if len > 0.0 {
                    n / len
                } else {
                    n
                }
            })
            .collect();
        Ok(Target { points, normals, resolution })
    }

    /// The number of target points `m`.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Always false for a validated target; kept for API completeness.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The centroid of the target points.
    pub fn centroid(&self) -> Vector<D> {
        let sum = self.points.iter().fold(Vector::<D>::zeros(), |a, p| a + p);
        sum / self.points.len() as f64
    }

    /// The weighted centroid (weights need not sum to one); `None` if all
    /// weights are zero.
    pub fn weighted_centroid(&self, weights: &[f64]) -> Option<Vector<D>> {
        let mut sum = Vector::<D>::zeros();
        let mut total = 0.0;
        for (p, w) in self.points.iter().zip(weights) {
            sum += p * *w;
            total += *w;
        }
        (total > 1e-12).then(|| sum / total)
    }

    /// Axis-aligned bounds `(min, max)` of the target points.
    pub fn bounds(&self) -> (Vector<D>, Vector<D>) {
        let mut lo = self.points[0];
        let mut hi = self.points[0];
        for p in &self.points {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        (lo, hi)
    }

    /// Appends another target's points (same dimension).
    pub fn merge(&mut self, other: Target<D>) {
        self.points.extend(other.points);
        self.normals.extend(other.normals);
        self.resolution = self.resolution.min(other.resolution);
    }
}

fn check_resolution(resolution: f64) -> Result<(), CoreError> {
    if resolution.is_finite() && resolution > 0.0 {
        Ok(())
    } else {
        Err(CoreError::invalid("target.resolution", format!("{resolution} is not a positive length")))
    }
}

impl Target<2> {
    /// Discretizes closed polygons (vertex lists, either orientation) into
    /// points along their edges, spaced at most `resolution` apart, with
    /// outward normals.
    pub fn from_polygons(polygons: &[Vec<Vector2<f64>>], resolution: f64) -> Result<Self, CoreError> {
        check_resolution(resolution)?;
        if polygons.is_empty() {
            return Err(CoreError::invalid("target", "no polygons given"));
        }
        let mut points = Vec::new();
        let mut normals = Vec::new();
        for (k, poly) in polygons.iter().enumerate() {
            if poly.len() < 3 {
                return Err(CoreError::invalid(
                    format!("target.polygon[{k}]"),
                    format!("a polygon needs at least 3 vertices, got {}", poly.len()),
                ));
            }
            for (i, v) in poly.iter().enumerate() {
                check_finite(&format!("target.polygon[{k}].points[{i}]"), v)?;
            }
            let area = signed_area(poly);
            if area.abs() < 1e-12 {
                return Err(CoreError::invalid(format!("target.polygon[{k}]"), "the polygon has zero area"));
            }
            // For a counter-clockwise polygon, the outward normal of edge a->b
            // is (dy, -dx); flip for clockwise input.
            let sign = area.signum();
            for i in 0..poly.len() {
                sample_edge(&poly[i], &poly[(i + 1) % poly.len()], sign, resolution, &mut points, &mut normals);
            }
        }
        Target::from_points(points, normals, resolution)
    }

    /// Discretizes open polylines (facades): only the listed walls are
    /// target. The outward normal of each segment `a -> b` is its right-hand
    /// side `(dy, -dx)`: list a facade's vertices from left to right as seen
    /// by a camera in front of it.
    pub fn from_polylines(lines: &[Vec<Vector2<f64>>], resolution: f64) -> Result<Self, CoreError> {
        check_resolution(resolution)?;
        let mut points = Vec::new();
        let mut normals = Vec::new();
        for (k, line) in lines.iter().enumerate() {
            if line.len() < 2 {
                return Err(CoreError::invalid(
                    format!("target.facades[{k}]"),
                    format!("a facade needs at least 2 vertices, got {}", line.len()),
                ));
            }
            for (i, v) in line.iter().enumerate() {
                check_finite(&format!("target.facades[{k}][{i}]"), v)?;
            }
            for w in line.windows(2) {
                sample_edge(&w[0], &w[1], 1.0, resolution, &mut points, &mut normals);
            }
        }
        Target::from_points(points, normals, resolution)
    }
}

/// Points at most `resolution` apart at the centres of equal pieces of the
/// edge `a -> b`, with normal `sign * (dy, -dx) / |b - a|` (its right-hand
/// side for `sign = 1`). Degenerate edges add nothing.
fn sample_edge(
    a: &Vector2<f64>,
    b: &Vector2<f64>,
    sign: f64,
    resolution: f64,
    points: &mut Vec<Vector2<f64>>,
    normals: &mut Vec<Vector2<f64>>,
) {
    let edge = b - a;
    let len = edge.norm();
    if len < 1e-12 {
        return;
    }
    let normal = Vector2::new(edge.y, -edge.x) * (sign / len);
    let n = (len / resolution).ceil().max(1.0) as usize;
    for s in 0..n {
        points.push(a + edge * ((s as f64 + 0.5) / n as f64));
        normals.push(normal);
    }
}

/// Signed area of a polygon (positive if counter-clockwise).
pub fn signed_area(poly: &[Vector2<f64>]) -> f64 {
    let mut a = 0.0;
    for i in 0..poly.len() {
        let p = poly[i];
        let q = poly[(i + 1) % poly.len()];
        a += p.x * q.y - q.x * p.y;
    }
    0.5 * a
}

impl Target<3> {
    /// Discretizes axis-aligned boxes into points on their faces, at most
    /// `resolution` apart. Faces whose outward normal points down and that
    /// lie at or below `ground` (if given) are left out: a building's floor
    /// cannot be photographed.
    pub fn from_boxes(
        boxes: &[(Vector3<f64>, Vector3<f64>)],
        resolution: f64,
        ground: Option<f64>,
    ) -> Result<Self, CoreError> {
        check_resolution(resolution)?;
        if boxes.is_empty() {
            return Err(CoreError::invalid("target", "no boxes given"));
        }
        let mut points = Vec::new();
        let mut normals = Vec::new();
        for (k, (lo, hi)) in boxes.iter().enumerate() {
            check_finite(&format!("target.box[{k}].min"), lo)?;
            check_finite(&format!("target.box[{k}].max"), hi)?;
            if (0..3).any(|a| hi[a] <= lo[a]) {
                return Err(CoreError::invalid(format!("target.box[{k}]"), "max must exceed min on every axis"));
            }
            for axis in 0..3 {
                for side in [-1.0, 1.0] {
                    if side < 0.0 && axis == 2 && ground.is_some_and(|g| lo[2] <= g + 1e-9) {
                        continue;
                    }
                    let u = (axis + 1) % 3;
                    let v = (axis + 2) % 3;
                    let nu = ((hi[u] - lo[u]) / resolution).ceil().max(1.0) as usize;
                    let nv = ((hi[v] - lo[v]) / resolution).ceil().max(1.0) as usize;
                    let mut normal = Vector3::zeros();
                    normal[axis] = side;
                    for i in 0..nu {
                        for j in 0..nv {
                            let mut p = Vector3::zeros();
                            p[axis] = if side < 0.0 { lo[axis] } else { hi[axis] };
                            p[u] = lo[u] + (hi[u] - lo[u]) * (i as f64 + 0.5) / nu as f64;
                            p[v] = lo[v] + (hi[v] - lo[v]) * (j as f64 + 0.5) / nv as f64;
                            points.push(p);
                            normals.push(normal);
                        }
                    }
                }
            }
        }
        Target::from_points(points, normals, resolution)
    }

    /// Discretizes a triangle mesh: each triangle is split into `n^2`
    /// congruent sub-triangles (`n` chosen so that sub-edges are at most
    /// `resolution` long) and a target point is placed at each centroid, with
    /// the triangle's normal (from its winding). Downward-facing triangles at
    /// or below `ground` are left out.
    pub fn from_mesh(mesh: &TriangleMesh, resolution: f64, ground: Option<f64>) -> Result<Self, CoreError> {
        check_resolution(resolution)?;
        let mut points = Vec::new();
        let mut normals = Vec::new();
        for tri in &mesh.triangles {
            let [a, b, c] = tri.map(|i| mesh.vertices[i]);
            let normal = (b - a).cross(&(c - a));
            let area2 = normal.norm();
            if area2 < 1e-12 {
                continue;
            }
            let normal = normal / area2;
            if let Some(g) = ground {
                if normal.z < -0.9 && a.z.max(b.z).max(c.z) <= g + 1e-9 {
                    continue;
                }
            }
            // Sub-edges at most `resolution`: every point of a sub-triangle
            // then lies within resolution / sqrt(3) of its centroid, so
            // spheres of c_r >= 0.6 resolution leave no gap to see through.
            let longest = (b - a).norm().max((c - b).norm()).max((a - c).norm());
            let n = (longest / resolution).ceil().max(1.0) as usize;
            let e1 = (b - a) / n as f64;
            let e2 = (c - a) / n as f64;
            for i in 0..n {
                for j in 0..(n - i) {
                    // Upward sub-triangle (i, j), (i+1, j), (i, j+1).
                    let base = a + e1 * i as f64 + e2 * j as f64;
                    points.push(base + (e1 + e2) / 3.0);
                    normals.push(normal);
                    if i + j + 1 < n {
                        // Downward sub-triangle (i+1, j), (i, j+1), (i+1, j+1).
                        points.push(base + (e1 + e2) * (2.0 / 3.0));
                        normals.push(normal);
                    }
                }
            }
        }
        if points.is_empty() {
            return Err(CoreError::invalid("target.mesh", "the mesh has no non-degenerate triangle"));
        }
        Target::from_points(points, normals, resolution)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polygon_normals_point_outward_for_either_orientation() {
        let ccw = vec![Vector2::new(0.0, 0.0), Vector2::new(4.0, 0.0), Vector2::new(4.0, 2.0), Vector2::new(0.0, 2.0)];
        let mut cw = ccw.clone();
        cw.reverse();
        for poly in [ccw, cw] {
            let t = Target::from_polygons(&[poly], 0.5).unwrap();
            assert_eq!(t.len(), 2 * (8 + 4));
            let c = Vector2::new(2.0, 1.0);
            for (p, n) in t.points.iter().zip(&t.normals) {
                assert!((p - c).dot(n) > 0.0, "normal at {p:?} points inward");
            }
        }
    }

    #[test]
    fn box_skips_floor_on_ground_and_spaces_points() {
        let b = (Vector3::new(0.0, 0.0, 0.0), Vector3::new(10.0, 1.0, 10.0));
        let t = Target::from_boxes(&[b], 0.5, Some(0.0)).unwrap();
        assert!(t.normals.iter().all(|n| n.z > -0.5));
        // top 20x2, +-x 2x20 each, +-y 20x20 each.
        assert_eq!(t.len(), 40 + 2 * 40 + 2 * 400);
    }

    #[test]
    fn empty_or_degenerate_input_is_a_typed_error() {
        assert!(Target::from_polygons(&[], 1.0).is_err());
        let line = vec![Vector2::new(0.0, 0.0), Vector2::new(1.0, 0.0), Vector2::new(2.0, 0.0)];
        assert!(matches!(Target::from_polygons(&[line], 1.0), Err(CoreError::Invalid { .. })));
        let nan = vec![Vector2::new(f64::NAN, 0.0), Vector2::new(1.0, 0.0), Vector2::new(0.0, 1.0)];
        assert!(Target::from_polygons(&[nan], 1.0).is_err());
        assert!(Target::<2>::from_points(vec![], vec![], 1.0).is_err());
        let sq = vec![Vector2::new(0.0, 0.0), Vector2::new(1.0, 0.0), Vector2::new(0.0, 1.0)];
        assert!(Target::from_polygons(&[sq], 0.0).is_err());
    }
}
