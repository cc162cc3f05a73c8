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
    /// The connected parts of `group` (point indices): single linkage of
    /// points at most `gap` apart that `linked` (given two point indices)
    /// accepts, through a hash grid of cell `gap`. Each part sorted as
    /// `group` is, parts ordered by their first point in `group`.
    pub fn connected_parts(&self, group: &[u32], gap: f64, linked: impl Fn(usize, usize) -> bool) -> Vec<Vec<u32>> {
        let cell = |p: &Vector<D>| -> [i64; D] { std::array::from_fn(|a| (p[a] / gap).floor() as i64) };
        let mut grid: std::collections::BTreeMap<[i64; D], Vec<usize>> = std::collections::BTreeMap::new();
        for (k, &i) in group.iter().enumerate() {
            grid.entry(cell(&self.points[i as usize])).or_default().push(k);
        }
        let mut parent: Vec<usize> = (0..group.len()).collect();
        fn root(parent: &mut [usize], mut x: usize) -> usize {
            while parent[x] != x {
                parent[x] = parent[parent[x]];
                x = parent[x];
            }
            x
        }
        for (k, &i) in group.iter().enumerate() {
            let p = self.points[i as usize];
            let c = cell(&p);
            // The 3^D neighbouring cells.
            for code in 0..3usize.pow(D as u32) {
                let mut n = c;
                let mut rest = code;
                for v in n.iter_mut() {
                    *v += (rest % 3) as i64 - 1;
                    rest /= 3;
                }
                for &other in grid.get(&n).into_iter().flatten() {
                    let j = group[other] as usize;
                    if other > k && (self.points[j] - p).norm() <= gap && linked(i as usize, j) {
                        let (a, b) = (root(&mut parent, k), root(&mut parent, other));
                        parent[a.max(b)] = a.min(b);
                    }
                }
            }
        }
        let mut parts: std::collections::BTreeMap<usize, Vec<u32>> = std::collections::BTreeMap::new();
        for (k, &i) in group.iter().enumerate() {
            let r = root(&mut parent, k);
            parts.entry(r).or_default().push(i);
        }
        parts.into_values().collect()
    }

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
            // A zero normal faces no way: no ray meets its point from the
            // front, so no photo could ever capture it.
            if n.norm() <= 1e-12 {
                return Err(CoreError::invalid(
                    format!("target.normals[{i}]"),
                    "is zero: a target point needs the direction its surface faces",
                ));
            }
        }
        let normals = normals.into_iter().map(|n| n / n.norm()).collect();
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

/// Points on the triangle `a b c`, about `resolution` apart, as on a box
/// face: the triangle's largest angle, at `o`, spans a lattice of cells
/// along its two sides `o -> p` and `o -> q`, each side cut into equal
/// pieces at most `resolution` long. A cell inside the triangle gives its
/// centre; a cell the far side cuts gives the centroid of its part inside.
///
/// An obtuse triangle is first split in two right-angled ones by its
/// altitude. The cells' centres then form a lattice with sides at most
/// `resolution` at an angle from 60 to 90 degrees: its covering radius is
/// at most `resolution / sqrt(2)` (that of the square lattice), so spheres
/// of `c_r` at least that large leave no gap to see through away from the
/// cut cells (near them, `tests::mesh_points_cover_every_triangle`
/// measures it).
///
/// Splitting the triangle into `n^2` congruent copies instead, with `n` set
/// by the longest side, oversampled long thin triangles (a quad's halves):
/// 5 times the box faces' density on `house.obj`.
fn sample_triangle(a: &Vector3<f64>, b: &Vector3<f64>, c: &Vector3<f64>, resolution: f64, out: &mut Vec<Vector3<f64>>) {
    let (la, lb, lc) = ((c - b).norm(), (a - c).norm(), (b - a).norm());
    let (o, p, q) = if la >= lb && la >= lc {
        (a, b, c)
    } else if lb >= lc {
        (b, c, a)
    } else {
        (c, a, b)
    };
    if (p - o).dot(&(q - o)) < 0.0 {
        // Obtuse at `o`: its lattice's cells would be long thin rhombi. The
        // altitude from `o` splits it into two triangles right-angled at its
        // foot `f`.
        let pq = q - p;
        let f = p + pq * ((o - p).dot(&pq) / pq.norm_squared());
        sample_lattice(&f, o, p, resolution, out);
        sample_lattice(&f, q, o, resolution, out);
    } else {
        sample_lattice(o, p, q, resolution, out);
    }
}

