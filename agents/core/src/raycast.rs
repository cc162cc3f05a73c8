//! Ray casting against target and obstacle coordinates (Sec. IV-B).
//!
//! The scene is a set of spheres: one of radius `c_r` around every target
//! coordinate, one of the obstacle radius around every occupied map cell.
//! A ray stops at the first sphere it meets, or at `d_max`.
//!
//! * [`cast_reference`] is the paper's Algorithm 1 as written: every ray is
//!   tested against every coordinate, in order, keeping the nearest hit.
//! * [`SphereGrid::cast`] is the fast path: spheres are bucketed into a
//!   uniform grid and each ray walks the grid cells it crosses (a 3D-DDA,
//!   Amanatides & Woo), testing only the spheres of those cells with the very
//!   same [`ray_sphere`] function, and stopping once the nearest hit lies
//!   before the cell it has finished. It returns the same first hit as the
//!   reference for every ray (ties go to the lower sphere index in both);
//!   `tests/raycast_equivalence.rs` checks that on random scenes.
//!
//! A voxel/grid traversal was chosen over a BVH: the scene is a set of equal
//! spheres on (or near) a regular lattice, for which a uniform grid has O(1)
//! construction per sphere and a tiny per-cell cost; see BENCHMARKS.md.

use crate::math::Vector;
use crate::occupancy::cell_key;

/// What a ray ended on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HitKind {
    /// Target coordinate `T[i]`.
    Target(u32),
    /// Obstacle coordinate `i` (index into the scene's obstacle list).
    Obstacle(u32),
    /// Nothing within `d_max`.
    Miss,
}

/// The end of one ray: the sample coordinate `x_s` and its label.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayHit<const D: usize> {
    /// Terminal coordinate `x_s`.
    pub point: Vector<D>,
    /// Distance from the viewpoint to `x_s`.
    pub distance: f64,
    /// What the ray ended on (`y_s = 1` iff `Target`).
    pub kind: HitKind,
}

/// Spheres to cast against: target coordinates first, then obstacles.
#[derive(Debug, Clone)]
pub struct SphereScene<const D: usize> {
    /// Sphere centres: `n_target` target coordinates, then obstacle cells.
    pub centers: Vec<Vector<D>>,
    /// How many leading centres are target coordinates.
    pub n_target: usize,
    /// `c_r`.
    pub target_radius: f64,
    /// Radius around obstacle cells.
    pub obstacle_radius: f64,
}

impl<const D: usize> SphereScene<D> {
    /// Builds a scene from target points and obstacle cell centres.
    pub fn new(target: &[Vector<D>], obstacles: &[Vector<D>], target_radius: f64, obstacle_radius: f64) -> Self {
        let mut centers = Vec::with_capacity(target.len() + obstacles.len());
        centers.extend_from_slice(target);
        centers.extend_from_slice(obstacles);
        SphereScene { centers, n_target: target.len(), target_radius, obstacle_radius }
    }

    #[inline]
    fn radius(&self, i: usize) -> f64 {
        if i < self.n_target {
            self.target_radius
        } else {
            self.obstacle_radius
        }
    }

    #[inline]
    fn kind(&self, i: usize) -> HitKind {
        if i < self.n_target {
            HitKind::Target(i as u32)
        } else {
            HitKind::Obstacle((i - self.n_target) as u32)
        }
    }
}

