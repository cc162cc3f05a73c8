//! The occupancy interface the scorer and planners read obstacles from.
//!
//! The Bayesian log-odds map (a later part of the core) implements
//! [`OccupancyQuery`]; so does [`StaticOccupancy`], a fully known grid used
//! for heatmaps against ground truth. The scorer only needs the centres of
//! occupied cells (the obstacle coordinates of Algorithm 1) and a version
//! number that changes whenever they do.

use crate::error::CoreError;
use crate::math::{for_each_offset, Vector};

/// What the map believes about one cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellState {
    /// Believed free.
    Free,
    /// Believed occupied.
    Occupied,
    /// Never observed.
    Unknown,
}

/// Read access to an occupancy map.
pub trait OccupancyQuery<const D: usize> {
    /// Cell edge length, metres.
    fn resolution(&self) -> f64;
    /// The belief about the cell containing `x`.
    fn state(&self, x: &Vector<D>) -> CellState;
    /// Centres of every cell believed occupied, in a deterministic order.
    fn occupied_centers(&self) -> Vec<Vector<D>>;
    /// Changes whenever the set of occupied cells changes.
    fn version(&self) -> u64;
    /// Whether `clear` holds for the state of the cell of every point of
    /// `points` (stopping at the first that fails). A map whose lookup is
    /// costly overrides it to share work between nearby points.
    fn all_cells(&self, points: impl Iterator<Item = Vector<D>>, clear: impl Fn(CellState) -> bool) -> bool {
        for q in points {
            if !clear(self.state(&q)) {
                return false;
            }
        }
        true
    }
}

/// The integer key of the cell containing `x` on a grid of edge `res`
/// anchored at the origin (the grid `BayesMap` uses).
pub fn cell_key<const D: usize>(x: &Vector<D>, res: f64) -> [i64; D] {
    std::array::from_fn(|a| crate::math::floor_i64(x[a] / res))
}

/// The keys of every cell (edge `res`, anchored at the origin) whose centre
/// lies within `reach` of one of `points`.
pub fn cells_near<const D: usize>(points: &[Vector<D>], res: f64, reach: f64) -> crate::bayes::KeySet<[i64; D]> {
    let span = (reach / res).ceil() as i64 + 1;
    let mut cells = crate::bayes::KeySet::default();
    for p in points {
        let k = cell_key(p, res);
        for_each_offset::<D>(span, |offset| {
            let cell: [i64; D] = std::array::from_fn(|a| k[a] + offset[a]);
            let centre = Vector::<D>::from_fn(|a, _| (cell[a] as f64 + 0.5) * res);
            if (centre - p).norm() <= reach {
                cells.insert(cell);
            }
            true
        });
    }
    cells
}

/// A fully known occupancy grid over a box (cells outside are free).
#[derive(Debug, Clone)]
pub struct StaticOccupancy<const D: usize> {
    lo: Vector<D>,
    resolution: f64,
    dims: [usize; D],
    occupied: Vec<bool>,
    version: u64,
}

impl<const D: usize> StaticOccupancy<D> {
    /// An all-free grid covering `[lo, hi]` with cells of edge `resolution`.
    pub fn new(lo: Vector<D>, hi: Vector<D>, resolution: f64) -> Result<Self, CoreError> {
        if !(resolution.is_finite() && resolution > 0.0) {
            return Err(CoreError::invalid("world.map_resolution", format!("{resolution} is not a positive length")));
        }
        let mut dims = [1usize; D];
        for a in 0..D {
            let n = ((hi[a] - lo[a]) / resolution).ceil();
            if !(1.0..1e6).contains(&n) {
                return Err(CoreError::invalid(
                    "world bounds",
                    format!("axis {a}: [{}, {}] is not a valid range", lo[a], hi[a]),
                ));
            }
            dims[a] = n as usize;
        }
        let n: usize = dims.iter().product();
        if n > 200_000_000 {
            return Err(CoreError::invalid("world bounds", format!("{n} cells is too many for a dense grid")));
        }
        Ok(StaticOccupancy { lo, resolution, dims, occupied: vec![false; n], version: 0 })
    }

    /// Cell edge length.
    pub fn resolution_value(&self) -> f64 {
        self.resolution
    }

    /// The grid's lower corner.
    pub fn origin(&self) -> Vector<D> {
        self.lo
    }

    /// Grid dimensions in cells.
    pub fn dims(&self) -> [usize; D] {
        self.dims
    }

    /// The centre of cell `idx`.
    pub fn center(&self, idx: [usize; D]) -> Vector<D> {
        let mut c = self.lo;
        for a in 0..D {
            c[a] += (idx[a] as f64 + 0.5) * self.resolution;
        }
        c
    }

    fn cell(&self, x: &Vector<D>) -> Option<usize> {
        let mut flat = 0;
        for a in (0..D).rev() {
            let f = ((x[a] - self.lo[a]) / self.resolution).floor();
            if !(f >= 0.0 && f < self.dims[a] as f64) {
                return None;
            }
            flat = flat * self.dims[a] + f as usize;
        }
        Some(flat)
    }

    /// Marks every cell whose centre satisfies `inside` as occupied.
    pub fn fill_where(&mut self, inside: impl Fn(&Vector<D>) -> bool) {
        let n = self.occupied.len();
        for flat in 0..n {
            let c = self.center(self.unflat(flat));
            if inside(&c) {
                self.occupied[flat] = true;
            }
        }
        self.version += 1;
    }

    /// Marks the cell containing `x` occupied (ignored outside the grid).
    pub fn mark(&mut self, x: &Vector<D>) {
        if let Some(f) = self.cell(x) {
            if !self.occupied[f] {
                self.occupied[f] = true;
                self.version += 1;
            }
        }
    }

    fn unflat(&self, mut flat: usize) -> [usize; D] {
        let mut idx = [0usize; D];
        for a in 0..D {
            idx[a] = flat % self.dims[a];
            flat /= self.dims[a];
        }
        idx
    }
}

impl<const D: usize> OccupancyQuery<D> for StaticOccupancy<D> {
    fn resolution(&self) -> f64 {
        self.resolution
    }

    fn state(&self, x: &Vector<D>) -> CellState {
        match self.cell(x) {
            Some(f) if self.occupied[f] => CellState::Occupied,
            _ => CellState::Free,
        }
    }

    fn occupied_centers(&self) -> Vec<Vector<D>> {
        (0..self.occupied.len()).filter(|&f| self.occupied[f]).map(|f| self.center(self.unflat(f))).collect()
    }

    fn version(&self) -> u64 {
        self.version
    }
}
