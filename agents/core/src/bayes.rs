//! The Bayesian occupancy map the robot builds from its depth frames
//! (Sec. IV-B: "recursive Bayesian updates").
//!
//! Each cell holds the log-odds `L = log(p / (1 - p))` of being occupied,
//! updated per beam as OctoMap does: every cell a beam passes through gets
//! `L += l_miss`, the cell where it ends on a surface gets `L += l_hit`, and
//! `L` is clamped to `[l_min, l_max]` so the map stays able to change its
//! mind. Within one frame a cell is updated at most once, and a cell that
//! some beam of the frame ended in is not also cleared by another beam
//! (occupied wins), so a frame's effect does not depend on beam order.
//!
//! Storage is sparse in both 2D and 3D: cells live in chunks of `CHUNK^D`
//! allocated on first observation, so an unbounded world costs memory only
//! where it was seen. Every cell remembers the map version at which it last
//! changed, so [`BayesMap::changes_since`] can ship deltas to peers.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use serde::Deserialize;

use crate::error::CoreError;
use crate::math::{check_finite, floor_i64, Vector};
use crate::occupancy::{CellState, OccupancyQuery};

/// Log-odds update parameters; the defaults are OctoMap's.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LogOddsParams {
    /// Added where a beam ends on a surface (`logit(0.7)`).
    pub hit: f32,
    /// Added where a beam passes (`logit(0.4)`).
    pub miss: f32,
    /// Lower clamp (`logit(0.12)`).
    pub min: f32,
    /// Upper clamp (`logit(0.97)`).
    pub max: f32,
    /// A cell is occupied above this log-odds (probability 0.5 at 0).
    pub occupied_above: f32,
}

impl Default for LogOddsParams {
    fn default() -> Self {
        LogOddsParams { hit: 0.847, miss: -0.405, min: -2.0, max: 3.5, occupied_above: 0.0 }
    }
}

impl LogOddsParams {
    /// Checks signs and ordering.
    pub fn validate(&self) -> Result<(), CoreError> {
        let finite = [self.hit, self.miss, self.min, self.max, self.occupied_above].iter().all(|v| v.is_finite());
        if !finite {
            return Err(CoreError::invalid("map", "log-odds parameters must be finite"));
        }
        if self.hit <= 0.0 {
            return Err(CoreError::invalid("map.hit", format!("{} is not positive", self.hit)));
        }
        if self.miss >= 0.0 {
            return Err(CoreError::invalid("map.miss", format!("{} is not negative", self.miss)));
        }
        if !(self.min < self.occupied_above && self.occupied_above < self.max) {
            return Err(CoreError::invalid(
                "map.occupied_above",
                format!("{} is not between map.min {} and map.max {}", self.occupied_above, self.min, self.max),
            ));
        }
        Ok(())
    }
}

/// One depth-sensor beam, from the frame's origin to `end`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Beam<const D: usize> {
    /// Where the beam stopped (its return, or its maximum range).
    pub end: Vector<D>,
    /// Whether it stopped on a surface (false: it reached maximum range).
    pub hit: bool,
}

/// A fast hash for integer chunk keys (the FxHash mix); the keys are not
/// attacker-controlled, so SipHash's protection is not needed here.
#[derive(Debug, Default, Clone, Copy)]
pub struct KeyHasher(u64);

impl KeyHasher {
    #[inline(always)]
    fn mix(&mut self, word: u32) {
        self.0 = (self.0.rotate_left(5) ^ word as u64).wrapping_mul(0x517c_c1b7_2722_0a95);
    }
}

impl Hasher for KeyHasher {
    #[inline]
    fn write(&mut self, bytes: &[u8]) {
        // Whole words without a copy (integer arrays hash their bytes
        // through here), then the rest padded with zeros.
        let words = bytes.chunks_exact(4);
        let rest = words.remainder();
        for w in words {
            self.mix(u32::from_le_bytes([w[0], w[1], w[2], w[3]]));
        }
        if !rest.is_empty() {
            let mut w = [0u8; 4];
            w[..rest.len()].copy_from_slice(rest);
            self.mix(u32::from_le_bytes(w));
        }
    }

