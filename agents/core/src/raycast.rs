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
//!   before the cell it has finished. Where no cell within `k` of the
//!   current one lists a sphere (its clearance), the ray crosses that empty
//!   cube in one jump. It returns the same first hit as the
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
            // `center2` below zero by rounding counts as zero: written as a
            // comparison, not `f64::max`, whose NaN rule costs five
            // instructions more (neither operand can be NaN here).
            let h = r2 - center2;
            let t = d_z - (if h > r2 { r2 } else { h }).sqrt();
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
    /// The far corner of the grid's box.
    hi: Vector<D>,
    cell: f64,
    inv_cell: f64,
    /// Walls crossed per unit of a ray's parameter along an axis of unit
    /// direction, a hair short: a jump's count of walls crossed may fall
    /// short by rounding (which is safe), never over.
    walls_per_t: f64,
    /// The cells per axis, as the traversal compares them (a cell index below zero
    /// wraps to above every one).
    dims_u32: [u32; D],
    /// Flat-index step per axis.
    strides: [usize; D],
    /// Per cell: where its spheres start in `slots` (ascending by index),
    /// how many there are, and its clearance, read with one load.
    cells: Vec<CellRecord>,
    /// Each cell's spheres, copied in place (centre, squared radius): a
    /// cell's tests read one contiguous run, with no lookup per sphere.
    slots: Vec<Slot<D>>,
    /// The scene index of each slot's sphere, read only on a hit.
    slot_index: Vec<u32>,
    /// Boxes of whole cells that hold every cell listing a sphere, apart
    /// where a whole layer of cells between them lists none (see
    /// [`cell_boxes`]). A ray from outside walks only its stretches
    /// inside them, nearest first, and skips the empty space between.
    boxes: Vec<CellBox<D>>,
}

/// A box of whole cells of a [`SphereGrid`], as coordinates (or as
/// offsets from a ray's start, in [`Relative`]).
#[derive(Debug, Clone, Copy)]
struct CellBox<const D: usize> {
    lo: Vector<D>,
    hi: Vector<D>,
}

/// A [`SphereGrid`]'s box and its first `n` [`CellBox`]es as offsets
/// from a point outside it, where rays start.
#[derive(Debug, Clone, Copy)]
struct Relative<const D: usize> {
    grid: CellBox<D>,
    boxes: [CellBox<D>; MAX_BOXES],
    n: usize,
}

/// At most this many [`CellBox`]es a grid (each costs a ray from outside
/// one slab test).
const MAX_BOXES: usize = 8;

/// A range of cells is split only where at least this many layers of cells
/// list nothing (a thinner gap costs a ray a jump or two, less than the
/// slab test of one more box).
const MIN_GAP: usize = 4;

/// A range of cells, `[lo, hi)` per axis.
type CellRange<const D: usize> = ([usize; D], [usize; D]);

/// Per axis, which layers of cells of a range hold a listed cell.
type Layers<const D: usize> = [Vec<bool>; D];