/// [`sample_triangle`]'s lattice at the corner `o` (not obtuse) of `o p q`.
fn sample_lattice(o: &Vector3<f64>, p: &Vector3<f64>, q: &Vector3<f64>, resolution: f64, out: &mut Vec<Vector3<f64>>) {
    let (u, v) = (p - o, q - o);
    let nu = (u.norm() / resolution).ceil().max(1.0) as usize;
    let nv = (v.norm() / resolution).ceil().max(1.0) as usize;
    // In the coordinates (s, t) of `o + s u + t v`, the triangle is
    // `s, t >= 0, s + t <= 1`: an affine map, so centroids map to centroids.
    const EPS: f64 = 1e-12;
    for i in 0..nu {
        let (s0, s1) = (i as f64 / nu as f64, (i + 1) as f64 / nu as f64);
        for j in 0..nv {
            let (t0, t1) = (j as f64 / nv as f64, (j + 1) as f64 / nv as f64);
            if s0 + t0 >= 1.0 - EPS {
                break;
            }
            let (s, t) = if s1 + t1 <= 1.0 + EPS {
                (0.5 * (s0 + s1), 0.5 * (t0 + t1))
            } else {
                clipped_centroid([(s0, t0), (s1, t0), (s1, t1), (s0, t1)])
            };
            out.push(o + u * s + v * t);
        }
    }
}

/// The centroid of the part of a convex quadrilateral (counter-clockwise)
/// where `s + t <= 1`, which must have some of it.
fn clipped_centroid(quad: [(f64, f64); 4]) -> (f64, f64) {
    let inside = |(s, t): (f64, f64)| 1.0 - s - t;
    let mut poly: Vec<(f64, f64)> = Vec::with_capacity(5);
    for k in 0..4 {
        let (p, q) = (quad[k], quad[(k + 1) % 4]);
        let (fp, fq) = (inside(p), inside(q));
        if fp >= 0.0 {
            poly.push(p);
        }
        if (fp >= 0.0) != (fq >= 0.0) {
            let w = fp / (fp - fq);
            poly.push((p.0 + w * (q.0 - p.0), p.1 + w * (q.1 - p.1)));
        }
    }
    let (mut area, mut cs, mut ct) = (0.0, 0.0, 0.0);
    for k in 0..poly.len() {
        let (p, q) = (poly[k], poly[(k + 1) % poly.len()]);
        let cross = p.0 * q.1 - q.0 * p.1;
        area += cross;
        cs += (p.0 + q.0) * cross;
        ct += (p.1 + q.1) * cross;
    }
    if area.abs() < 1e-18 {
        // A sliver: the mean of its corners.
        let n = poly.len().max(1) as f64;
        return (poly.iter().map(|p| p.0).sum::<f64>() / n, poly.iter().map(|p| p.1).sum::<f64>() / n);
    }
    (cs / (3.0 * area), ct / (3.0 * area))
}