    // Integers mix as `write` would mix their little-endian bytes (the
    // same hash), without going through a byte slice: the keys of the
    // map's chunks, of hybrid A*'s lattice and of the keep-out cells are
    // integers, and the byte loop was 16 % of a hybrid A* plan.
    #[inline]
    fn write_u32(&mut self, i: u32) {
        self.mix(i);
    }

    #[inline]
    fn write_u64(&mut self, i: u64) {
        self.mix(i as u32);
        self.mix((i >> 32) as u32);
    }

    #[inline]
    fn write_usize(&mut self, i: usize) {
        self.write_u64(i as u64);
    }

    fn finish(&self) -> u64 {
        self.0
    }
}

/// A hash map on integer keys with [`KeyHasher`].
pub type KeyMap<K, V> = HashMap<K, V, BuildHasherDefault<KeyHasher>>;
/// A hash set of integer keys with [`KeyHasher`].
pub type KeySet<K> = std::collections::HashSet<K, BuildHasherDefault<KeyHasher>>;

/// Cells per chunk edge.
const CHUNK: i32 = 8;

/// Integer cell coordinates.
pub type CellKey<const D: usize> = [i32; D];

#[derive(Debug, Clone)]
struct Chunk {
    /// Log-odds per cell; NaN where never observed.
    log_odds: Vec<f32>,
    /// Map version at which each cell last changed.
    changed: Vec<u64>,
    /// Frame stamp (low 32 bits of the frame number) of the last frame that
    /// touched a cell, for once-per-frame updates.
    stamp: Vec<u32>,
    last_changed: u64,
}

impl Chunk {
    fn new(cells: usize) -> Self {
        Chunk { log_odds: vec![f32::NAN; cells], changed: vec![0; cells], stamp: vec![0; cells], last_changed: 0 }
    }
}

/// A sparse log-odds occupancy map in `D` dimensions.
#[derive(Debug, Clone)]
pub struct BayesMap<const D: usize> {
    resolution: f64,
    params: LogOddsParams,
    chunks: KeyMap<CellKey<D>, Chunk>,
    /// Incremented by every inserted frame that changed a cell.
    revision: u64,
    /// Incremented whenever a cell enters or leaves the occupied state.
    occupied_version: u64,
    frame: u64,
}

impl<const D: usize> BayesMap<D> {
    /// An empty (all unknown) map with cells of edge `resolution`.
    pub fn new(resolution: f64, params: LogOddsParams) -> Result<Self, CoreError> {
        crate::math::check_dimension::<D>()?;
        if !(resolution.is_finite() && resolution > 0.0) {
            return Err(CoreError::invalid("world.map_resolution", format!("{resolution} is not a positive length")));
        }
        params.validate()?;
        Ok(BayesMap { resolution, params, chunks: KeyMap::default(), revision: 0, occupied_version: 0, frame: 0 })
    }

    /// The update parameters.
    pub fn params(&self) -> LogOddsParams {
        self.params
    }

    /// The cell containing `x`.
    pub fn key(&self, x: &Vector<D>) -> CellKey<D> {
        let mut k = [0i32; D];
        for a in 0..D {
            k[a] = floor_i64(x[a] / self.resolution).clamp(i32::MIN as i64 + 1, i32::MAX as i64 - 1) as i32;
        }
        k
    }

    /// The centre of a cell.
    pub fn center(&self, key: &CellKey<D>) -> Vector<D> {
        Vector::<D>::from_fn(|a, _| (key[a] as f64 + 0.5) * self.resolution)
    }

    fn split(key: &CellKey<D>) -> (CellKey<D>, usize) {
        let mut chunk = [0i32; D];
        let mut local = 0usize;
        for a in (0..D).rev() {
            chunk[a] = key[a].div_euclid(CHUNK);
            local = local * CHUNK as usize + key[a].rem_euclid(CHUNK) as usize;
        }
        (chunk, local)
    }

    fn cells_per_chunk() -> usize {
        (CHUNK as usize).pow(D as u32)
    }

    /// The log-odds of a cell, `None` if never observed.
    pub fn log_odds(&self, key: &CellKey<D>) -> Option<f32> {
        let (c, l) = Self::split(key);
        self.chunks.get(&c).map(|ch| ch.log_odds[l]).filter(|v| !v.is_nan())
    }

    /// The belief about a cell.
    pub fn cell_state(&self, key: &CellKey<D>) -> CellState {
        self.state_of(self.log_odds(key))
    }