/// Ranges of cells (`[lo, hi)` per axis) that hold every cell listing a
/// sphere, each trimmed to its listed cells, split where a whole layer of
/// cells across a range lists none, until no range has such a layer or
/// there are [`MAX_BOXES`]. A sphere's cells are contiguous (every cell
/// its ball reaches), so no sphere is split between two ranges.
fn cell_boxes<const D: usize>(listed: &[bool], dims: &[usize; D], strides: &[usize; D]) -> Vec<CellRange<D>> {
    // The layers of each axis within `range` holding a listed cell.
    let profile = |lo: &[usize; D], hi: &[usize; D]| -> Layers<D> {
        let mut layers: Layers<D> = std::array::from_fn(|a| vec![false; hi[a] - lo[a]]);
        let mut idx = *lo;
        loop {
            let flat: usize = (0..D).map(|a| idx[a] * strides[a]).sum();
            if listed[flat] {
                for a in 0..D {
                    layers[a][idx[a] - lo[a]] = true;
                }
            }
            let mut a = 0;
            loop {
                if a == D {
                    return layers;
                }
                idx[a] += 1;
                if idx[a] < hi[a] {
                    break;
                }
                idx[a] = lo[a];
                a += 1;
            }
        }
    };
    // `range` shrunk to its listed cells, with its profile; none if empty.
    let trim = |lo: [usize; D], hi: [usize; D]| -> Option<(CellRange<D>, Layers<D>)> {
        if (0..D).any(|a| lo[a] >= hi[a]) {
            return None;
        }
        let layers = profile(&lo, &hi);
        let (mut tlo, mut thi) = (lo, hi);
        for a in 0..D {
            let first = layers[a].iter().position(|&l| l)?;
            let last = layers[a].iter().rposition(|&l| l)?;
            tlo[a] = lo[a] + first;
            thi[a] = lo[a] + last + 1;
        }
        let layers = std::array::from_fn(|a| layers[a][tlo[a] - lo[a]..thi[a] - lo[a]].to_vec());
        Some(((tlo, thi), layers))
    };
    let mut done = Vec::new();
    let mut work: Vec<_> = trim([0; D], *dims).into_iter().collect();
    while let Some(((lo, hi), layers)) = work.pop() {
        // The first run of at least `MIN_GAP` empty layers inside the
        // range, along any axis.
        let gap = (0..D).find_map(|a| {
            let mut j = 0;
            while let Some(start) = layers[a][j..].iter().position(|&l| !l).map(|k| j + k) {
                let end = start + layers[a][start..].iter().position(|&l| l).unwrap_or(layers[a].len() - start);
                if end - start >= MIN_GAP {
                    return Some((a, start, end));
                }
                j = end;
            }
            None
        });
        match gap {
            Some((a, j, end)) if done.len() + work.len() + 2 <= MAX_BOXES => {
                let (mut left_hi, mut right_lo) = (hi, lo);
                left_hi[a] = lo[a] + j;
                right_lo[a] = lo[a] + end;
                work.extend(trim(lo, left_hi));
                work.extend(trim(right_lo, hi));
            }
            _ => done.push((lo, hi)),
        }
    }
    done
}

/// One grid cell: its spheres are `slots[start..start + len]`. Its
/// clearance is its Chebyshev distance in cells to the nearest cell that
/// lists a sphere, capped at [`MAX_CLEARANCE`]: the cube of half-width
/// `clearance - 1` around the cell lists none, and a ray crosses that cube
/// in one jump.
#[derive(Debug, Clone, Copy)]
struct CellRecord {
    start: u32,
    /// `len << 8 | clearance`: 8 bytes a cell keep the cells of a scene
    /// like the paper's in the second-level cache.
    len_clearance: u32,
}

impl CellRecord {
    #[inline(always)]
    fn len(self) -> u32 {
        self.len_clearance >> 8
    }

    #[inline(always)]
    fn clearance(self) -> u8 {
        self.len_clearance as u8
    }
}

/// The cap of [`SphereGrid`]'s clearance: a ray jumps at most
/// `MAX_CLEARANCE - 1` cells along each axis at once.
const MAX_CLEARANCE: u8 = 8;

/// The clearance of every cell (see [`SphereGrid`]): the Chebyshev distance
/// transform of the non-empty cells, capped, computed one axis at a time
/// (`d(c) = min_j max(|c_a - j|, d_{a-1}(c with c_a = j))` is exact for the
/// maximum norm). Cells outside the grid count as empty: a ray leaving the
/// grid meets nothing more.
fn clearance<const D: usize>(starts: &[u32], dims: &[usize; D], strides: &[usize; D]) -> Vec<u8> {
    let n = starts.len() - 1;
    let mut d: Vec<u8> = (0..n).map(|c| if starts[c] == starts[c + 1] { MAX_CLEARANCE } else { 0 }).collect();
    let mut line = Vec::new();
    for a in 0..D {
        let (len, stride) = (dims[a], strides[a]);
        // Every line of cells along axis `a`, by its first cell (index 0
        // along `a`): the cells below `stride`, in each block of
        // `stride * len`.
        let block = stride * len;
        for first in (0..n).step_by(block).flat_map(|b| b..b + stride) {
            line.clear();
            line.extend((0..len).map(|i| d[first + i * stride]));
            for i in 0..len {
                // Nearest first: stop once the offset alone reaches the best.
                let mut best = line[i];
                let mut r = 1;
                while (r as u8) < best {
                    if i >= r {
                        best = best.min((r as u8).max(line[i - r]));
                    }
                    if i + r < len {
                        best = best.min((r as u8).max(line[i + r]));
                    }
                    r += 1;
                }
                d[first + i * stride] = best;
            }
        }
    }
    d
}

