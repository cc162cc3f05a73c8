//! The posterior covariance between target points, kept photo by photo:
//! what lets the fast belief score a 3D candidate without re-solving for
//! the prior's weights.
//!
//! With `P` the captured nodes and `C(a, b) = k(a, b) - k(a, P) [K_PP +
//! Sigma_P]^{-1} k(P, b)` the covariance of the GP given them, a
//! candidate's nodes `N` change the posterior mean by exactly
//! `C(., N) [C_NN + Sigma_N]^{-1} (y_N - m_P(N))`: the same number as the
//! union's solve that [`super::LocalCoverage`]'s local system approximates,
//! with only the candidate's own nodes as unknowns. Captures update `C` by
//! the same identity (`C <- C - C(., N) [C_NN + Sigma_N]^{-1} C(N, .)`), a
//! photo at a time, and keep only the pairs of target points within a
//! reach of [`POSTERIOR_REACH`] cutoff radii.
//!
//! That truncation is the approximation. Against the exact GP, on the
//! paper-3d bench's 56 candidates after one to four photos, the worst gain
//! error was 4.6 % at a reach of 1 cutoff radius, 0.51 % at 1.5 and 0.09 %
//! at 2 (the local system's: 3.4 %); a reach of 1.5 holds about 2.25 times
//! the entries of the kernel's own neighbour lists.
//!
//! It covers nodes on target points only. A node off the target (an
//! obstacle's ray end) within the cutoff of a target point would need its
//! covariance with every target point given the prior, which this does not
//! keep: such a capture ends the table (the belief goes on with the local
//! system), and such a candidate is scored by the local system.

use nalgebra::DMatrix;

use super::{GpParams, NORMAL_CLASSES};
use crate::math::Vector;

/// The reach of the kept covariance, in cutoff radii of the kernel.
pub(super) const POSTERIOR_REACH: f64 = 1.5;
/// The table is kept only while it holds at most this many entries (12
/// bytes each).
const POSTERIOR_LIST_BUDGET: usize = 6_000_000;
/// A capture's nodes are taken into the table in chunks of at most this
/// many (the update is exact for any split of the observations; a chunk's
/// dense factorization costs its size cubed).
const CHUNK: usize = 384;
const NONE: u32 = u32::MAX;

/// For every target point, the target points within the reach and their
/// posterior covariance (CSR; a row lists the point itself).
#[derive(Debug, Clone, Default)]
struct Rows {
    starts: Vec<u32>,
    idx: Vec<u32>,
    c: Vec<f64>,
    /// Where each point's row holds the point itself (`u32::MAX` if a
    /// degenerate normal's gate leaves it out).
    me: Vec<u32>,
    /// In `used` only: each row grouped by its points' class (see
    /// `super::local::group_by_class`), [`NORMAL_CLASSES`] + 1 bounds a
    /// row, relative to its start.
    groups: Vec<u32>,
}

/// The posterior covariance between target points: every pair within the
/// reach (which captures update), and the pairs a candidate reads.
#[derive(Debug, Clone)]
pub(super) struct SiteCovariance {
    all: Rows,
    /// `all` without the entries below the kernel's cutoff (`drop`), as the
    /// kernel's own neighbour lists drop them, but with every point's
    /// diagonal: what a candidate's system and its change of the mean
    /// read. Most pairs beyond the cutoff radius keep their prior value,
    /// below it, and most pairs within a captured patch fall below it.
    used: Rows,
    drop: f64,
}

impl SiteCovariance {
    /// The prior covariance (the kernel, gated) of every pair of target
    /// points within `reach`, or `None` if the table would exceed its
    /// budget. `near(x, row)` appends to `row` the indices of a superset of
    /// the target points within `reach` of `x` (the target's buckets).
    /// `classes`: each target point's [`super::normal_class`], by which
    /// the rows a candidate reads are grouped.
    pub(super) fn prior<const D: usize>(
        targets: &[Vector<D>],
        normals: &[Vector<D>],
        classes: &[u8],
        params: &GpParams,
        reach: f64,
        near: impl Fn(&Vector<D>, &mut Vec<u32>),
    ) -> Option<Self> {
        let reach2 = reach * reach;
        let mut table = Rows { starts: vec![0], ..Rows::default() };
        let mut row: Vec<u32> = Vec::new();
        for (i, x) in targets.iter().enumerate() {
            row.clear();
            near(x, &mut row);
            row.retain(|&j| {
                let j = j as usize;
                (targets[j] - x).norm_squared() <= reach2 && params.gate_open(Some(&normals[i]), Some(&normals[j]))
            });
            // (In index order: the table does not depend on the buckets.)
            row.sort_unstable();
            table.me.push(row.iter().position(|&j| j as usize == i).map_or(NONE, |p| p as u32));
            table.c.extend(row.iter().map(|&j| params.kernel(x, &targets[j as usize])));
            table.idx.extend_from_slice(&row);
            if table.idx.len() > POSTERIOR_LIST_BUDGET {
                return None;
            }
            table.starts.push(table.idx.len() as u32);
        }
        let drop = params.cutoff * params.sigma_f * params.sigma_f;
        let mut me = SiteCovariance { all: table, used: Rows::default(), drop };
        me.compact(classes);
        Some(me)
    }