    /// The state a cell's log-odds (`None`: never observed) stands for.
    #[inline]
    fn state_of(&self, log_odds: Option<f32>) -> CellState {
        match log_odds {
            None => CellState::Unknown,
            Some(l) if l > self.params.occupied_above => CellState::Occupied,
            Some(_) => CellState::Free,
        }
    }

    /// Applies one update to each of `cells` (consecutive cells of one
    /// beam), skipping cells this frame already touched; returns how many
    /// cells' beliefs changed. Runs of cells in one chunk share one lookup.
    fn update_cells(&mut self, cells: &[CellKey<D>], delta: f32) -> usize {
        let frame = self.frame as u32;
        let version = self.revision + 1;
        let params = self.params;
        let mut changed = 0;
        let mut i = 0;
        while i < cells.len() {
            let (c, _) = Self::split(&cells[i]);
            let chunk = self.chunks.entry(c).or_insert_with(|| Chunk::new(Self::cells_per_chunk()));
            while i < cells.len() {
                let (ci, l) = Self::split(&cells[i]);
                if ci != c {
                    break;
                }
                i += 1;
                if chunk.stamp[l] == frame {
                    continue;
                }
                chunk.stamp[l] = frame;
                let old = chunk.log_odds[l];
                let was_occupied = !old.is_nan() && old > params.occupied_above;
                let new = (if old.is_nan() { 0.0 } else { old } + delta).clamp(params.min, params.max);
                if old.is_nan() || new != old {
                    chunk.log_odds[l] = new;
                    chunk.changed[l] = version;
                    chunk.last_changed = version;
                    if was_occupied != (new > params.occupied_above) {
                        self.occupied_version += 1;
                    }
                    changed += 1;
                }
            }
        }
        changed
    }

    /// Integrates one depth frame taken from `origin`: free along every
    /// beam, occupied at the end of every beam that hit a surface. Returns
    /// the number of cells whose belief changed. Non-finite input is
    /// rejected before anything changes.
    pub fn insert_frame(&mut self, origin: &Vector<D>, beams: &[Beam<D>]) -> Result<usize, CoreError> {
        check_finite("frame.origin", origin)?;
        for (i, b) in beams.iter().enumerate() {
            check_finite(&format!("frame.beams[{i}]"), &b.end)?;
        }
        self.frame += 1;
        let mut changed = 0;
        // Hits first, so the clearing pass below sees them as touched.
        let hits: Vec<CellKey<D>> = beams.iter().filter(|b| b.hit).map(|b| self.key(&b.end)).collect();
        changed += self.update_cells(&hits, self.params.hit);
        let miss = self.params.miss;
        let mut cells = Vec::new();
        for b in beams {
            cells.clear();
            self.traverse(origin, &b.end, &mut cells);
            if !b.hit {
                cells.push(self.key(&b.end));
            }
            changed += self.update_cells(&cells, miss);
        }
        if changed > 0 {
            self.revision += 1;
        }
        Ok(changed)
    }

    /// The cells a segment passes through, from `from`'s cell up to but not
    /// including `to`'s cell (Amanatides-Woo traversal).
    fn traverse(&self, from: &Vector<D>, to: &Vector<D>, out: &mut Vec<CellKey<D>>) {
        let end = self.key(to);
        let mut cur = self.key(from);
        let d = to - from;
        let len = d.norm();
        if len == 0.0 {
            return;
        }
        let mut step = [0i32; D];
        let mut t_max = [f64::INFINITY; D];
        let mut t_delta = [f64::INFINITY; D];
        for a in 0..D {
            if d[a] > 0.0 {
                step[a] = 1;
                t_max[a] = ((cur[a] as f64 + 1.0) * self.resolution - from[a]) / d[a];
                t_delta[a] = self.resolution / d[a];
            } else if d[a] < 0.0 {
                step[a] = -1;
                t_max[a] = (cur[a] as f64 * self.resolution - from[a]) / d[a];
                t_delta[a] = -self.resolution / d[a];
            }
        }
        // A segment crosses at most this many cells; the bound guards
        // against rounding at cell corners.
        let limit = (0..D).map(|a| (end[a] - cur[a]).unsigned_abs() as usize).sum::<usize>() + 1;
        for _ in 0..limit {
            if cur == end {
                return;
            }
            out.push(cur);
            let mut axis = 0;
            for a in 1..D {
                if t_max[a] < t_max[axis] {
                    axis = a;
                }
            }
            if t_max[axis] > 1.0 {
                return;
            }
            cur[axis] += step[axis];
            t_max[axis] += t_delta[axis];
        }
    }