/// Points for the small triangles (`(centroid, normal)`): their
/// centroids, in order along the axes, each kept unless a kept one facing
/// the same way (normals within 30 degrees) lies within `SMALL_SPACING *
/// resolution`. Every surface point then lies within that distance plus
/// its triangle's reach (at most `2 resolution / 3`) of a target point.
/// One point per small triangle instead made the target as dense as the
/// mesh.
fn thin_small_triangles(
    small: &[(Vector3<f64>, Vector3<f64>)],
    resolution: f64,
    points: &mut Vec<Vector3<f64>>,
    normals: &mut Vec<Vector3<f64>>,
) {
    let spacing = SMALL_SPACING * resolution;
    let cube = |p: &Vector3<f64>| p.map(|x| (x / spacing).floor() as i64);
    let mut order: Vec<usize> = (0..small.len()).collect();
    order.sort_by(|&i, &j| {
        let (a, b) = (&small[i].0, &small[j].0);
        a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)).then(a.z.total_cmp(&b.z)).then(i.cmp(&j))
    });
    let mut kept: std::collections::HashMap<[i64; 3], Vec<usize>> = std::collections::HashMap::new();
    for i in order {
        let (p, n) = &small[i];
        let c = cube(p);
        let mut near = false;
        'search: for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    for &j in kept.get(&[c.x + dx, c.y + dy, c.z + dz]).map_or(&[][..], Vec::as_slice) {
                        if (small[j].0 - p).norm() < spacing && small[j].1.dot(n) >= 0.866 {
                            near = true;
                            break 'search;
                        }
                    }
                }
            }
        }
        if !near {
            kept.entry([c.x, c.y, c.z]).or_default().push(i);
            points.push(*p);
            normals.push(*n);
        }
    }
}