/// Algorithm 1, lines 3-11, for one coordinate `z`, exactly as written:
/// the distance `d_intersect` from `p` to the nearer intersection `h_min` of
/// the ray `p + t u` with the sphere of radius `c_r` around `z`, if the
/// sphere lies ahead (`d_z > 0`) and the ray passes within `c_r` of `z`.
/// Kept as the literal statement of the paper; both casting paths use
/// [`ray_sphere`], which computes the same quantities with fewer operations.
pub fn ray_sphere_literal<const D: usize>(
    p: &Vector<D>,
    u: &Vector<D>,
    z: &Vector<D>,
    c_r: f64,
) -> Option<(f64, Vector<D>)> {
    let d_z = (z - p).dot(u);
    if d_z > 0.0 {
        let h_closest = p + u * d_z;
        let d_center = (h_closest - z).norm();
        if d_center < c_r {
            let d_chord = (c_r * c_r - d_center * d_center).sqrt();
            let h_near = h_closest - u * d_chord;
            let h_far = h_closest + u * d_chord;
            let d_near = (h_near - p).norm();
            let d_far = (h_far - p).norm();
            return Some(if d_near <= d_far { (d_near, h_near) } else { (d_far, h_far) });
        }
    }
    None
}

/// Algorithm 1, lines 3-11, algebraically simplified: with `w = z - p` and
/// a unit `u`, `d_center^2 = |w|^2 - d_z^2`, the two candidates `H` lie at
/// ray parameters `d_z -+ d_chord`, and since `d_z > 0` the nearer one is
/// always `h_min = p + (d_z - d_chord) u`, at distance `|d_z - d_chord|`.
/// Returns `(d_intersect, t)` with `h_min = p + t u`. Agrees with
/// [`ray_sphere_literal`] to rounding (unit test below).
#[inline]
pub fn ray_sphere<const D: usize>(p: &Vector<D>, u: &Vector<D>, z: &Vector<D>, c_r: f64) -> Option<(f64, f64)> {
    ray_sphere_r2(p, u, z, c_r * c_r)
}

/// [`ray_sphere`] with the squared radius given (the grid stores it).
#[inline(always)]
fn ray_sphere_r2<const D: usize>(p: &Vector<D>, u: &Vector<D>, z: &Vector<D>, r2: f64) -> Option<(f64, f64)> {
    let w = z - p;
    let d_z = w.dot(u);
    if d_z > 0.0 {
        let center2 = w.norm_squared() - d_z * d_z;
        if center2 < r2 {
            let t = d_z - (r2 - center2.max(0.0)).sqrt();
            return Some((t.abs(), t));
        }
    }
    None
}

/// Algorithm 1 over every coordinate of the scene, for every ray: the
/// reference path.
pub fn cast_reference<const D: usize>(
    scene: &SphereScene<D>,
    p: &Vector<D>,
    dirs: &[Vector<D>],
    d_max: f64,
    out: &mut Vec<RayHit<D>>,
) {
    out.clear();
    for u in dirs {
        let mut hit = RayHit { point: p + u * d_max, distance: d_max, kind: HitKind::Miss };
        for (i, z) in scene.centers.iter().enumerate() {
            if let Some((d, t)) = ray_sphere(p, u, z, scene.radius(i)) {
                if d < hit.distance {
                    hit = RayHit { point: p + u * t, distance: d, kind: scene.kind(i) };
                }
            }
        }
        out.push(hit);
    }
}

/// The cells of `centres` (centres of occupied cells of edge `res`, each
/// cast as a sphere of `radius`) that a ray can hit first: those with a
/// free face neighbour. When `radius > res sqrt(D) / 2`, every point of an
/// inner cell's sphere surface lies strictly inside the sphere of a face
/// neighbour (for the surface point `c + r n`, take the axis `a` with
/// `|n_a| >= 1 / sqrt(D)`: its distance to the neighbour `c + res e_a` is
/// below `r`), so a ray from outside every sphere enters that neighbour
/// first and the inner sphere is never the nearest hit. A solid obstacle is
/// then cast as its shell only. For a smaller radius every cell is kept.
pub fn surface_cells<const D: usize>(centres: &[Vector<D>], res: f64, radius: f64) -> Vec<Vector<D>> {
    if !(res > 0.0 && radius > res * (D as f64).sqrt() / 2.0 * (1.0 + 1e-9)) {
        return centres.to_vec();
    }
    let keys: std::collections::HashSet<[i64; D]> = centres.iter().map(|c| cell_key(c, res)).collect();
    centres
        .iter()
        .filter(|c| {
            let k = cell_key(c, res);
            !(0..D).all(|a| {
                [-1, 1].iter().all(|&s| {
                    let mut n = k;
                    n[a] += s;
                    keys.contains(&n)
                })
            })
        })
        .copied()
        .collect()
}