    /// Sets a cell's log-odds (clamped), as one change of the map: how a
    /// runtime installs fused evidence (its own plus its peers') into the
    /// map its planners read. Returns whether the belief changed; a
    /// non-finite value is rejected.
    pub fn set_log_odds(&mut self, key: &CellKey<D>, value: f32) -> Result<bool, CoreError> {
        if !value.is_finite() {
            return Err(CoreError::invalid("map.log_odds", format!("{value} is not finite")));
        }
        let params = self.params;
        let new = value.clamp(params.min, params.max);
        let (c, l) = Self::split(key);
        let chunk = self.chunks.entry(c).or_insert_with(|| Chunk::new(Self::cells_per_chunk()));
        let old = chunk.log_odds[l];
        if !old.is_nan() && old == new {
            return Ok(false);
        }
        self.revision += 1;
        chunk.log_odds[l] = new;
        chunk.changed[l] = self.revision;
        chunk.last_changed = self.revision;
        let was_occupied = !old.is_nan() && old > params.occupied_above;
        if was_occupied != (new > params.occupied_above) {
            self.occupied_version += 1;
        }
        Ok(true)
    }

    /// Every cell that changed after map version `since`, with its current
    /// log-odds, in a deterministic order (sorted by key).
    pub fn changes_since(&self, since: u64) -> Vec<(CellKey<D>, f32)> {
        let mut out = Vec::new();
        for (c, chunk) in &self.chunks {
            if chunk.last_changed <= since {
                continue;
            }
            for (l, &v) in chunk.changed.iter().enumerate() {
                if v > since {
                    out.push((Self::join(c, l), chunk.log_odds[l]));
                }
            }
        }
        out.sort_by_key(|a| a.0);
        out
    }

    fn join(chunk: &CellKey<D>, mut local: usize) -> CellKey<D> {
        let mut k = [0i32; D];
        for a in 0..D {
            k[a] = chunk[a] * CHUNK + (local % CHUNK as usize) as i32;
            local /= CHUNK as usize;
        }
        k
    }

    /// How many cells have been observed.
    pub fn known_cells(&self) -> usize {
        self.chunks.values().map(|c| c.log_odds.iter().filter(|v| !v.is_nan()).count()).sum()
    }

    /// Bytes held by the cell storage (chunks and their hash table).
    pub fn memory_bytes(&self) -> usize {
        let per_chunk = Self::cells_per_chunk() * (4 + 8 + 4) + std::mem::size_of::<Chunk>();
        self.chunks.capacity() * (std::mem::size_of::<CellKey<D>>() + std::mem::size_of::<Chunk>() + 8)
            + self.chunks.len() * per_chunk
    }

    /// The map version (changes whenever any cell's belief does).
    pub fn map_version(&self) -> u64 {
        self.revision
    }
}

impl<const D: usize> OccupancyQuery<D> for BayesMap<D> {
    fn resolution(&self) -> f64 {
        self.resolution
    }

    fn state(&self, x: &Vector<D>) -> CellState {
        self.cell_state(&self.key(x))
    }

    fn occupied_centers(&self) -> Vec<Vector<D>> {
        let mut keys: Vec<CellKey<D>> = Vec::new();
        for (c, chunk) in &self.chunks {
            for (l, &v) in chunk.log_odds.iter().enumerate() {
                if !v.is_nan() && v > self.params.occupied_above {
                    keys.push(Self::join(c, l));
                }
            }
        }
        keys.sort();
        keys.iter().map(|k| self.center(k)).collect()
    }

    fn version(&self) -> u64 {
        self.occupied_version
    }