/// A ray's traversal state in [`SphereGrid`]: its cell (per axis and flat),
/// its step per axis, where it crosses the next wall of each axis, the
/// parameter between walls, and walls crossed per unit of parameter.
#[derive(Debug, Clone, Copy)]
struct Traversal<const D: usize> {
    idx: [i32; D],
    step: [i32; D],
    /// `step` times the axis's flat-index stride.
    flat_step: [isize; D],
    t_max: [f64; D],
    t_delta: [f64; D],
    per_t: [f64; D],
    flat: isize,
}

impl<const D: usize> Default for Traversal<D> {
    /// At cell 0, parallel to every axis.
    fn default() -> Self {
        Traversal {
            idx: [0; D],
            step: [0; D],
            flat_step: [0; D],
            t_max: [f64::INFINITY; D],
            t_delta: [f64::INFINITY; D],
            per_t: [0.0; D],
            flat: 0,
        }
    }
}

/// A ray's nearest hit so far: its distance, its parameter, and the slot
/// of its sphere (`usize::MAX`: none, at distance `d_max`).
#[derive(Debug, Clone, Copy)]
struct Best {
    d: f64,
    t: f64,
    slot: usize,
}

impl Best {
    fn none(d_max: f64) -> Self {
        Best { d: d_max, t: 0.0, slot: usize::MAX }
    }
}

/// One sphere as a cell lists it.
#[derive(Debug, Clone, Copy)]
struct Slot<const D: usize> {
    center: Vector<D>,
    r2: f64,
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
        let blank = Slot { center: Vector::<D>::zeros(), r2: 0.0 };
        let mut slots = vec![blank; starts[n_cells] as usize];
        let mut slot_index = vec![0u32; starts[n_cells] as usize];
        for i in 0..scene.centers.len() {
            let r = scene.radius(i);
            let slot = Slot { center: scene.centers[i], r2: r * r };
            visit(i, &mut |flat| {
                slots[fill[flat] as usize] = slot;
                slot_index[fill[flat] as usize] = i as u32;
                fill[flat] += 1;
            });
        }
        let mut strides = [1usize; D];
        for a in 1..D {
            strides[a] = strides[a - 1] * dims[a - 1];
        }
        let mut hi = lo;
        for a in 0..D {
            hi[a] = lo[a] + cell * dims[a] as f64;
        }
        // The traversal counts cells in `i32` (a float converts to it in
        // fewer instructions than to `usize`): no axis of a grid that fits
        // in memory has 2^31 cells, but say so.
        assert!(
            dims.iter().all(|&d| d < i32::MAX as usize) && n_cells < isize::MAX as usize / 8,
            "a ray-casting grid of {dims:?} cells"
        );
        let dims_u32 = dims.map(|d| d as u32);
        let clearance = clearance(&starts, &dims, &strides);
        // In 3D only. A 2D grid's cells are twice the larger radius, so a ray
        // crosses few of them, and on the district (`score_workload`, 3000
        // candidates) the boxes' slab tests cost more than the walks they
        // save: 884.7M -> 924.3M instructions, 1 to 4 % slower.
        let ranges = if D == 3 {
            let listed: Vec<bool> = (0..n_cells).map(|c| starts[c] != starts[c + 1]).collect();
            cell_boxes(&listed, &dims, &strides)
        } else {
            Vec::new()
        };
        let boxes = ranges
            .into_iter()
            .map(|(c_lo, c_hi)| CellBox {
                lo: Vector::<D>::from_fn(|a, _| lo[a] + cell * c_lo[a] as f64),
                hi: Vector::<D>::from_fn(|a, _| lo[a] + cell * c_hi[a] as f64),
            })
            .collect();
        let cells = (0..n_cells)
            .map(|c| {
                let len = starts[c + 1] - starts[c];
                // 2^24 spheres in one cell would be 512 MiB of slots for it
                // alone: no scene a map or target validation admits.
                assert!(len < 1 << 24, "a ray-casting cell lists {len} spheres (at most 2^24 - 1)");
                CellRecord { start: starts[c], len_clearance: len << 8 | clearance[c] as u32 }
            })
            .collect();
        SphereGrid {
            scene,
            lo,
            hi,
            cell,
            inv_cell: 1.0 / cell,
            walls_per_t: (1.0 - 1e-12) / cell,
            dims_u32,
            strides,
            cells,
            slots,
            slot_index,
            boxes,
        }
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
    /// Rays from a point inside the grid's box share their start: its cell
    /// and the distances to that cell's walls are found once, not per ray,
    /// and no ray needs clipping to the box (it stops where it leaves the
    /// grid's cells, which are the box).
    pub fn cast(&self, p: &Vector<D>, dirs: &[Vector<D>], d_max: f64, out: &mut Vec<RayHit<D>>) {
        out.clear();
        out.reserve(dirs.len());
        if !(0..D).all(|a| self.lo[a] < p[a] && p[a] < self.hi[a]) {
            let rel = self.relative_to(p);
            out.extend(dirs.iter().map(|u| self.cast_from(p, u, d_max, &rel)));
            return;
        }
        let mut idx = [0i32; D];
        let mut flat = 0;
        let mut below = [0.0f64; D];
        let mut above = [0.0f64; D];
        for a in 0..D {
            let i = self.axis_cell_fast(a, p[a]);
            idx[a] = i as i32;
            flat += i as isize * self.strides[a] as isize;
            below[a] = self.lo[a] + self.cell * f64::from(i) - p[a];
            above[a] = self.lo[a] + self.cell * f64::from(i + 1) - p[a];
        }
        for u in dirs {
            let mut ray = Traversal { idx, flat, ..Traversal::default() };
            for a in 0..D {
                ray.per_t[a] = u[a].abs() * self.walls_per_t;
                if u[a] > 1e-15 {
                    let inv = 1.0 / u[a];
                    ray.step[a] = 1;
                    ray.flat_step[a] = self.strides[a] as isize;
                    ray.t_max[a] = above[a] * inv;
                    ray.t_delta[a] = self.cell * inv;
                } else if u[a] < -1e-15 {
                    let inv = 1.0 / u[a];
                    ray.step[a] = -1;
                    ray.flat_step[a] = -(self.strides[a] as isize);
                    ray.t_max[a] = below[a] * inv;
                    ray.t_delta[a] = -self.cell * inv;
                }
            }
            let mut best = Best::none(d_max);
            self.walk(p, u, d_max, ray, &mut best);
            out.push(self.finish(p, u, d_max, &best));
        }
    }