/// [`thin_small_triangles`]'s spacing, in resolutions.
const SMALL_SPACING: f64 = 0.7;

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

    /// Discretizes a triangle mesh at the box faces' density (about one
    /// point per `resolution^2`), each point with its triangle's normal (from
    /// the winding): a triangle longer than the resolution by
    /// [`sample_triangle`], smaller ones by [`thin_small_triangles`].
    /// Downward-facing triangles at or below `ground` are left out.
    pub fn from_mesh(mesh: &TriangleMesh, resolution: f64, ground: Option<f64>) -> Result<Self, CoreError> {
        check_resolution(resolution)?;
        let mut points = Vec::new();
        let mut normals = Vec::new();
        // Triangles no longer than the resolution (a scanned or finely
        // tessellated model): (centroid, normal).
        let mut small = Vec::new();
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
            if (b - a).norm().max((c - b).norm()).max((a - c).norm()) <= resolution {
                small.push(((a + b + c) / 3.0, normal));
                continue;
            }
            sample_triangle(&a, &b, &c, resolution, &mut points);
            normals.resize(points.len(), normal);
        }
        thin_small_triangles(&small, resolution, &mut points, &mut normals);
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

    /// The house of `deploy/missions/house.obj` and a few awkward
    /// triangles (a sliver, an obtuse one, one smaller than the resolution).
    fn meshes() -> Vec<TriangleMesh> {
        let house = crate::mesh::parse_obj(include_str!("../../../deploy/missions/house.obj")).unwrap();
        let tri = |v: [[f64; 3]; 3]| TriangleMesh {
            vertices: v.iter().map(|p| Vector3::new(p[0], p[1], p[2])).collect(),
            triangles: vec![[0, 1, 2]],
        };
        vec![
            house,
            tri([[0.0, 0.0, 0.0], [7.3, 0.0, 0.0], [3.1, 0.4, 0.2]]),
            tri([[0.0, 0.0, 0.0], [5.0, 0.0, 1.0], [0.3, 2.9, 4.0]]),
            tri([[1.0, 1.0, 1.0], [1.2, 1.0, 1.0], [1.0, 1.3, 1.1]]),
            fine_wall(),
        ]
    }

    /// A 6 x 3 m wall, tilted about two axes, tessellated as a scanned
    /// model would be: 0.1 m triangles.
    fn fine_wall() -> TriangleMesh {
        let (nx, ny) = (60, 30);
        let tilt = |x: f64, y: f64| Vector3::new(x * 0.8, y, x * 0.6 + 0.3 * y);
        let mut m = TriangleMesh { vertices: Vec::new(), triangles: Vec::new() };
        for j in 0..=ny {
            for i in 0..=nx {
                m.vertices.push(tilt(0.1 * i as f64, 0.1 * j as f64));
            }
        }
        let v = |i: usize, j: usize| j * (nx + 1) + i;
        for j in 0..ny {
            for i in 0..nx {
                m.triangles.push([v(i, j), v(i + 1, j), v(i + 1, j + 1)]);
                m.triangles.push([v(i, j), v(i + 1, j + 1), v(i, j + 1)]);
            }
        }
        m
    }

    #[test]
    fn mesh_points_cover_every_triangle() {
        let r = 0.5;
        let mut rng = crate::rng::Rng::new(3);
        for (m, mesh) in meshes().iter().enumerate() {
            let t = Target::from_mesh(mesh, r, None).unwrap();
            let mut area = 0.0;
            let mut worst: f64 = 0.0;
            for tri in &mesh.triangles {
                let [a, b, c] = tri.map(|i| mesh.vertices[i]);
                area += 0.5 * (b - a).cross(&(c - a)).norm();
                for _ in 0..(40_000 / mesh.triangles.len()).max(100) {
                    let (mut x, mut y) = (rng.next_f64(), rng.next_f64());
                    if x + y > 1.0 {
                        (x, y) = (1.0 - x, 1.0 - y);
                    }
                    let p = a + (b - a) * x + (c - a) * y;
                    let near = t.points.iter().map(|q| (q - p).norm()).fold(f64::INFINITY, f64::min);
                    worst = worst.max(near);
                }
            }
            let density = t.len() as f64 * r * r / area;
            println!(
                "mesh {m}: {} points over {area:.1} m^2 ({density:.2} per resolution^2), farthest {worst:.3} m",
                t.len()
            );
            // Every point of the surface lies within the capture radius the
            // shipped missions use (0.4 at 0.5, 0.8 resolution): spheres
            // leave no gap to see through.
            assert!(worst <= 0.8 * r + 1e-9, "mesh {m}: a surface point {worst} m from the nearest target point");
            if m == 0 {
                // The house's walls and roof as a box's faces would be
                // sampled (about one point per resolution^2), and as well
                // covered (the square lattice's r / sqrt(2)).
                assert!(density < 1.2, "house: {density} points per resolution^2");
                assert!(worst <= r / 2f64.sqrt() + 1e-9, "house: {worst}");
            }
            if m == 4 {
                // 3 600 triangles of 0.1 m: one point each was 50 per
                // resolution^2.
                assert!(density < 2.5, "fine wall: {density} points per resolution^2");
            }
        }
    }

    #[test]
    fn empty_or_degenerate_input_is_a_typed_error() {
        assert!(Target::from_polygons(&[], 1.0).is_err());
        let line = vec![Vector2::new(0.0, 0.0), Vector2::new(1.0, 0.0), Vector2::new(2.0, 0.0)];
        assert!(matches!(Target::from_polygons(&[line], 1.0), Err(CoreError::Invalid { .. })));
        let nan = vec![Vector2::new(f64::NAN, 0.0), Vector2::new(1.0, 0.0), Vector2::new(0.0, 1.0)];
        assert!(Target::from_polygons(&[nan], 1.0).is_err());
        assert!(Target::<2>::from_points(vec![], vec![], 1.0).is_err());
        let zero = Target::from_points(vec![Vector2::new(0.0, 0.0)], vec![Vector2::zeros()], 1.0);
        assert!(matches!(&zero, Err(CoreError::Invalid { field, .. }) if field == "target.normals[0]"), "{zero:?}");
        let sq = vec![Vector2::new(0.0, 0.0), Vector2::new(1.0, 0.0), Vector2::new(0.0, 1.0)];
        assert!(Target::from_polygons(&[sq], 0.0).is_err());
    }
}