/// A uniform grid over the spheres of a scene: the fast path.
#[derive(Debug, Clone)]
pub struct SphereGrid<const D: usize> {
    scene: SphereScene<D>,
    lo: Vector<D>,
    cell: f64,
    dims: [usize; D],
    /// Flat-index step per axis.
    strides: [usize; D],
    /// CSR: the spheres of cell `c` are `slots[starts[c]..starts[c + 1]]`,
    /// ascending by index.
    starts: Vec<u32>,
    /// Each cell's spheres, copied in place (centre, squared radius, index):
    /// a cell's tests read one contiguous run, with no lookup per sphere.
    slots: Vec<Slot<D>>,
}

/// One sphere as a cell lists it.
#[derive(Debug, Clone, Copy)]
struct Slot<const D: usize> {
    center: Vector<D>,
    r2: f64,
    index: u32,
}

impl<const D: usize> SphereGrid<D> {
    /// Buckets the scene's spheres into cells of edge `cell` (a good choice
    /// is about the target resolution, and at least the larger radius).
    pub fn new(scene: SphereScene<D>, cell: f64) -> Self {
        let r_max = scene.target_radius.max(scene.obstacle_radius);
        let cell = cell.max(r_max).max(1e-6);
        let mut lo = Vector::<D>::repeat(0.0);
        let mut hi = Vector::<D>::repeat(1.0);
        if let Some(first) = scene.centers.first() {
            lo = *first;
            hi = *first;
            for c in &scene.centers {
                lo = lo.inf(c);
                hi = hi.sup(c);
            }
        }
        lo -= Vector::<D>::repeat(r_max + 1e-9);
        hi += Vector::<D>::repeat(r_max + 1e-9);
        let mut dims = [1usize; D];
        for a in 0..D {
            dims[a] = (((hi[a] - lo[a]) / cell).ceil() as usize).max(1);
        }
        let n_cells: usize = dims.iter().product();
        let mut counts = vec![0u32; n_cells + 1];
        let visit = |i: usize, f: &mut dyn FnMut(usize)| {
            let r = scene.radius(i);
            let c = &scene.centers[i];
            let mut a_lo = [0usize; D];
            let mut a_hi = [0usize; D];
            for a in 0..D {
                a_lo[a] = Self::axis_cell(lo[a], cell, dims[a], c[a] - r);
                a_hi[a] = Self::axis_cell(lo[a], cell, dims[a], c[a] + r);
            }
            let mut idx = a_lo;
            loop {
                // Only cells the ball itself reaches (not every cell of its
                // bounding box): the traversal's stopping rule needs the
                // sphere listed in every cell holding a point of the ball.
                let mut flat = 0;
                let mut d2 = 0.0;
                for a in (0..D).rev() {
                    flat = flat * dims[a] + idx[a];
                    let c_lo = lo[a] + cell * idx[a] as f64;
                    let gap = (c_lo - c[a]).max(c[a] - (c_lo + cell)).max(0.0);
                    d2 += gap * gap;
                }
                if d2 <= r * r * (1.0 + 1e-9) + 1e-12 {
                    f(flat);
                }
                let mut a = 0;
                loop {
                    if a == D {
                        return;
                    }
                    if idx[a] < a_hi[a] {
                        idx[a] += 1;
                        break;
                    }
                    idx[a] = a_lo[a];
                    a += 1;
                }
            }
        };
        for i in 0..scene.centers.len() {
            visit(i, &mut |flat| counts[flat + 1] += 1);
        }
        for c in 0..n_cells {
            counts[c + 1] += counts[c];
        }
        let starts = counts.clone();
        let mut fill = counts;
        let blank = Slot { center: Vector::<D>::zeros(), r2: 0.0, index: 0 };
        let mut slots = vec![blank; starts[n_cells] as usize];
        for i in 0..scene.centers.len() {
            let r = scene.radius(i);
            let slot = Slot { center: scene.centers[i], r2: r * r, index: i as u32 };
            visit(i, &mut |flat| {
                slots[fill[flat] as usize] = slot;
                fill[flat] += 1;
            });
        }
        let mut strides = [1usize; D];
        for a in 1..D {
            strides[a] = strides[a - 1] * dims[a - 1];
        }
        SphereGrid { scene, lo, cell, dims, strides, starts, slots }
    }