    /// Casts one ray.
    pub fn cast_one(&self, p: &Vector<D>, u: &Vector<D>, d_max: f64) -> RayHit<D> {
        self.cast_from(p, u, d_max, &self.relative_to(p))
    }

    /// The grid's box and its [`CellBox`]es as offsets from `p`: what
    /// every ray from `p` clips against, computed once for all of them.
    fn relative_to(&self, p: &Vector<D>) -> Relative<D> {
        let mut boxes = [CellBox { lo: Vector::<D>::zeros(), hi: Vector::<D>::zeros() }; MAX_BOXES];
        for (r, b) in boxes.iter_mut().zip(&self.boxes) {
            *r = CellBox { lo: b.lo - p, hi: b.hi - p };
        }
        Relative { grid: CellBox { lo: self.lo - p, hi: self.hi - p }, boxes, n: self.boxes.len() }
    }

    /// Casts one ray from `p`, with the boxes `rel` relative to it.
    #[inline(always)]
    fn cast_from(&self, p: &Vector<D>, u: &Vector<D>, d_max: f64, rel: &Relative<D>) -> RayHit<D> {
        // One division per axis: its reciprocal also gives the
        // traversal's steps.
        let mut inv = [0.0f64; D];
        for a in 0..D {
            if u[a].abs() >= 1e-15 {
                inv[a] = 1.0 / u[a];
            }
        }
        // Per axis, where the ray meets the grid's near side.
        let mut t_near = [0.0f64; D];
        let mut best = Best::none(d_max);
        if rel.n <= 1 {
            // Clip the ray to the grid's box.
            let Some((t0, t1)) = clip(u, &inv, &rel.grid, (0.0, d_max), &mut t_near) else {
                return self.miss(p, u, d_max);
            };
            self.walk(p, u, t1, self.start(p, u, &inv, &t_near, t0), &mut best);
            return self.finish(p, u, d_max, &best);
        }
        // The ray's stretches inside the boxes, nearest first: the empty
        // space between them is not walked. Each box lies inside the
        // grid's box, so a ray's stretch in it, clipped to `[0, d_max]`,
        // is what it would be clipped to the ray's stretch in the grid's
        // box (rounding is monotone: a box's side is never found before
        // the grid's), and a ray that meets no box misses the grid
        // without a clip of its own.
        let mut stretches = [(0.0f64, 0.0f64); MAX_BOXES];
        let mut n = 0;
        let mut unused = [0.0f64; D];
        for b in &rel.boxes[..rel.n] {
            if let Some((enter, leave)) = clip(u, &inv, b, (0.0, d_max), &mut unused) {
                let mut k = n;
                while k > 0 && stretches[k - 1].0 > enter {
                    stretches[k] = stretches[k - 1];
                    k -= 1;
                }
                stretches[k] = (enter, leave);
                n += 1;
            }
        }
        if n == 0 {
            return self.miss(p, u, d_max);
        }
        // Where the ray meets the grid's near side, as the grid's clip
        // finds it.
        for a in 0..D {
            let (ta, tb) = (rel.grid.lo[a] * inv[a], rel.grid.hi[a] * inv[a]);
            t_near[a] = if ta < tb { ta } else { tb };
        }
        for &(enter, leave) in &stretches[..n] {
            // A hit nearer than the next box's side is the nearest.
            if best.d < enter {
                break;
            }
            self.walk(p, u, leave, self.start(p, u, &inv, &t_near, enter), &mut best);
        }
        self.finish(p, u, d_max, &best)
    }