    /// As the default, but a chunk looked up once serves the following
    /// points in it (a collision check's cells are mostly in one chunk).
    fn all_cells(&self, points: impl Iterator<Item = Vector<D>>, clear: impl Fn(CellState) -> bool) -> bool {
        let mut last: Option<(CellKey<D>, Option<&Chunk>)> = None;
        for q in points {
            let (c, l) = Self::split(&self.key(&q));
            let chunk = match last {
                Some((k, chunk)) if k == c => chunk,
                _ => {
                    let chunk = self.chunks.get(&c);
                    last = Some((c, chunk));
                    chunk
                }
            };
            if !clear(self.state_of(chunk.map(|ch| ch.log_odds[l]).filter(|v| !v.is_nan()))) {
                return false;
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Vector2, Vector3};

    fn map2() -> BayesMap<2> {
        BayesMap::new(1.0, LogOddsParams::default()).unwrap()
    }

    /// The integer paths of `KeyHasher` give the hash of the bytes.
    #[test]
    fn key_hasher_hashes_integers_as_their_bytes() {
        // Against the byte loop this hasher had first.
        let reference = |bytes: &[u8]| {
            let mut h = 0u64;
            for chunk in bytes.chunks(4) {
                let mut w = [0u8; 4];
                w[..chunk.len()].copy_from_slice(chunk);
                h = (h.rotate_left(5) ^ u32::from_le_bytes(w) as u64).wrapping_mul(0x517c_c1b7_2722_0a95);
            }
            h
        };
        let bytes: Vec<u8> = (0..23u8).map(|b| b.wrapping_mul(37)).collect();
        for n in 0..bytes.len() {
            let mut a = KeyHasher::default();
            a.write(&bytes[..n]);
            assert_eq!(a.finish(), reference(&bytes[..n]), "{n} bytes");
        }
        for v in [0u64, 1, 0xdead_beef, u64::MAX, 0x0123_4567_89ab_cdef] {
            let (mut a, mut b) = (KeyHasher::default(), KeyHasher::default());
            a.write_u64(v);
            b.write(&v.to_le_bytes());
            assert_eq!(a.finish(), b.finish());
            let (mut a, mut b) = (KeyHasher::default(), KeyHasher::default());
            a.write_u32(v as u32);
            a.write_usize(v as usize);
            b.write(&(v as u32).to_le_bytes());
            b.write(&(v as usize).to_le_bytes());
            assert_eq!(a.finish(), b.finish());
        }
    }

    /// The chunk-sharing `all_cells` answers what a lookup per point does,
    /// for every predicate, over points that cross chunk boundaries and
    /// negative keys, observed and never-observed cells.
    #[test]
    fn all_cells_agrees_with_a_lookup_per_point() {
        let mut m = BayesMap::<2>::new(0.5, LogOddsParams::default()).unwrap();
        let mut rng = crate::rng::Rng::new(11);
        for _ in 0..400 {
            let key = [(rng.next_f64() * 60.0 - 30.0) as i32, (rng.next_f64() * 60.0 - 30.0) as i32];
            m.set_log_odds(&key, if rng.next_f64() < 0.3 { 2.0 } else { -1.0 }).unwrap();
        }
        let preds: [fn(CellState) -> bool; 3] =
            [|s| s != CellState::Occupied, |s| s == CellState::Free, |s| s != CellState::Unknown];
        let (mut passed, mut failed) = (0, 0);
        for _ in 0..2000 {
            let p = Vector2::new(rng.next_f64() * 30.0 - 15.0, rng.next_f64() * 30.0 - 15.0);
            let points: Vec<Vector2<f64>> =
                (0..9).map(|k| p + Vector2::new((k % 3) as f64 - 1.0, (k / 3) as f64 - 1.0) * 0.5).collect();
            for pred in preds {
                let want = points.iter().all(|q| pred(m.state(q)));
                assert_eq!(m.all_cells(points.iter().copied(), pred), want, "{p:?}");
                if want {
                    passed += 1;
                } else {
                    failed += 1;
                }
            }
        }
        assert!(passed > 500 && failed > 500, "{passed} {failed}");
    }

    #[test]
    fn a_beam_clears_its_path_and_marks_its_end() {
        let mut m = map2();
        let origin = Vector2::new(0.5, 0.5);
        let n = m.insert_frame(&origin, &[Beam { end: Vector2::new(5.5, 0.5), hit: true }]).unwrap();
        assert_eq!(n, 6);
        for x in 0..5 {
            assert_eq!(m.cell_state(&[x, 0]), CellState::Free, "cell {x}");
        }
        assert_eq!(m.cell_state(&[5, 0]), CellState::Occupied);
        assert_eq!(m.cell_state(&[6, 0]), CellState::Unknown);
        assert_eq!(m.cell_state(&[2, 1]), CellState::Unknown);
        assert_eq!(m.occupied_centers(), vec![Vector2::new(5.5, 0.5)]);
    }

    #[test]
    fn a_max_range_beam_only_clears() {
        let mut m = map2();
        m.insert_frame(&Vector2::new(0.5, 0.5), &[Beam { end: Vector2::new(3.5, 3.5), hit: false }]).unwrap();
        assert!(m.occupied_centers().is_empty());
        assert_eq!(m.cell_state(&[3, 3]), CellState::Free);
        assert_eq!(m.cell_state(&[0, 0]), CellState::Free);
    }

    #[test]
    fn occupied_wins_within_a_frame_and_replays_stay_clamped() {
        let mut m = map2();
        let o = Vector2::new(0.5, 0.5);
        // Beam A ends in cell (3, 0); beam B passes through it to (6, 0).
        let frame = [Beam { end: Vector2::new(3.5, 0.5), hit: true }, Beam { end: Vector2::new(6.5, 0.5), hit: true }];
        m.insert_frame(&o, &frame).unwrap();
        assert_eq!(m.log_odds(&[3, 0]), Some(m.params().hit));
        for _ in 0..50 {
            m.insert_frame(&o, &frame).unwrap();
        }
        let p = m.params();
        assert_eq!(m.log_odds(&[3, 0]), Some(p.max));
        assert_eq!(m.log_odds(&[1, 0]), Some(p.min));
        for (_, l) in m.changes_since(0) {
            assert!(l >= p.min && l <= p.max);
        }
        // Once clamped, replaying the frame changes nothing.
        let v = m.map_version();
        assert_eq!(m.insert_frame(&o, &frame).unwrap(), 0);
        assert_eq!(m.map_version(), v);
    }

    #[test]
    fn change_tracking_reports_exactly_what_changed() {
        let mut m = map2();
        let o = Vector2::new(0.5, 0.5);
        m.insert_frame(&o, &[Beam { end: Vector2::new(3.5, 0.5), hit: true }]).unwrap();
        let v1 = m.map_version();
        m.insert_frame(&o, &[Beam { end: Vector2::new(0.5, 2.5), hit: true }]).unwrap();
        let delta = m.changes_since(v1);
        let keys: Vec<CellKey<2>> = delta.iter().map(|d| d.0).collect();
        // The second beam re-cleared (0, 0) and cleared (0, 1), hit (0, 2).
        assert_eq!(keys, vec![[0, 0], [0, 1], [0, 2]]);
        assert_eq!(m.changes_since(0).len(), 6);
        assert!(m.changes_since(m.map_version()).is_empty());
    }

    #[test]
    fn negative_coordinates_and_3d_work() {
        let mut m = BayesMap::<3>::new(0.5, LogOddsParams::default()).unwrap();
        let o = Vector3::new(-0.25, -0.25, -0.25);
        m.insert_frame(&o, &[Beam { end: Vector3::new(-3.1, 2.2, -1.3), hit: true }]).unwrap();
        assert_eq!(m.state(&Vector3::new(-3.1, 2.2, -1.3)), CellState::Occupied);
        assert_eq!(m.state(&o), CellState::Free);
        assert_eq!(m.state(&Vector3::new(5.0, 5.0, 5.0)), CellState::Unknown);
        assert_eq!(m.occupied_centers().len(), 1);
        assert!(m.known_cells() >= 10);
    }

    #[test]
    fn bad_input_changes_nothing() {
        let mut m = map2();
        let e = m.insert_frame(
            &Vector2::new(0.5, 0.5),
            &[Beam { end: Vector2::new(3.5, 0.5), hit: true }, Beam { end: Vector2::new(f64::NAN, 0.0), hit: true }],
        );
        assert!(e.unwrap_err().to_string().contains("frame.beams[1]"));
        assert_eq!(m.known_cells(), 0);
        assert!(BayesMap::<2>::new(0.0, LogOddsParams::default()).is_err());
        assert!(BayesMap::<2>::new(1.0, LogOddsParams { hit: -1.0, ..LogOddsParams::default() }).is_err());
    }
}