    /// Point `site`'s row as a candidate reads it: its neighbours and
    /// their covariance.
    #[inline]
    pub(super) fn of(&self, site: u32) -> (&[u32], &[f64]) {
        self.used.of(site)
    }

    /// Where point `site`'s row (as [`Self::of`] gives it) holds the point
    /// itself (`u32::MAX`: not).
    #[inline]
    pub(super) fn me(&self, site: u32) -> u32 {
        self.used.me[site as usize]
    }

    /// The bounds of point `site`'s row's groups by class, as
    /// [`Self::of`] gives the row.
    #[inline]
    pub(super) fn groups(&self, site: u32) -> &[u32] {
        let g = site as usize * (NORMAL_CLASSES + 1);
        &self.used.groups[g..g + NORMAL_CLASSES + 1]
    }

    /// Entries a candidate reads, and entries kept.
    #[cfg(test)]
    pub(super) fn len(&self) -> (usize, usize) {
        (self.used.idx.len(), self.all.idx.len())
    }

    /// Conditions the covariance on observations `(site, noise)` (noise:
    /// the observation's variance); `false` if their system is not
    /// positive definite (the table is then unusable). `classes`: each
    /// target point's [`super::normal_class`], as for [`Self::prior`].
    pub(super) fn observe(&mut self, nodes: &[(u32, f64)], classes: &[u8]) -> bool {
        let ok = nodes.chunks(CHUNK).all(|chunk| self.all.observe_chunk(chunk));
        self.compact(classes);
        ok
    }

    /// Rebuilds `used` from `all`, each row grouped by `classes`.
    fn compact(&mut self, classes: &[u8]) {
        let (all, used) = (&self.all, &mut self.used);
        used.starts.clear();
        used.starts.push(0);
        used.idx.clear();
        used.c.clear();
        used.me.clear();
        used.groups.clear();
        let mut row: Vec<(u32, f64)> = Vec::new();
        for site in 0..all.me.len() {
            let (s, e) = (all.starts[site] as usize, all.starts[site + 1] as usize);
            row.clear();
            row.extend(
                (s..e)
                    .filter(|&k| k - s == all.me[site] as usize || all.c[k].abs() >= self.drop)
                    .map(|k| (all.idx[k], all.c[k])),
            );
            let (idx, c, groups) = (&mut used.idx, &mut used.c, &mut used.groups);
            used.me.push(super::local::group_by_class(&row, classes, site as u32, idx, c, groups));
            used.starts.push(used.idx.len() as u32);
        }
    }
}

impl Rows {
    #[inline]
    fn of(&self, site: u32) -> (&[u32], &[f64]) {
        let (s, e) = (self.starts[site as usize] as usize, self.starts[site as usize + 1] as usize);
        (&self.idx[s..e], &self.c[s..e])
    }

    fn observe_chunk(&mut self, nodes: &[(u32, f64)]) -> bool {
        let n = nodes.len();
        if n == 0 {
            return true;
        }
        let n_sites = self.me.len();
        // Point -> the chunk's nodes on it, chained.
        let mut head = vec![NONE; n_sites];
        let mut next = vec![NONE; n];
        for (i, &(site, _)) in nodes.iter().enumerate() {
            next[i] = head[site as usize];
            head[site as usize] = i as u32;
        }
        // S = C_NN + Sigma_N, and the points within reach of a node.
        let mut s = DMatrix::<f64>::zeros(n, n);
        let mut place = vec![NONE; n_sites];
        let mut affected: Vec<u32> = Vec::new();
        for (i, &(site, noise)) in nodes.iter().enumerate() {
            let (idx, c) = self.of(site);
            for (&t, &ct) in idx.iter().zip(c) {
                let mut j = head[t as usize];
                while j != NONE {
                    s[(i, j as usize)] = ct;
                    j = next[j as usize];
                }
                if place[t as usize] == NONE {
                    place[t as usize] = affected.len() as u32;
                    affected.push(t);
                }
            }
            s[(i, i)] += noise;
        }
        let Some(chol) = s.cholesky() else {
            return false;
        };
        // V = L^{-1} C(N, affected): column `a` is the update's factor for
        // point `affected[a]`.
        let mut v = DMatrix::<f64>::zeros(n, affected.len());
        for (i, &(site, _)) in nodes.iter().enumerate() {
            let (idx, c) = self.of(site);
            for (&t, &ct) in idx.iter().zip(c) {
                v[(i, place[t as usize] as usize)] = ct;
            }
        }
        // (Only the lower triangle of `l_dirty` is the factor, and only it
        // is read.)
        if !chol.l_dirty().solve_lower_triangular_mut(&mut v) {
            return false;
        }
        for &t in &affected {
            let a = place[t as usize] as usize;
            let (s, e) = (self.starts[t as usize] as usize, self.starts[t as usize + 1] as usize);
            for k in s..e {
                let b = place[self.idx[k] as usize];
                if b != NONE {
                    self.c[k] -= v.column(a).dot(&v.column(b as usize));
                }
            }
        }
        true
    }
}