    /// A ray's state at parameter `t` inside the grid's box (`inv`: its
    /// reciprocal direction, `t_near`: where it meets the box's near side
    /// per axis), counted as a jump counts (see [`Self::walk`]): the walls
    /// of each axis crossed between the box's near side and `t`, a hair
    /// short, so that rounding can only leave the state behind the ray
    /// (which the walk corrects), never ahead of it. No position, no
    /// division by the cell, no rounding correction.
    #[inline(always)]
    fn start(&self, p: &Vector<D>, u: &Vector<D>, inv: &[f64; D], t_near: &[f64; D], t: f64) -> Traversal<D> {
        let mut ray = Traversal::default();
        for a in 0..D {
            ray.per_t[a] = u[a].abs() * self.walls_per_t;
            let last = self.dims_u32[a] - 1;
            if u[a].abs() < 1e-15 {
                // Parallel to the axis: the start's cell along it, for good.
                let i = self.axis_cell_fast(a, p[a]);
                ray.idx[a] = i as i32;
                ray.flat += i as isize * self.strides[a] as isize;
                continue;
            }
            let crossed = (((t - t_near[a]) * ray.per_t[a]) as u32).min(last);
            ray.t_delta[a] = self.cell * inv[a].abs();
            ray.t_max[a] = t_near[a] + f64::from(crossed + 1) * ray.t_delta[a];
            let i = if u[a] > 0.0 {
                ray.step[a] = 1;
                ray.flat_step[a] = self.strides[a] as isize;
                crossed
            } else {
                ray.step[a] = -1;
                ray.flat_step[a] = -(self.strides[a] as isize);
                last - crossed
            };
            ray.idx[a] = i as i32;
            ray.flat += i as isize * self.strides[a] as isize;
        }
        ray
    }