    /// The scene the grid was built from.
    pub fn scene(&self) -> &SphereScene<D> {
        &self.scene
    }

    #[inline]
    fn axis_cell(lo: f64, cell: f64, dim: usize, x: f64) -> usize {
        (((x - lo) / cell).floor().max(0.0) as usize).min(dim - 1)
    }

    /// Casts every ray; same result as [`cast_reference`] on the same scene.
    pub fn cast(&self, p: &Vector<D>, dirs: &[Vector<D>], d_max: f64, out: &mut Vec<RayHit<D>>) {
        out.clear();
        for u in dirs {
            out.push(self.cast_one(p, u, d_max));
        }
    }

    /// Casts one ray.
    pub fn cast_one(&self, p: &Vector<D>, u: &Vector<D>, d_max: f64) -> RayHit<D> {
        let miss = RayHit { point: p + u * d_max, distance: d_max, kind: HitKind::Miss };
        // Clip the ray to the grid's box (slab test).
        let mut t0: f64 = 0.0;
        let mut t1: f64 = d_max;
        for a in 0..D {
            let hi = self.lo[a] + self.cell * self.dims[a] as f64;
            if u[a].abs() < 1e-15 {
                if p[a] < self.lo[a] || p[a] > hi {
                    return miss;
                }
            } else {
                let inv = 1.0 / u[a];
                let (mut ta, mut tb) = ((self.lo[a] - p[a]) * inv, (hi - p[a]) * inv);
                if ta > tb {
                    std::mem::swap(&mut ta, &mut tb);
                }
                t0 = t0.max(ta);
                t1 = t1.min(tb);
            }
        }
        if t0 > t1 {
            return miss;
        }
        let start = p + u * t0;
        let mut idx = [0usize; D];
        let mut step = [0isize; D];
        let mut t_max = [f64::INFINITY; D];
        let mut t_delta = [f64::INFINITY; D];
        let mut flat = 0;
        for a in 0..D {
            idx[a] = Self::axis_cell(self.lo[a], self.cell, self.dims[a], start[a]);
            flat += idx[a] * self.strides[a];
            if u[a] > 1e-15 {
                step[a] = 1;
                let boundary = self.lo[a] + self.cell * (idx[a] + 1) as f64;
                t_max[a] = (boundary - p[a]) / u[a];
                t_delta[a] = self.cell / u[a];
            } else if u[a] < -1e-15 {
                step[a] = -1;
                let boundary = self.lo[a] + self.cell * idx[a] as f64;
                t_max[a] = (boundary - p[a]) / u[a];
                t_delta[a] = -self.cell / u[a];
            }
        }
        let mut best_d = d_max;
        let mut best_t = 0.0;
        let mut best_idx = u32::MAX;
        loop {
            let (s, e) = (self.starts[flat] as usize, self.starts[flat + 1] as usize);
            for slot in &self.slots[s..e] {
                if let Some((d, t)) = ray_sphere_r2(p, u, &slot.center, slot.r2) {
                    if d < best_d || (d == best_d && slot.index < best_idx) {
                        best_d = d;
                        best_t = t;
                        best_idx = slot.index;
                    }
                }
            }
            // Leave the cell through the nearest boundary. Every array is
            // indexed by loop constants only, so the traversal state can
            // stay in registers.
            let mut axis = 0;
            let mut t_exit = t_max[0];
            for (a, &t) in t_max.iter().enumerate().skip(1) {
                if t < t_exit {
                    t_exit = t;
                    axis = a;
                }
            }
            if best_d < t_exit || t_exit > t1 {
                break;
            }
            let mut inside = true;
            for a in 0..D {
                if a == axis {
                    let next = idx[a] as isize + step[a];
                    inside = next >= 0 && next < self.dims[a] as isize;
                    idx[a] = next as usize;
                    flat = flat.wrapping_add_signed(step[a] * self.strides[a] as isize);
                    t_max[a] += t_delta[a];
                }
            }
            if !inside {
                break;
            }
        }
        if best_idx == u32::MAX {
            miss
        } else {
            RayHit { point: p + u * best_t, distance: best_d, kind: self.scene.kind(best_idx as usize) }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    #[test]
    fn nearest_sphere_wins_and_labels_target() {
        let target = [Vector2::new(10.0, 0.0)];
        let obstacles = [Vector2::new(5.0, 0.0), Vector2::new(5.0, 3.0)];
        let scene = SphereScene::new(&target, &obstacles, 0.5, 0.5);
        let p = Vector2::new(0.0, 0.0);
        let dirs = [Vector2::new(1.0, 0.0), Vector2::new(10.0, 0.4).normalize()];
        let mut out = Vec::new();
        cast_reference(&scene, &p, &dirs, 25.0, &mut out);
        assert_eq!(out[0].kind, HitKind::Obstacle(0));
        assert!((out[0].distance - 4.5).abs() < 1e-12);
        // The second ray passes 0.2 m from the obstacle at (5,0): blocked too.
        assert_eq!(out[1].kind, HitKind::Obstacle(0));
        let grid = SphereGrid::new(scene, 1.0);
        let mut fast = Vec::new();
        grid.cast(&p, &dirs, 25.0, &mut fast);
        assert_eq!(out, fast);
    }

    #[test]
    fn simplified_ray_sphere_agrees_with_the_literal_algorithm() {
        let mut state = 12345u64;
        let mut next = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) * 20.0 - 10.0
        };
        let mut hits = 0;
        for _ in 0..20000 {
            let p = nalgebra::Vector3::new(next(), next(), next());
            let u = nalgebra::Vector3::new(next(), next(), next()).normalize();
            let z = p + u * next().abs() + nalgebra::Vector3::new(next(), next(), next()) * 0.05;
            let r = next().abs() * 0.1 + 0.05;
            let a = ray_sphere_literal(&p, &u, &z, r);
            let b = ray_sphere(&p, &u, &z, r);
            match (a, b) {
                (Some((da, ha)), Some((db, t))) => {
                    hits += 1;
                    assert!((da - db).abs() < 1e-9 && (ha - (p + u * t)).norm() < 1e-9);
                }
                (None, None) => {}
                // Grazing rays may fall either side of c_r by rounding.
                (Some((_, _)), None) | (None, Some((_, _))) => {
                    let d_z = (z - p).dot(&u);
                    let c = ((z - p).norm_squared() - d_z * d_z).max(0.0).sqrt();
                    assert!((c - r).abs() < 1e-9 || d_z.abs() < 1e-9);
                }
            }
        }
        assert!(hits > 1000);
    }

    #[test]
    fn ray_beyond_range_misses() {
        let scene = SphereScene::new(&[Vector2::new(30.0, 0.0)], &[], 0.5, 0.5);
        let mut out = Vec::new();
        let p = Vector2::new(0.0, 0.0);
        cast_reference(&scene, &p, &[Vector2::new(1.0, 0.0)], 25.0, &mut out);
        assert_eq!(out[0].kind, HitKind::Miss);
        assert_eq!(out[0].distance, 25.0);
        let grid = SphereGrid::new(scene, 1.0);
        assert_eq!(grid.cast_one(&p, &Vector2::new(1.0, 0.0), 25.0).kind, HitKind::Miss);
    }
}