    /// Walks one ray from its start cell (`ray`) until its nearest hit is
    /// certain, it passes `t1`, or it leaves the grid; `best` holds the
    /// nearest hit so far, from this walk or an earlier one.
    #[inline(always)]
    fn walk(&self, p: &Vector<D>, u: &Vector<D>, t1: f64, ray: Traversal<D>, best: &mut Best) {
        let Traversal { mut idx, step, flat_step, mut t_max, t_delta, per_t, mut flat } = ray;
        let Best { d: mut best_d, t: mut best_t, slot: mut best_slot } = *best;
        loop {
            let record = self.cells[flat as usize];
            let clear = record.clearance();
            if clear >= 2 {
                // No cell within `k` of this one lists a sphere: cross that
                // cube at once, to where the ray leaves it.
                let k = i32::from(clear - 1);
                let k_f = f64::from(k);
                let mut axis = 0;
                let mut t_cube = t_max[0] + k_f * t_delta[0];
                for a in 1..D {
                    let t = t_max[a] + k_f * t_delta[a];
                    if t < t_cube {
                        t_cube = t;
                        axis = a;
                    }
                }
                if best_d < t_cube || t_cube > t1 {
                    break;
                }
                let mut inside = true;
                for a in 0..D {
                    // The boundaries of axis `a` the ray has crossed by
                    // `t_cube`; an undercount by rounding is safe (the
                    // state then lags, and the next step takes that axis).
                    let crossed = if a == axis {
                        k + 1
                    } else if t_max[a] <= t_cube {
                        (((t_cube - t_max[a]) * per_t[a]) as i32 + 1).min(k + 1)
                    } else {
                        0
                    };
                    if crossed > 0 {
                        idx[a] += step[a] * crossed;
                        // Below zero wraps to above every dimension.
                        inside &= (idx[a] as u32) < self.dims_u32[a];
                        flat += flat_step[a] * crossed as isize;
                        t_max[a] += f64::from(crossed) * t_delta[a];
                    }
                }
                if !inside {
                    break;
                }
                continue;
            }
            let (s, e) = (record.start as usize, (record.start + record.len()) as usize);
            for (k, slot) in self.slots[s..e].iter().enumerate() {
                if let Some((d, t)) = ray_sphere_r2(p, u, &slot.center, slot.r2) {
                    // Ties go to the lower sphere index, as in the reference;
                    // the index is read only on a tie (rare: a predictable
                    // branch). Whether the hit is nearer is not predictable:
                    // the best is updated by selects, without a branch.
                    let better = (d < best_d)
                        | (d == best_d
                            && best_slot != usize::MAX
                            && self.slot_index[s + k] < self.slot_index[best_slot]);
                    best_d = if better { d } else { best_d };
                    best_t = if better { t } else { best_t };
                    best_slot = if better { s + k } else { best_slot };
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
                    idx[a] += step[a];
                    inside = (idx[a] as u32) < self.dims_u32[a];
                    flat += flat_step[a];
                    t_max[a] += t_delta[a];
                }
            }
            if !inside {
                break;
            }
        }
        *best = Best { d: best_d, t: best_t, slot: best_slot };
    }

    /// The hit `best` names, or a miss.
    #[inline(always)]
    fn finish(&self, p: &Vector<D>, u: &Vector<D>, d_max: f64, best: &Best) -> RayHit<D> {
        if best.slot == usize::MAX {
            self.miss(p, u, d_max)
        } else {
            let i = self.slot_index[best.slot] as usize;
            RayHit { point: p + u * best.t, distance: best.d, kind: self.scene.kind(i) }
        }
    }

    #[inline]
    fn miss(&self, p: &Vector<D>, u: &Vector<D>, d_max: f64) -> RayHit<D> {
        RayHit { point: p + u * d_max, distance: d_max, kind: HitKind::Miss }
    }

    /// The cell along axis `a` holding coordinate `x`, clamped to the grid,
    /// without a division or a call to `floor`: a multiplication by the
    /// reciprocal, then corrected by one cell where rounding put `x` on the
    /// wrong side of the boundary the traversal will use.
    /// In `u32`, which converts to and from a float in one or two
    /// instructions (`usize` takes about a dozen on x86-64).
    #[inline(always)]
    fn axis_cell_fast(&self, a: usize, x: f64) -> u32 {
        let last = self.dims_u32[a] - 1;
        let f = (x - self.lo[a]) * self.inv_cell;
        let mut i = if f > 0.0 { (f as u32).min(last) } else { 0 };
        if i > 0 && self.lo[a] + self.cell * f64::from(i) > x {
            i -= 1;
        } else if i < last && self.lo[a] + self.cell * f64::from(i + 1) <= x {
            i += 1;
        }
        i
    }
}

/// Clips the ray `p + t u`, `t` in `span`, to the box `rel` (as offsets
/// from `p`; the slab test; `inv[a] = 1 / u[a]` on every axis the ray is
/// not parallel to, within `1e-15`). Writes, per such axis, where the ray
/// meets the box's near side into `near_side`; `None` when the ray misses
/// the box.
#[inline(always)]
fn clip<const D: usize>(
    u: &Vector<D>,
    inv: &[f64; D],
    rel: &CellBox<D>,
    span: (f64, f64),
    near_side: &mut [f64; D],
) -> Option<(f64, f64)> {
    let (mut enter, mut leave) = span;
    for a in 0..D {
        if u[a].abs() < 1e-15 {
            // `lo - p > 0` exactly when `p < lo` (a difference of finite
            // floats is zero only when they are equal).
            if rel.lo[a] > 0.0 || rel.hi[a] < 0.0 {
                return None;
            }
        } else {
            let (ta, tb) = (rel.lo[a] * inv[a], rel.hi[a] * inv[a]);
            // Comparisons, not `f64::min` and `max`: both are finite (a
            // finite start, a finite reciprocal), and NaN rules cost
            // instructions.
            let (near, far) = if ta < tb { (ta, tb) } else { (tb, ta) };
            near_side[a] = near;
            // As selects of values, which compile without a branch: as
            // conditional assignments, the second became a branch,
            // mispredicted about once a ray.
            enter = if near > enter { near } else { enter };
            leave = if far < leave { far } else { leave };
        }
    }
    (enter <= leave).then_some((enter, leave))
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
    fn boxes_hold_every_listed_cell_and_split_only_at_wide_gaps() {
        // A 20 x 6 x 6 grid, two pairs of listed cells, `gap` empty layers
        // of x between them.
        let dims = [20usize, 6, 6];
        let strides = [1usize, 20, 120];
        let boxes_for = |gap: usize| {
            let mut listed = vec![false; 720];
            let second = 3 + gap;
            for (x, y, z) in [(0, 1, 1), (2, 3, 2), (second, 2, 4), (second + 1, 5, 0)] {
                listed[x + 20 * y + 120 * z] = true;
            }
            (listed.clone(), cell_boxes(&listed, &dims, &strides))
        };
        let (listed, wide) = boxes_for(MIN_GAP);
        assert_eq!(
            wide,
            vec![([3 + MIN_GAP, 2, 0], [5 + MIN_GAP, 6, 5]), ([0, 1, 1], [3, 4, 3])],
            "split at a gap of MIN_GAP layers, each trimmed"
        );
        let (_, narrow) = boxes_for(MIN_GAP - 1);
        assert_eq!(narrow, vec![([0, 1, 0], [4 + MIN_GAP, 6, 5])], "no split at a narrower gap");
        // Every listed cell lies in exactly one box.
        for (flat, _) in listed.iter().enumerate().filter(|(_, &l)| l) {
            let c = [flat % 20, flat / 20 % 6, flat / 120];
            let holders = wide.iter().filter(|(lo, hi)| (0..3).all(|a| lo[a] <= c[a] && c[a] < hi[a])).count();
            assert_eq!(holders, 1, "cell {c:?}");
        }
        // Nothing listed: no box.
        assert!(cell_boxes(&[false; 720], &dims, &strides).is_empty());
    }

    #[test]
    fn clearance_is_the_capped_chebyshev_distance_to_a_listed_cell() {
        let dims = [7usize, 5, 9];
        let strides = [1, 7, 35];
        let n = 7 * 5 * 9;
        let mut state = 99u64;
        for round in 0..20 {
            // A few listed cells (none in one round: every cell is clear).
            let mut starts = vec![0u32; n + 1];
            for c in 0..n {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let listed = round > 0 && (state >> 33) % 40 == 0;
                starts[c + 1] = starts[c] + listed as u32;
            }
            let got = clearance(&starts, &dims, &strides);
            for c in 0..n {
                let at = |c: usize| [c % 7, (c / 7) % 5, c / 35];
                let here = at(c);
                let want = (0..n)
                    .filter(|&q| starts[q + 1] > starts[q])
                    .map(|q| (0..3).map(|a| here[a].abs_diff(at(q)[a])).max().unwrap())
                    .min()
                    .map_or(MAX_CLEARANCE, |d| (d as u8).min(MAX_CLEARANCE));
                assert_eq!(got[c], want, "round {round}, cell {here:?}");
            }
        }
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
