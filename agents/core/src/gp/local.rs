//! The fast coverage belief: a truncated kernel, merged repeated
//! observations and local conjugate-gradient corrections (module docs of
//! [`crate::gp`]).

use crate::error::CoreError;
use crate::math::{floor_i64, Vector};

use super::posterior::{SiteCovariance, POSTERIOR_REACH};
use super::{clamp01, dot, envelope, normal_class, CoverageModel, GpParams, Sample, NORMAL_CLASSES};

/// A uniform grid with CSR buckets, for radius-`R` neighbour queries.
#[derive(Debug, Clone)]
struct Buckets<const D: usize> {
    lo: Vector<D>,
    cell: f64,
    /// Cells to scan on each side of a query point's cell.
    reach: isize,
    dims: [usize; D],
    /// Dense form: CSR offsets, one per cell and one more (empty in the
    /// sparse form).
    starts: Vec<u32>,
    entries: Vec<u32>,
    /// Each entry's point (queries read them in the order they scan).
    at: Vec<Vector<D>>,
    /// Sparse form: each entry's flat cell, ascending (entries within a cell
    /// in the order given, as in the dense form). For a few points over a
    /// large grid: a candidate's free nodes over the target's whole box
    /// (the dense offsets cost a pass over every cell, per candidate).
    cells: Vec<u32>,
}

impl<const D: usize> Buckets<D> {
    /// Buckets over `[lo, hi]` for queries of radius `radius` (cells of
    /// `radius / 2`, scanning two cells each side: fewer distance tests than
    /// one-cell buckets for the same guarantee).
    fn empty(lo: Vector<D>, hi: Vector<D>, radius: f64) -> Self {
        let cell = radius / 2.0;
        let mut dims = [1usize; D];
        for a in 0..D {
            dims[a] = (((hi[a] - lo[a]) / cell).ceil() as usize).max(1);
        }
        let n: usize = dims.iter().product();
        Buckets {
            lo,
            cell,
            reach: 2,
            dims,
            starts: vec![0; n + 1],
            entries: Vec::new(),
            at: Vec::new(),
            cells: Vec::new(),
        }
    }

    /// Empty buckets over the same grid.
    fn same_geometry(&self) -> Self {
        Buckets { starts: vec![0; self.n_cells() + 1], entries: Vec::new(), at: Vec::new(), cells: Vec::new(), ..*self }
    }

    fn n_cells(&self) -> usize {
        self.dims.iter().product()
    }

    /// Cell coordinates of `x`, or `None` outside the grid.
    #[inline]
    fn coords(&self, x: &Vector<D>) -> Option<[usize; D]> {
        let mut c = [0usize; D];
        for a in 0..D {
            let f = (x[a] - self.lo[a]) / self.cell;
            if !(f >= 0.0 && f < self.dims[a] as f64) {
                return None;
            }
            // `f >= 0`: truncation is `floor`, without its library call.
            c[a] = f as usize;
        }
        Some(c)
    }

    #[inline]
    fn flat(&self, c: &[usize; D]) -> usize {
        let mut f = 0;
        for a in (0..D).rev() {
            f = f * self.dims[a] + c[a];
        }
        f
    }

    /// Rebuilds the buckets from points (those outside the grid are skipped).
    fn fill(&mut self, points: impl Iterator<Item = Vector<D>> + Clone) {
        let n = self.n_cells();
        self.starts.clear();
        self.starts.resize(n + 1, 0);
        for p in points.clone() {
            if let Some(c) = self.coords(&p) {
                let f = self.flat(&c);
                self.starts[f + 1] += 1;
            }
        }
        for c in 0..n {
            self.starts[c + 1] += self.starts[c];
        }
        let mut next = self.starts.clone();
        self.entries.clear();
        self.entries.resize(self.starts[n] as usize, 0);
        self.at.clear();
        self.at.resize(self.starts[n] as usize, Vector::<D>::zeros());
        for (i, p) in points.enumerate() {
            if let Some(c) = self.coords(&p) {
                let f = self.flat(&c);
                self.entries[next[f] as usize] = i as u32;
                self.at[next[f] as usize] = p;
                next[f] += 1;
            }
        }
    }

    /// Rebuilds the buckets from points in the sparse form (those outside
    /// the grid are skipped): the same queries, in the same order, as
    /// [`Self::fill`], at a cost that grows with the points, not the cells.
    fn fill_sparse(&mut self, points: impl Iterator<Item = Vector<D>>) {
        debug_assert!(u32::try_from(self.n_cells()).is_ok(), "a sparse grid's cells are numbered in u32");
        let mut pairs: Vec<(u32, u32, Vector<D>)> = points
            .enumerate()
            .filter_map(|(i, p)| self.coords(&p).map(|c| (self.flat(&c) as u32, i as u32, p)))
            .collect();
        // By cell, then by index: within a cell, the order given.
        pairs.sort_unstable_by_key(|&(c, i, _)| (c, i));
        self.starts.clear();
        self.cells = pairs.iter().map(|&(c, _, _)| c).collect();
        self.entries = pairs.iter().map(|&(_, i, _)| i).collect();
        self.at = pairs.iter().map(|&(_, _, p)| p).collect();
    }

    /// Calls `f(i, point)` for every bucketed index in the cells within
    /// `reach` of `x`'s cell: a superset of the points within `radius` of `x`.
    #[inline]
    fn for_each_near(&self, x: &Vector<D>, mut f: impl FnMut(usize, &Vector<D>)) {
        let mut lo = [0usize; D];
        let mut hi = [0usize; D];
        for a in 0..D {
            let f = (x[a] - self.lo[a]) / self.cell;
            if !f.is_finite() {
                return;
            }
            let c = floor_i64(f) as isize;
            let l = (c - self.reach).max(0);
            let h = (c + self.reach).min(self.dims[a] as isize - 1);
            if l > h {
                return;
            }
            lo[a] = l as usize;
            hi[a] = h as usize;
        }
        // Iterate rows along axis 0 contiguously.
        let mut idx = lo;
        loop {
            let row_start = self.flat(&idx);
            let row_end = row_start + (hi[0] - lo[0]);
            let (s, e) = if self.starts.is_empty() {
                let (first, last) = (row_start as u32, row_end as u32);
                (self.cells.partition_point(|&c| c < first), self.cells.partition_point(|&c| c <= last))
            } else {
                (self.starts[row_start] as usize, self.starts[row_end + 1] as usize)
            };
            for (&i, p) in self.entries[s..e].iter().zip(&self.at[s..e]) {
                f(i as usize, p);
            }
            let mut a = 1;
            loop {
                if a >= D {
                    return;
                }
                if idx[a] < hi[a] {
                    idx[a] += 1;
                    break;
                }
                idx[a] = lo[a];
                a += 1;
            }
        }
    }
}

/// A symmetric sparse matrix in CSR form.
#[derive(Debug, Default, Clone)]
struct SparseSym {
    starts: Vec<usize>,
    cols: Vec<u32>,
    vals: Vec<f64>,
    /// Working memory of [`LocalCoverage::push_row`]: one row (as long as
    /// the longest neighbour list met).
    row_cols: Vec<u32>,
    row_vals: Vec<f64>,
}

/// `a` with `jitter` added to its diagonal.
fn system_with(a: &SparseSym, jitter: f64) -> std::borrow::Cow<'_, SparseSym> {
    if jitter == 0.0 {
        return std::borrow::Cow::Borrowed(a);
    }
    let mut b = a.clone();
    for i in 0..b.starts.len() - 1 {
        for k in b.starts[i]..b.starts[i + 1] {
            if b.cols[k] as usize == i {
                b.vals[k] += jitter;
            }
        }
    }
    std::borrow::Cow::Owned(b)
}

/// A [`SparseSym`] laid out for its product (sliced ELLPACK, "SELL-4"):
/// the rows sorted by length, longest first, in slices of four, each
/// slice's rows padded with zeros to one width (a multiple of four) and
/// their entries interleaved, entry `k` of the slice's four rows side by
/// side. A slice's four rows are summed together: no per-row loop setup or
/// remainder, and four independent rows in flight. The rows of a local
/// system differ in length (10 to 40 entries); sorted, the padding is
/// about 10 % of the non-zeros.
#[derive(Debug, Default, Clone)]
struct Sliced {
    /// Slice `s`'s rows (four per slice; `u32::MAX` pads the last).
    rows: Vec<u32>,
    /// Slice `s`'s entries are `starts[s]..starts[s + 1]`, four per column.
    starts: Vec<usize>,
    /// The columns, in `u32` (`cols`) or, for an order of at most
    /// [`SMALL_ORDER`], in bytes (`cols8`, the other then empty).
    cols: Vec<u32>,
    cols8: Vec<u8>,
    vals: Vec<f64>,
    /// The order: `y`'s length.
    n: usize,
    /// The counting sort's counts, kept between fills.
    count: Vec<usize>,
}

/// Rows a slice holds.
const SLICE: usize = 4;

/// Systems of at most this order (most candidates') index `x` by a byte:
/// an array of this length indexed by a `u8` needs neither a bounds check
/// nor a mask, one instruction less per stored entry.
const SMALL_ORDER: usize = 256;

impl Sliced {
    /// Lays `a` out in `self`'s memory.
    fn fill(&mut self, a: &SparseSym) {
        let n = a.starts.len() - 1;
        self.n = n;
        // Rows by length, longest first (counting sort: lengths are short).
        let len = |i: usize| a.starts[i + 1] - a.starts[i];
        let longest = (0..n).map(len).max().unwrap_or(0);
        let count = &mut self.count;
        count.clear();
        count.resize(longest + 2, 0);
        for i in 0..n {
            count[longest - len(i) + 1] += 1;
        }
        for l in 0..=longest {
            count[l + 1] += count[l];
        }
        self.rows.clear();
        self.rows.resize(n.div_ceil(SLICE) * SLICE, u32::MAX);
        for i in 0..n {
            let at = &mut count[longest - len(i)];
            self.rows[*at] = i as u32;
            *at += 1;
        }
        // Each slice's width is its first (longest) row's length, rounded
        // up to an even number (the product takes four columns at a time,
        // and a last two). Every slot is written below: the
        // memory is only grown (zeroing it at every call cost more than
        // the copy).
        self.starts.clear();
        self.starts.push(0);
        let mut total = 0;
        for slice in self.rows.chunks_exact(SLICE) {
            total += len(slice[0] as usize).div_ceil(2) * 2 * SLICE;
            self.starts.push(total);
        }
        let small = n <= SMALL_ORDER;
        if small {
            self.cols8.resize(total.max(self.cols8.len()), 0);
            self.cols8.truncate(total);
            self.cols.clear();
        } else {
            self.cols.resize(total.max(self.cols.len()), 0);
            self.cols.truncate(total);
            self.cols8.clear();
        }
        self.vals.resize(total.max(self.vals.len()), 0.0);
        self.vals.truncate(total);
        for (s, slice) in self.rows.chunks_exact(SLICE).enumerate() {
            let (base, end) = (self.starts[s], self.starts[s + 1]);
            for (r, &row) in slice.iter().enumerate() {
                // (The last slice's missing rows: padding only.)
                let (cols, vals) = match a.starts.get(row as usize..row as usize + 2) {
                    Some(w) => (&a.cols[w[0]..w[1]], &a.vals[w[0]..w[1]]),
                    None => (&[][..], &[][..]),
                };
                let r = r & (SLICE - 1);
                if small {
                    // (A column below the order fits a byte.)
                    Self::interleave(
                        cols.iter().map(|&c| c as u8),
                        vals,
                        &mut self.cols8[base..end],
                        &mut self.vals[base..end],
                        r,
                    );
                } else {
                    Self::interleave(
                        cols.iter().copied(),
                        vals,
                        &mut self.cols[base..end],
                        &mut self.vals[base..end],
                        r,
                    );
                }
            }
        }
    }

    /// Writes one row's entries into place `r` of each group of a slice's
    /// four, padding with zeros after them.
    #[inline]
    fn interleave<C: Copy + Default>(
        cols: impl Iterator<Item = C>,
        vals: &[f64],
        dst_cols: &mut [C],
        dst_vals: &mut [f64],
        r: usize,
    ) {
        let mut slots = dst_cols.chunks_exact_mut(SLICE).zip(dst_vals.chunks_exact_mut(SLICE));
        // (The row's entries first: `zip` then takes no slot past them.)
        for ((c, &v), (dc, dv)) in cols.zip(vals).zip(slots.by_ref()) {
            dc[r] = c;
            dv[r] = v;
        }
        for (dc, dv) in slots {
            dc[r] = C::default();
            dv[r] = 0.0;
        }
    }

    /// The length of the `x` that [`Self::mul`] reads: a power of two at
    /// least the order, and at least [`SMALL_ORDER`] for a small system.
    fn x_len(&self) -> usize {
        if self.n <= SMALL_ORDER {
            SMALL_ORDER
        } else {
            self.n.next_power_of_two()
        }
    }

    /// `y = A x`, `x` of length [`Self::x_len`] (the entries beyond the
    /// order unread). Each row keeps four running sums, entry `k` into sum
    /// `k % 4` (one sum's chain of dependent additions was the product's
    /// limit), added as `(s0 + s1) + (s2 + s3)`: the sums of the CSR rows,
    /// bit for bit (a padding entry adds `0 * x`). A column is a byte into
    /// an array of [`SMALL_ORDER`] (a small system) or is masked to `x`'s
    /// power-of-two length: either proves it in bounds without a
    /// comparison per entry.
    fn mul(&self, x: &[f64], y: &mut [f64]) {
        debug_assert!(x.len() == self.x_len() && y.len() == self.n);
        if let Some(x) = x.first_chunk::<SMALL_ORDER>().filter(|_| self.n <= SMALL_ORDER) {
            self.mul_with(&self.cols8, |c| x[usize::from(c)], y);
        } else {
            let mask = x.len().next_power_of_two() - 1;
            let x = &x[..=mask];
            self.mul_with(&self.cols, |c| x[c as usize & mask], y);
        }
    }

    /// Adds a slice's entries `W` columns at a time (entry `W j + l` of
    /// every row to its sum `l`), and returns the columns left over.
    #[inline(always)]
    fn add_columns<'a, const W: usize, C: Copy>(
        acc: &mut [[f64; 4]; SLICE],
        cols: &'a [C],
        vals: &'a [f64],
        at: &impl Fn(C) -> f64,
    ) -> (&'a [C], &'a [f64]) {
        let (cs, vs) = (cols.chunks_exact(W * SLICE), vals.chunks_exact(W * SLICE));
        let rest = (cs.remainder(), vs.remainder());
        for (c, v) in cs.zip(vs) {
            for l in 0..W {
                for r in 0..SLICE {
                    acc[r][l] += v[l * SLICE + r] * at(c[l * SLICE + r]);
                }
            }
        }
        rest
    }

    /// [`Self::mul`] with the columns `cols` and `x` read through `at`.
    #[inline(always)]
    fn mul_with<C: Copy>(&self, cols: &[C], at: impl Fn(C) -> f64, y: &mut [f64]) {
        for (s, rows) in self.rows.chunks_exact(SLICE).enumerate() {
            let (b, e) = (self.starts[s], self.starts[s + 1]);
            let mut acc = [[0.0f64; 4]; SLICE];
            // Four columns of the slice at a time: entry `4 j + l` of every
            // row goes to its sum `l`; a last two columns (a width of
            // `4 j + 2`) to sums 0 and 1.
            let (c_last, v_last) = Self::add_columns::<4, C>(&mut acc, &cols[b..e], &self.vals[b..e], &at);
            Self::add_columns::<2, C>(&mut acc, c_last, v_last, &at);
            for (&row, a) in rows.iter().zip(&acc) {
                if let Some(yi) = y.get_mut(row as usize) {
                    *yi = (a[0] + a[1]) + (a[2] + a[3]);
                }
            }
        }
    }
}

/// Conjugate gradients for `A x = b` from `x`'s initial value; stops at
/// `|r| <= tol |b|`. Returns whether it got there (not on running out of
/// iterations, or on a direction with `p^T A p <= 0`: `A` not positive
/// definite).
fn conjugate_gradient(a: &Sliced, b: &[f64], x: &mut [f64], tol: f64, max_iter: usize) -> bool {
    conjugate_gradient_in(a, b, x, tol, max_iter, &mut CgWork::default())
}

/// The vectors of [`conjugate_gradient`], kept between calls.
#[derive(Debug, Default)]
struct CgWork {
    p: Vec<f64>,
    ap: Vec<f64>,
    r: Vec<f64>,
}

/// [`conjugate_gradient`] in the vectors of `work` (their contents on
/// entry do not matter).
fn conjugate_gradient_in(a: &Sliced, b: &[f64], x: &mut [f64], tol: f64, max_iter: usize, work: &mut CgWork) -> bool {
    let n = b.len();
    let CgWork { p, ap, r } = work;
    // The vectors `mul` reads have its length (zero beyond `n`).
    let padded = a.x_len();
    p.clear();
    p.resize(padded, 0.0);
    p[..n].copy_from_slice(x);
    ap.clear();
    ap.resize(n, 0.0);
    // From zero (every candidate's start) the residual is `b` itself:
    // `A 0` sums only zeros, and `b - 0` is `b`, bit for bit.
    r.clear();
    if x.iter().all(|&v| v == 0.0) {
        r.extend_from_slice(b);
    } else {
        a.mul(p, ap);
        r.extend(b.iter().zip(ap.iter()).map(|(b, ax)| b - ax));
    }
    let b_norm2 = dot(b, b);
    if b_norm2 == 0.0 {
        x.iter_mut().for_each(|v| *v = 0.0);
        return true;
    }
    let stop = tol * tol * b_norm2;
    p[..n].copy_from_slice(r);
    let mut rr = dot(r, r);
    let (p, ap, r) = (&mut p[..], &mut ap[..], &mut r[..]);
    for _ in 0..max_iter {
        if rr <= stop {
            break;
        }
        a.mul(p, ap);
        let pap = dot(&p[..n], ap);
        if pap <= 0.0 {
            break;
        }
        let step = rr / pap;
        let rr_new = step_and_norm(x, &p[..n], r, ap, step);
        let beta = rr_new / rr;
        rr = rr_new;
        for (p, r) in p[..n].iter_mut().zip(r.iter()) {
            *p = r + beta * *p;
        }
    }
    rr <= stop
}

/// One step of conjugate gradients' iterate and residual, `x += step p`
/// and `r -= step ap`, returning the new `r . r`: one pass where the two
/// updates and [`dot`] took three, with `dot`'s sums (entry `k` into sum
/// `k % 4`, added as `(s0 + s1) + (s2 + s3)`), so the same bits.
/// (Through chunks: no bounds checks, and the updates vectorise.)
#[inline]
fn step_and_norm(x: &mut [f64], p: &[f64], r: &mut [f64], ap: &[f64], step: f64) -> f64 {
    let n = r.len();
    let (x, p, ap) = (&mut x[..n], &p[..n], &ap[..n]);
    let mut s = [0.0f64; 4];
    let (mut xs, mut ps) = (x.chunks_exact_mut(4), p.chunks_exact(4));
    let (mut rs, mut aps) = (r.chunks_exact_mut(4), ap.chunks_exact(4));
    for (((xc, pc), rc), ac) in (&mut xs).zip(&mut ps).zip(&mut rs).zip(&mut aps) {
        for l in 0..4 {
            xc[l] += step * pc[l];
            rc[l] -= step * ac[l];
            s[l] += rc[l] * rc[l];
        }
    }
    let tail = xs.into_remainder().iter_mut().zip(ps.remainder());
    let tail = tail.zip(rs.into_remainder().iter_mut().zip(aps.remainder()));
    for (l, ((x, p), (r, ap))) in tail.enumerate() {
        *x += step * p;
        *r -= step * ap;
        s[l] += *r * *r;
    }
    (s[0] + s[1]) + (s[2] + s[3])
}

/// Appends to `cols[len..]` and `vals[len..]` the node `head[t]` and the
/// kernel value of each point `t` of `idx` (with `k`) that holds a node
/// (`head[t] != NO_NODE`), without a branch (whether a point holds one is
/// not predictable); returns the new length. `head` is of a power-of-two
/// length; `cols` and `vals` are of one power-of-two length, with room
/// for every point.
#[inline]
fn gather_present(head: &[u32], idx: &[u32], k: &[f64], cols: &mut [u32], vals: &mut [f64], mut len: usize) -> usize {
    assert!(head.len().is_power_of_two(), "a node set's site heads are of a power-of-two length");
    let mask = head.len() - 1;
    let head = &head[..=mask];
    assert!(cols.len().is_power_of_two() && cols.len() == vals.len(), "a row's buffers are of one power-of-two length");
    // (Each entry is written at `len`, at most the entries read so far, so
    // within the buffers' room for every point: masked, not checked.)
    let room = cols.len() - 1;
    let (cols, vals) = (&mut cols[..=room], &mut vals[..=room]);
    for (&t, &kt) in idx.iter().zip(k) {
        let j = head[t as usize & mask];
        cols[len & room] = j;
        vals[len & room] = kt;
        len += usize::from(j != NO_NODE);
    }
    len
}

/// Appends `row` (a point `me`'s neighbours and their values) to `idx` and
/// `k`, grouped by the neighbours' `classes` (each group in `row`'s
/// order), and the groups' bounds within it to `groups`
/// ([`NORMAL_CLASSES`] + 1 of them); returns where it put `me` (`u32::MAX`
/// if `row` lacks it).
pub(super) fn group_by_class(
    row: &[(u32, f64)],
    classes: &[u8],
    me: u32,
    idx: &mut Vec<u32>,
    k: &mut Vec<f64>,
    groups: &mut Vec<u32>,
) -> u32 {
    let start = idx.len();
    let mut at = u32::MAX;
    groups.push(0);
    for c in 0..NORMAL_CLASSES as u8 {
        for &(j, kj) in row.iter().filter(|(j, _)| classes[*j as usize] == c) {
            if j == me {
                at = (idx.len() - start) as u32;
            }
            idx.push(j);
            k.push(kj);
        }
        groups.push((idx.len() - start) as u32);
    }
    at
}

/// Appends to `m`'s last row node `i`'s row of a system over nodes on
/// target points, at most one on each: its point's list (`idx`, `k`, the
/// point itself at `me`, `u32::MAX` if absent) with the points holding no
/// node (`head`) dropped, and `noise` on the diagonal. The list is grouped
/// by [`normal_class`] (`groups`: group `c` is `groups[c]..groups[c + 1]`),
/// and only the groups of the classes in `classes` (a mask: those of the
/// system's nodes) are read; the others hold no node.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn push_listed_row(
    head: &[u32],
    idx: &[u32],
    k: &[f64],
    groups: &[u32],
    classes: u8,
    me: u32,
    i: usize,
    noise: f64,
    m: &mut SparseSym,
) {
    // The row is gathered in a buffer (unlike the matrix's own memory, it
    // needs no zeroing per row), through a power-of-two-long `head`, each
    // index masked to its length: that proves it in bounds without a
    // comparison per entry. The node's own point is written between the
    // entries before and after it (with the noise on the diagonal), so the
    // loops do not test for it.
    // (Of a power-of-two length: `gather_present` masks its writes.)
    let room = idx.len().next_power_of_two();
    if m.row_cols.len() < room {
        m.row_cols.resize(room, 0);
        m.row_vals.resize(room, 0.0);
    }
    let (cols, vals) = (&mut m.row_cols[..room], &mut m.row_vals[..room]);
    let mut len = 0;
    let mut left = classes;
    while left != 0 {
        let c = left.trailing_zeros() as usize;
        left &= left - 1;
        let (s, e) = (groups[c] as usize, groups[c + 1] as usize);
        let (idx, k) = (&idx[s..e], &k[s..e]);
        // (`me` is `u32::MAX` when the list lacks the point: no diagonal
        // from it, the row as listed.)
        match (me as usize).checked_sub(s).filter(|&mid| mid < idx.len()) {
            Some(mid) => {
                len = gather_present(head, &idx[..mid], &k[..mid], cols, vals, len);
                cols[len] = i as u32;
                vals[len] = k[mid] + noise;
                len = gather_present(head, &idx[mid + 1..], &k[mid + 1..], cols, vals, len + 1);
            }
            None => len = gather_present(head, idx, k, cols, vals, len),
        }
    }
    m.cols.extend_from_slice(&cols[..len]);
    m.vals.extend_from_slice(&vals[..len]);
}

/// Relative residual at which a candidate's local solve stops. The gain is
/// a sum of clamped beliefs; against the exact GP (`tests/gp_fast_vs_exact.rs`)
/// the worst gain error was 1.0 % at 1e-4, 0.93 % at 3e-3 and 3.6 % at 1e-2
/// (2D, 128 rays). 3e-3 took 19 conjugate-gradient iterations instead of 28
/// on the paper-3d bench candidates after one photo, but over 16 seeds of a
/// 2-robot paper-2d fleet it took 9 photos mostly of what another robot had
/// already covered (4 at 1e-4) and stopped at 0.983 coverage at worst (0.989):
/// small gains, where the robots decide, need the tighter solve.
const CG_TOLERANCE_CANDIDATE: f64 = 1e-4;
/// Relative residual at which a 3D candidate's solve stops when its
/// system holds only its own nodes: against the posterior covariance
/// ([`LocalCoverage::gain_posterior`]), or against the kernel while
/// nothing is captured (the posterior then). Measured against the same
/// solves at 1e-10 (BENCHMARKS.md, session 38): over three PSO solves
/// after a photo (1804 candidates) the gain moved by at most 0.021 target
/// points (1.1e-4 of it) at 1e-3, against 0.006 at 1e-4; the fresh bench
/// candidates' by at most 0.0045. A mission's photo needs 4.6 points of
/// `G` or more. The local system with prior nodes keeps
/// [`CG_TOLERANCE_CANDIDATE`]: its prior nodes, seen by many rays, have a
/// tiny noise (its condition number reaches 1e5 in paper-3d), and at 1e-3
/// its gains in a paper-3d mission moved by up to 0.062 points (1.2 % of
/// a small one).
const CG_TOLERANCE_OWN_NODES_3D: f64 = 1e-3;
/// A 2D candidate's system is factored directly when the factorization
/// costs at most this many multiply-adds per non-zero of the matrix (a
/// conjugate-gradient iteration costs one per non-zero and a few vector
/// updates, and 2D systems take 30 to 40 iterations). Timed per system
/// (BENCHMARKS.md, "A direct solve"): 2D candidates take 2 to 5 and solve
/// 2 to 4 times faster than by CG. 3D surface patches take 15 to 65 and
/// converge in 11 to 42 iterations: as fast or faster by CG, which they
/// keep.
const DIRECT_BUDGET_2D: f64 = 20.0;
/// Relative residual of the prior solve after a capture (done once a photo).
const CG_TOLERANCE_CAPTURE: f64 = 1e-9;
const CG_MAX_ITER: usize = 4000;
/// Entries of the kernel lookup table over `[0, R^2]`.
const KERNEL_TABLE_SIZE: usize = 2048;
/// Precomputed target-to-target neighbourhoods are kept only while they hold
/// at most this many entries (12 bytes each); finer targets use buckets.
const NEIGHBOUR_LIST_BUDGET: usize = 4_000_000;
const NO_NODE: u32 = u32::MAX;

/// A GP training point after merging identical samples: `n` observations
/// of `y` at `x` are one observation with noise `sigma_n^2 / n`, which gives
/// exactly the same posterior mean.
#[derive(Debug, Clone, Copy)]
struct Node<const D: usize> {
    x: Vector<D>,
    y: f64,
    noise: f64,
    /// The target point `x` lies on, when neighbour lists are in use.
    site: Option<u32>,
    /// The surface normal of the target point `x` lies on (for `normal_gate`).
    normal: Option<Vector<D>>,
}

/// The order nodes are kept in: lexicographic in `(x, y)`.
fn point_order<const D: usize>(ax: &Vector<D>, ay: f64, bx: &Vector<D>, by: f64) -> std::cmp::Ordering {
    for k in 0..D {
        match ax[k].total_cmp(&bx[k]) {
            std::cmp::Ordering::Equal => {}
            o => return o,
        }
    }
    ay.total_cmp(&by)
}

/// Merges identical `(x, y)` samples into nodes, in a deterministic order.
/// `use_sites` keeps the samples' target indices.
fn merge_samples<const D: usize>(
    samples: &[Sample<D>],
    noise: f64,
    use_sites: bool,
    normals: &[Vector<D>],
) -> Vec<Node<D>> {
    let mut order: Vec<&Sample<D>> = samples.iter().collect();
    order.sort_by(|a, b| point_order(&a.x, a.y, &b.x, b.y));
    let mut nodes: Vec<Node<D>> = Vec::with_capacity(order.len());
    let mut counts: Vec<f64> = Vec::with_capacity(order.len());
    for s in order {
        if let (Some(last), Some(count)) = (nodes.last(), counts.last_mut()) {
            if last.x == s.x && last.y == s.y {
                *count += 1.0;
                continue;
            }
        }
        nodes.push(Node {
            x: s.x,
            y: s.y,
            noise,
            site: if use_sites { s.site } else { None },
            normal: s.site.and_then(|i| normals.get(i as usize).copied()),
        });
        counts.push(1.0);
    }
    for (n, c) in nodes.iter_mut().zip(counts) {
        n.noise = noise / c;
    }
    nodes
}

/// For every target point, the target points within the cutoff radius and
/// their kernel values (CSR).
#[derive(Debug, Clone)]
struct SiteNeighbours {
    starts: Vec<u32>,
    idx: Vec<u32>,
    k: Vec<f64>,
    /// Where each point's list holds the point itself (`u32::MAX` if it
    /// does not: only a normal gate closed to the point's own normal, a
    /// degenerate normal, leaves it out).
    me: Vec<u32>,
    /// Each point's list is grouped by its points' [`normal_class`]: group
    /// `c` of point `s` is entries `groups[g + c]..groups[g + c + 1]` of
    /// its list (`g = s * (NORMAL_CLASSES + 1)`).
    groups: Vec<u32>,
}

impl SiteNeighbours {
    /// Point `site`'s group bounds (see [`Self::groups`]).
    #[inline]
    fn groups_of(&self, site: u32) -> &[u32] {
        let g = site as usize * (NORMAL_CLASSES + 1);
        &self.groups[g..g + NORMAL_CLASSES + 1]
    }

    #[inline]
    fn of(&self, site: u32) -> impl Iterator<Item = (usize, f64)> + '_ {
        let (s, e) = (self.starts[site as usize] as usize, self.starts[site as usize + 1] as usize);
        self.idx[s..e].iter().zip(&self.k[s..e]).map(|(&t, &k)| (t as usize, k))
    }
}

/// Per-call working memory of [`LocalCoverage::gain`], reused through a
/// thread-local so candidates do not allocate target-sized arrays.
#[derive(Debug, Default)]
struct Scratch {
    /// Target index -> first local node on it (`NO_NODE` outside a call;
    /// of a power-of-two length, the padding `NO_NODE`).
    site_pos: Vec<u32>,
    /// Change of the posterior mean per target point (0 outside a call).
    change: Vec<f64>,
    /// Target index -> the candidate's node on it while merging
    /// (`NO_NODE` outside a call).
    merge_pos: Vec<u32>,
    /// Prior node -> its place among the local unknowns (`NO_NODE`
    /// outside a call).
    prior_pos: Vec<u32>,
    /// The direct solver's working memory.
    envelope: envelope::Workspace,
    /// The direct solver's solution.
    solution: Vec<f64>,
    /// The local system, its order and the nodes' places in it
    /// ([`LocalCoverage::connected_system`]).
    system: SparseSym,
    /// The local system laid out for conjugate gradients.
    sliced: Sliced,
    order: Vec<u32>,
    place: Vec<u32>,
    /// The prior nodes near a candidate's new nodes, in the order first
    /// met, and their noise once the candidate's twins are merged in: as
    /// long as the prior (only a prefix is used), so that they are filled
    /// by index, with no call that could grow them in the walk.
    near_prior: Vec<u32>,
    near_noise: Vec<f64>,
    /// Conjugate gradients' vectors.
    cg: CgWork,
    /// The local node set's site chains.
    next: Vec<u32>,
    /// The local right-hand side, and its reordering.
    residual: Vec<f64>,
    reordered_residual: Vec<f64>,
}

/// The parts of [`Scratch`] that [`LocalCoverage::gain_posterior`] works in.
struct PosteriorWork<'a> {
    head: &'a mut Vec<u32>,
    next: &'a mut Vec<u32>,
    system: &'a mut SparseSym,
    sliced: &'a mut Sliced,
    cg: &'a mut CgWork,
    solution: &'a mut Vec<f64>,
    residual: &'a mut Vec<f64>,
    change: &'a mut Vec<f64>,
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
}

/// The fast coverage belief: truncated kernel, local sparse solves.
#[derive(Debug, Clone)]
pub struct LocalCoverage<const D: usize> {
    params: GpParams,
    radius2: f64,
    /// `kernel_d2` sampled on `[0, R^2]`, for linear interpolation.
    table: Vec<f64>,
    table_scale: f64,
    targets: Vec<Vector<D>>,
    normals: Vec<Vector<D>>,
    /// Each target point's [`normal_class`].
    classes: Vec<u8>,
    target_buckets: Buckets<D>,
    sites: Option<SiteNeighbours>,
    /// Every captured sample, as given.
    samples: Vec<Sample<D>>,
    /// The samples within the grid (farther ones cannot change any belief),
    /// merged into nodes.
    nodes: Vec<Node<D>>,
    /// Target index -> first prior node on it; chained through `site_next`
    /// (a power-of-two length, the padding `NO_NODE`).
    site_head: Vec<u32>,
    site_next: Vec<u32>,
    /// The classes of the points that hold a prior node (a mask).
    site_classes: u8,
    /// Buckets over the prior nodes that lie on no target point.
    free_buckets: Buckets<D>,
    free_nodes: Vec<u32>,
    alpha: Vec<f64>,
    mu_raw: Vec<f64>,
    mu: Vec<f64>,
    /// Diagonal noise the last prior solve had to add (0 if none).
    jitter: f64,
    /// The posterior covariance between target points (3D, while every
    /// captured node near the target lies on a target point and the prior
    /// solve needed no jitter; `crate::gp::posterior`): a candidate whose
    /// nodes lie on target points is scored through it.
    posterior: Option<SiteCovariance>,
}

impl<const D: usize> LocalCoverage<D> {
    /// An empty belief (nothing captured) over `targets` with outward
    /// `normals`.
    pub fn new(targets: &[Vector<D>], normals: &[Vector<D>], params: GpParams) -> Result<Self, CoreError> {
        params.validate()?;
        if targets.is_empty() {
            return Err(CoreError::invalid("target", "the target has no points"));
        }
        if normals.len() != targets.len() {
            return Err(CoreError::invalid("target.normals", "one normal per target point is needed"));
        }
        params.check_normals(normals)?;
        let r = params.cutoff_radius();
        let mut lo = targets[0];
        let mut hi = targets[0];
        for t in targets {
            lo = lo.inf(t);
            hi = hi.sup(t);
        }
        lo -= Vector::<D>::repeat(r * 1.001);
        hi += Vector::<D>::repeat(r * 1.001);
        let mut target_buckets = Buckets::empty(lo, hi, r);
        target_buckets.fill(targets.iter().copied());
        let free_buckets = target_buckets.same_geometry();
        let radius2 = r * r;
        let table_scale = KERNEL_TABLE_SIZE as f64 / radius2;
        let table = (0..=KERNEL_TABLE_SIZE + 1).map(|i| params.kernel_d2(i as f64 / table_scale)).collect();
        let mut me = LocalCoverage {
            params,
            radius2,
            table,
            table_scale,
            targets: targets.to_vec(),
            normals: normals.to_vec(),
            classes: normals.iter().map(normal_class).collect(),
            target_buckets,
            sites: None,
            samples: Vec::new(),
            nodes: Vec::new(),
            site_head: vec![NO_NODE; targets.len().next_power_of_two()],
            site_next: Vec::new(),
            site_classes: 0,
            free_buckets,
            free_nodes: Vec::new(),
            alpha: Vec::new(),
            mu_raw: vec![0.0; targets.len()],
            mu: vec![0.0; targets.len()],
            jitter: 0.0,
            posterior: None,
        };
        me.sites = me.site_neighbours();
        if D == 3 && me.sites.is_some() {
            let reach = POSTERIOR_REACH * r;
            let mut buckets = Buckets::empty(lo, hi, reach);
            buckets.fill(targets.iter().copied());
            me.posterior = SiteCovariance::prior(targets, normals, &me.classes, &params, reach, |x, row| {
                buckets.for_each_near(x, |j, _| row.push(j as u32));
            });
        }
        Ok(me)
    }

    /// The diagonal noise the last capture's prior solve had to add to stay
    /// positive definite (0: none, the usual case).
    pub fn jitter(&self) -> f64 {
        self.jitter
    }

    /// Precomputes the target-to-target neighbourhoods, unless too large.
    fn site_neighbours(&self) -> Option<SiteNeighbours> {
        let mut n =
            SiteNeighbours { starts: vec![0], idx: Vec::new(), k: Vec::new(), me: Vec::new(), groups: Vec::new() };
        let mut row: Vec<(u32, f64)> = Vec::new();
        for (i, x) in self.targets.iter().enumerate() {
            row.clear();
            self.target_buckets.for_each_near(x, |j, at| {
                if !self.params.gate_open(Some(&self.normals[i]), Some(&self.normals[j])) {
                    return;
                }
                if let Some(k) = self.k_trunc(x, at) {
                    row.push((j as u32, k));
                }
            });
            let me = group_by_class(&row, &self.classes, i as u32, &mut n.idx, &mut n.k, &mut n.groups);
            n.me.push(me);
            if n.idx.len() > NEIGHBOUR_LIST_BUDGET {
                return None;
            }
            n.starts.push(n.idx.len() as u32);
        }
        Some(n)
    }

    /// The truncated kernel, by table lookup (interpolation error < 1e-6).
    #[inline]
    fn k_trunc(&self, a: &Vector<D>, b: &Vector<D>) -> Option<f64> {
        let d2 = (a - b).norm_squared();
        if d2 < self.radius2 {
            let t = d2 * self.table_scale;
            // `0 <= t < KERNEL_TABLE_SIZE`: a conversion to `u32` is a few
            // instructions where one to `usize` (from `f64`) takes a dozen.
            let i = t as u32 as usize;
            let f = t - i as f64;
            Some(self.table[i] + f * (self.table[i + 1] - self.table[i]))
        } else {
            None
        }
    }

    /// Calls `f(j, k)` for every node `j` of `set` within the cutoff of
    /// `probe`, with the kernel value `k` (the probe itself included if it
    /// is in the set).
    #[inline]
    fn for_each_neighbour(&self, probe: &Node<D>, set: &NodeSet<'_, D>, mut f: impl FnMut(usize, f64)) {
        // (An empty set: the prior before the first photo. Its lists would
        // be walked for nothing.)
        if set.nodes.is_empty() {
            return;
        }
        if let Some(sites) = &self.sites {
            match probe.site {
                Some(site) => {
                    // (Heads of a power-of-two length: masked, not checked.)
                    assert!(set.head.len().is_power_of_two(), "a node set's site heads are of a power-of-two length");
                    let mask = set.head.len() - 1;
                    let head = &set.head[..=mask];
                    for (t, k) in sites.of(site) {
                        let mut j = head[t & mask];
                        while j != NO_NODE {
                            f(j as usize, k);
                            j = set.next[j as usize];
                        }
                    }
                }
                None => self.target_buckets.for_each_near(&probe.x, |t, at| {
                    let mut j = set.head[t];
                    if j != NO_NODE && self.params.gate_open(probe.normal.as_ref(), Some(&self.normals[t])) {
                        if let Some(k) = self.k_trunc(&probe.x, at) {
                            while j != NO_NODE {
                                f(j as usize, k);
                                j = set.next[j as usize];
                            }
                        }
                    }
                }),
            }
        }
        self.for_each_free_neighbour(probe, set, f);
    }

    /// The part of [`Self::for_each_neighbour`] over the set's nodes on no
    /// target point.
    #[inline]
    fn for_each_free_neighbour(&self, probe: &Node<D>, set: &NodeSet<'_, D>, mut f: impl FnMut(usize, f64)) {
        if set.free_ids.is_empty() {
            return;
        }
        set.free.for_each_near(&probe.x, |q, at| {
            let j = set.free_ids[q] as usize;
            // (Without a gate, as usual, the normals are not read.)
            if self.params.normal_gate.is_some()
                && !self.params.gate_open(probe.normal.as_ref(), set.nodes[j].normal.as_ref())
            {
                return;
            }
            if let Some(k) = self.k_trunc(&probe.x, at) {
                f(j, k);
            }
        });
    }

    /// Builds the sparse `K + diag(noise)` over a node set.
    fn system(&self, set: &NodeSet<'_, D>) -> SparseSym {
        let mut m = SparseSym::default();
        self.system_into(set, &mut m);
        m
    }

    /// [`Self::system`], in `m`'s memory.
    fn system_into(&self, set: &NodeSet<'_, D>, m: &mut SparseSym) {
        self.empty_system(set.nodes.len(), m);
        let single = set.next.iter().all(|&j| j == NO_NODE);
        for i in 0..set.nodes.len() {
            self.push_row(set, i, single, m);
            m.starts.push(m.cols.len());
        }
    }

    /// Empties `m` to no row yet, with room for `n_nodes` rows of the
    /// usual length.
    fn empty_system(&self, n_nodes: usize, m: &mut SparseSym) {
        let per_row = self.sites.as_ref().map_or(16, |s| s.idx.len() / self.targets.len().max(1) + 1);
        m.starts.clear();
        m.cols.clear();
        m.vals.clear();
        m.starts.reserve(n_nodes + 1);
        m.cols.reserve(n_nodes * per_row);
        m.vals.reserve(n_nodes * per_row);
        m.starts.push(0);
    }

    /// Appends row `i` of `K + diag(noise)` over `set` to `m`'s last row
    /// (columns: the set's indices). `single`: at most one node per target
    /// point.
    #[inline]
    fn push_row(&self, set: &NodeSet<'_, D>, i: usize, single: bool, m: &mut SparseSym) {
        let n = &set.nodes[i];
        // With at most one node per target point (the usual case), a row
        // of a node on a target point is its precomputed neighbour list
        // with the absent points dropped; the drop is done without a
        // branch (whether a neighbour is present is not predictable).
        if let (Some(site), Some(sites), true) = (n.site, &self.sites, single) {
            let (s, e) = (sites.starts[site as usize] as usize, sites.starts[site as usize + 1] as usize);
            let groups = sites.groups_of(site);
            let me = sites.me[site as usize];
            push_listed_row(set.head, &sites.idx[s..e], &sites.k[s..e], groups, set.classes, me, i, n.noise, m);
            self.for_each_free_neighbour(n, set, |j, k| {
                m.cols.push(j as u32);
                m.vals.push(k);
            });
            return;
        }
        self.for_each_neighbour(n, set, |j, k| {
            m.cols.push(j as u32);
            m.vals.push(if i == j { k + n.noise } else { k });
        });
    }

    /// Whether some target point lies within the cutoff of `n` (its
    /// [`Self::for_each_target`] calls back at least once).
    fn near_target(&self, n: &Node<D>) -> bool {
        if let (Some(_), Some(_)) = (n.site, &self.sites) {
            // Its own point's neighbour list holds the point itself.
            return true;
        }
        let mut near = false;
        self.target_buckets.for_each_near(&n.x, |t, at| {
            near = near
                || (self.params.gate_open(n.normal.as_ref(), Some(&self.normals[t]))
                    && self.k_trunc(&n.x, at).is_some());
        });
        near
    }

    /// The system over the nodes of `set` that matter to a gain: those
    /// near a target point and every node connected to them through the
    /// system's non-zeros. The others form parts of the system of their
    /// own, whose solution changes no target point's mean: leaving them
    /// out changes no gain. Rows are built only for the nodes kept.
    /// Builds the system in `m` and `order[new] = old` (`place` is working
    /// memory), or returns `false` when every node lies on a target point
    /// (all are kept: [`Self::system`] builds it, as in 3D, where a
    /// candidate's free nodes are rare).
    fn connected_system(
        &self,
        set: &NodeSet<'_, D>,
        m: &mut SparseSym,
        order: &mut Vec<u32>,
        place: &mut Vec<u32>,
    ) -> bool {
        let n_nodes = set.nodes.len();
        if set.nodes.iter().all(|n| n.site.is_some()) && self.sites.is_some() {
            return false;
        }
        let single = set.next.iter().all(|&j| j == NO_NODE);
        place.clear();
        place.resize(n_nodes, NO_NODE);
        order.clear();
        for (i, n) in set.nodes.iter().enumerate() {
            if self.near_target(n) {
                place[i] = order.len() as u32;
                order.push(i as u32);
            }
        }
        self.empty_system(n_nodes, m);
        let mut head = 0;
        while head < order.len() {
            let i = order[head] as usize;
            head += 1;
            let from = m.cols.len();
            self.push_row(set, i, single, m);
            for c in &mut m.cols[from..] {
                let j = *c as usize;
                if place[j] == NO_NODE {
                    place[j] = order.len() as u32;
                    order.push(j as u32);
                }
                *c = place[j];
            }
            m.starts.push(m.cols.len());
        }
        true
    }

    /// Calls `f(t, k)` for every target point `t` within the cutoff of `n`.
    #[inline]
    fn for_each_target(&self, n: &Node<D>, mut f: impl FnMut(usize, f64)) {
        match (n.site, &self.sites) {
            (Some(site), Some(sites)) => sites.of(site).for_each(|(t, k)| f(t, k)),
            _ => self.target_buckets.for_each_near(&n.x, |t, at| {
                if !self.params.gate_open(n.normal.as_ref(), Some(&self.normals[t])) {
                    return;
                }
                if let Some(k) = self.k_trunc(&n.x, at) {
                    f(t, k);
                }
            }),
        }
    }

    /// Site chains (`head` must be all `NO_NODE`, of target size; the
    /// chains' links into `next`, whose contents on entry do not matter),
    /// buckets over the nodes on no target point, and the classes of the
    /// points that hold a node (a mask).
    fn index(&self, nodes: &[Node<D>], head: &mut [u32], next: &mut Vec<u32>) -> (Buckets<D>, Vec<u32>, u8) {
        next.clear();
        next.resize(nodes.len(), NO_NODE);
        let mut free_ids = Vec::new();
        let mut classes = 0u8;
        for (i, n) in nodes.iter().enumerate() {
            match n.site {
                Some(site) => {
                    next[i] = head[site as usize];
                    head[site as usize] = i as u32;
                    classes |= 1 << self.classes[site as usize];
                }
                None => free_ids.push(i as u32),
            }
        }
        // Queries skip the free buckets when there are no free nodes, so an
        // unfilled (empty) index is enough then.
        // The buckets span the free nodes' own box, in cells of the
        // target's buckets: a candidate's free nodes lie within the camera's
        // range, often a small part of a large target's box.
        // Few nodes over many cells still take the sparse form: the same
        // queries, in the same order. The dense form costs a few passes over
        // the cells; the sparse one two binary searches per row of cells a
        // query scans (5 in 2D, 25 in 3D), and every node queries.
        let mut free = Buckets {
            starts: Vec::new(),
            entries: Vec::new(),
            at: Vec::new(),
            cells: Vec::new(),
            ..self.target_buckets
        };
        if let Some(&first) = free_ids.first() {
            let (mut lo, mut hi) = (nodes[first as usize].x, nodes[first as usize].x);
            for &i in &free_ids {
                lo = lo.inf(&nodes[i as usize].x);
                hi = hi.sup(&nodes[i as usize].x);
            }
            free.lo = lo;
            for a in 0..D {
                // A node on the box's upper face lies in its last cell.
                free.dims[a] = ((hi[a] - lo[a]) / free.cell).floor() as usize + 1;
            }
        }
        let n_cells = free.n_cells();
        let rows = (2 * free.reach as usize + 1).pow(D as u32 - 1);
        let points = free_ids.iter().map(|&i| nodes[i as usize].x);
        if nodes.len().saturating_mul(rows).saturating_mul(8) < n_cells && u32::try_from(n_cells).is_ok() {
            free.fill_sparse(points);
        } else if !free_ids.is_empty() {
            free.starts = vec![0; n_cells + 1];
            free.fill(points);
        }
        (free, free_ids, classes)
    }

    /// A candidate's samples within the target's box ([`Self::keep`])
    /// merged into nodes, like [`merge_samples`], but without sorting the
    /// samples on target points: those merge through
    /// `pos` (target index -> node, all `NO_NODE` on entry and on return),
    /// in the order first met. The rest (free samples, and any sample whose
    /// point is not its target point's) go through [`merge_samples`].
    fn merge_candidate(&self, samples: &[Sample<D>], pos: &mut Vec<u32>) -> Vec<Node<D>> {
        let noise = self.params.sigma_n * self.params.sigma_n;
        if self.sites.is_none() {
            let kept: Vec<Sample<D>> = samples.iter().filter(|s| self.keep(s)).copied().collect();
            return merge_samples(&kept, noise, false, &self.normals);
        }
        pos.resize(self.targets.len(), NO_NODE);
        let mut nodes: Vec<Node<D>> = Vec::with_capacity(samples.len());
        let mut rest: Vec<Sample<D>> = Vec::new();
        // (A site node's `noise` counts its observations until the end.)
        for s in samples.iter().filter(|s| self.keep(s)) {
            let Some(site) = s.site.filter(|&i| self.targets.get(i as usize) == Some(&s.x)) else {
                rest.push(*s);
                continue;
            };
            let at = pos[site as usize];
            if at == NO_NODE {
                pos[site as usize] = nodes.len() as u32;
                nodes.push(Node {
                    x: s.x,
                    y: s.y,
                    noise: 1.0,
                    site: Some(site),
                    normal: Some(self.normals[site as usize]),
                });
            } else if nodes[at as usize].y == s.y {
                nodes[at as usize].noise += 1.0;
            } else {
                rest.push(*s);
            }
        }
        for n in &mut nodes {
            pos[n.site.unwrap_or_default() as usize] = NO_NODE;
            n.noise = noise / n.noise;
        }
        nodes.extend(merge_samples(&rest, noise, true, &self.normals));
        nodes
    }

    /// [`CoverageModel::gain`], with the local system factored directly
    /// when that costs at most `budget_iterations` products with it (0:
    /// conjugate gradients only); also says whether it was. `connected`:
    /// solve only the part of the system connected to the target
    /// ([`Self::connected_system`]; the same gain, `false` for tests).
    fn gain_by(
        &self,
        candidate: &[Sample<D>],
        budget_iterations: f64,
        weights: Option<&[f64]>,
        connected: bool,
    ) -> (f64, bool) {
        SCRATCH.with(|cell| {
            let mut scratch = cell.borrow_mut();
            let Scratch {
                site_pos: head,
                change,
                merge_pos,
                prior_pos,
                envelope,
                solution,
                system,
                sliced,
                order,
                place,
                near_prior,
                near_noise,
                cg,
                next,
                residual,
                reordered_residual,
            } = &mut *scratch;
            // (Only the samples within the target's box count.)
            let new_nodes = self.merge_candidate(candidate, merge_pos);
            if new_nodes.is_empty() {
                return (0.0, false);
            }
            // (Nothing captured: the posterior is the kernel, which the local
            // system holds as it is.)
            if let Some(cov) = self.posterior.as_ref().filter(|_| !self.nodes.is_empty()) {
                let own = new_nodes.iter().all(|n| self.on_site(n) || !self.near_target(n));
                if own {
                    let mut nodes = new_nodes;
                    nodes.retain(|n| self.on_site(n));
                    let work = PosteriorWork { head, next, system, sliced, cg, solution, residual, change };
                    return (self.gain_posterior(cov, &nodes, weights, work), false);
                }
            }
            let prior = self.prior_set();
            // A new node on a target point that already holds a prior node
            // with the same label is one more observation of it: merging
            // lowers that node's noise (n observations = noise / n) instead
            // of adding an unknown.
            //
            // Local unknowns: the new nodes, then the prior nodes near any
            // new node (in the order first met). With the warm start at the
            // prior weights, a merged node's residual is `(old noise - new
            // noise) * alpha`; other prior nodes start at 0.
            prior_pos.resize(self.nodes.len(), NO_NODE);
            near_prior.resize(self.nodes.len(), 0);
            near_noise.resize(self.nodes.len(), 0.0);
            let mut nodes: Vec<Node<D>> = Vec::with_capacity(2 * new_nodes.len());
            residual.clear();
            let mut n_near = 0;
            for n in &new_nodes {
                let mut m_p = 0.0;
                self.for_each_neighbour(n, &prior, |j, k| {
                    m_p += k * self.alpha[j];
                    if prior_pos[j] == NO_NODE {
                        prior_pos[j] = n_near as u32;
                        near_prior[n_near] = j as u32;
                        near_noise[n_near] = self.nodes[j].noise;
                        n_near += 1;
                    }
                });
                let twin = n
                    .site
                    .map(|s| self.site_head[s as usize])
                    .filter(|&p| p != NO_NODE && self.nodes[p as usize].y == n.y);
                match twin {
                    // The twin is its own neighbour, so it is listed.
                    Some(p) => {
                        let q = prior_pos[p as usize] as usize;
                        near_noise[q] = 1.0 / (1.0 / near_noise[q] + 1.0 / n.noise);
                    }
                    None => {
                        nodes.push(*n);
                        residual.push(n.y - m_p);
                    }
                }
            }
            for (&p, &new_noise) in near_prior[..n_near].iter().zip(&near_noise[..n_near]) {
                prior_pos[p as usize] = NO_NODE;
                let mut node = self.nodes[p as usize];
                residual.push((node.noise - new_noise) * self.alpha[p as usize]);
                node.noise = new_noise;
                nodes.push(node);
            }
            // (All `NO_NODE` between calls: only its first call fills it.)
            head.resize(self.targets.len().next_power_of_two(), NO_NODE);
            // (Of a power-of-two length: the scatter masks its indices.)
            change.resize(self.targets.len().next_power_of_two(), 0.0);
            let (free, free_ids, classes) = self.index(&nodes, head, next);
            let local = NodeSet { nodes: &nodes, head, next, free: &free, free_ids: &free_ids, classes };
            let reordered = connected && self.connected_system(&local, system, order, place);
            if !reordered {
                self.system_into(&local, system);
            }
            for n in &nodes {
                if let Some(site) = n.site {
                    head[site as usize] = NO_NODE;
                }
            }
            // The connected system's rows are in its own order.
            if reordered {
                nodes = order.iter().map(|&i| nodes[i as usize]).collect();
                reordered_residual.clear();
                reordered_residual.extend(order.iter().map(|&i| residual[i as usize]));
                std::mem::swap(residual, reordered_residual);
            }
            // Factored directly when that costs at most what conjugate
            // gradients would (the usual case in 2D, where the unknowns lie
            // along outlines); otherwise, or if the factorization finds the
            // truncated system not positive definite, iterated. A breakdown
            // leaves `delta` at its last iterate, which still ranks the
            // candidate; the prior solve below guards itself.
            let budget = budget_iterations * system.cols.len() as f64;
            let direct = budget_iterations > 0.0
                && envelope::solve_in(envelope, &system.starts, &system.cols, &system.vals, residual, budget, solution);
            if !direct {
                solution.clear();
                solution.resize(nodes.len(), 0.0);
                sliced.fill(system);
                // (Nothing captured: the system is the posterior's.)
                let own = D == 3 && self.nodes.is_empty();
                let tol = if own { CG_TOLERANCE_OWN_NODES_3D } else { CG_TOLERANCE_CANDIDATE };
                let _ = conjugate_gradient_in(sliced, residual, solution, tol, CG_MAX_ITER, cg);
            }
            let delta = &solution[..];
            // Change of the posterior mean at the target points near L. An
            // untouched point adds exactly 0 (`mu = clamp01(mu_raw)`), so
            // when the nodes reach about as many (point, node) pairs as
            // there are points, one pass over every point is cheaper than
            // tracking which were touched.
            // Without precomputed lists, the points near a node are not
            // counted: take the tracked path, which costs what it touches.
            let per_node = self.sites.as_ref().map_or(0, |s| s.idx.len() / self.targets.len().max(1));
            if nodes.len().saturating_mul(per_node) >= self.targets.len() {
                let mask = change.len() - 1;
                let change_all = &mut change[..=mask];
                for (n, d) in nodes.iter().zip(delta) {
                    self.for_each_target(n, |t, k| change_all[t & mask] += k * d);
                }
                return (self.gain_of_change(change, weights), direct);
            }
            let mut touched: Vec<u32> = Vec::new();
            for (n, d) in nodes.iter().zip(delta) {
                if *d == 0.0 {
                    continue;
                }
                self.for_each_target(n, |t, k| {
                    if change[t] == 0.0 {
                        touched.push(t as u32);
                    }
                    change[t] += k * d;
                });
            }
            let mut gain = 0.0;
            for &t in &touched {
                let t = t as usize;
                gain += weights.map_or(1.0, |w| w[t]) * (clamp01(self.mu_raw[t] + change[t]) - self.mu[t]).max(0.0);
                change[t] = 0.0;
            }
            (gain, direct)
        })
    }

    /// The gain of a change of the posterior mean at every target point
    /// (`change`, zeroed on return).
    fn gain_of_change(&self, change: &mut [f64], weights: Option<&[f64]>) -> f64 {
        // An untouched point (`c == 0`) adds exactly 0 (its `mu` is
        // `clamp01(mu_raw)`, and `gain + 0` is `gain`): only the touched
        // ones are summed, in the same order, and only they need resetting.
        // (A weight of 1 multiplies exactly.)
        let mut gain = 0.0;
        let points = change.iter_mut().zip(self.mu_raw.iter().zip(&self.mu));
        match weights {
            None => {
                for (c, (raw, mu)) in points {
                    if *c != 0.0 {
                        gain += (clamp01(raw + *c) - mu).max(0.0);
                        *c = 0.0;
                    }
                }
            }
            Some(w) => {
                for ((c, (raw, mu)), w) in points.zip(w) {
                    if *c != 0.0 {
                        gain += w * (clamp01(raw + *c) - mu).max(0.0);
                        *c = 0.0;
                    }
                }
            }
        }
        gain
    }

    /// Whether `n` lies on its target point (a site of the neighbour lists).
    fn on_site(&self, n: &Node<D>) -> bool {
        n.site.is_some_and(|s| self.targets.get(s as usize) == Some(&n.x))
    }

    /// The gain of a candidate whose nodes all lie on target points, through
    /// the posterior covariance `cov`: `[C_NN + Sigma_N] delta = y_N -
    /// m_P(N)`, solved by conjugate gradients, changes the mean at point `t`
    /// by `C(t, N) delta`.
    fn gain_posterior(
        &self,
        cov: &SiteCovariance,
        nodes: &[Node<D>],
        weights: Option<&[f64]>,
        w: PosteriorWork<'_>,
    ) -> f64 {
        let PosteriorWork { head, next, system: m, sliced, cg, solution, residual, change } = w;
        if nodes.is_empty() {
            return 0.0;
        }
        head.resize(self.targets.len().next_power_of_two(), NO_NODE);
        change.resize(self.targets.len().next_power_of_two(), 0.0);
        next.clear();
        next.resize(nodes.len(), NO_NODE);
        let site = |n: &Node<D>| n.site.unwrap_or_default() as usize;
        let mut classes = 0u8;
        for (i, n) in nodes.iter().enumerate() {
            next[i] = head[site(n)];
            head[site(n)] = i as u32;
            classes |= 1 << self.classes[site(n)];
        }
        let single = next.iter().all(|&j| j == NO_NODE);
        self.empty_system(nodes.len(), m);
        for (i, n) in nodes.iter().enumerate() {
            let s = site(n) as u32;
            let (idx, c) = cov.of(s);
            let me = cov.me(s);
            if single && me != u32::MAX {
                push_listed_row(head, idx, c, cov.groups(s), classes, me, i, n.noise, m);
            } else {
                for (&t, &ct) in idx.iter().zip(c) {
                    let mut j = head[t as usize];
                    while j != NO_NODE {
                        m.cols.push(j);
                        m.vals.push(if j as usize == i { ct + n.noise } else { ct });
                        j = next[j as usize];
                    }
                }
                if me == u32::MAX {
                    m.cols.push(i as u32);
                    m.vals.push(n.noise);
                }
            }
            m.starts.push(m.cols.len());
        }
        for n in nodes {
            head[site(n)] = NO_NODE;
        }
        residual.clear();
        residual.extend(nodes.iter().map(|n| n.y - self.mu_raw[site(n)]));
        solution.clear();
        solution.resize(nodes.len(), 0.0);
        sliced.fill(m);
        // (The table is kept in 3D only.)
        let _ = conjugate_gradient_in(sliced, residual, solution, CG_TOLERANCE_OWN_NODES_3D, CG_MAX_ITER, cg);
        let mask = change.len() - 1;
        let change_all = &mut change[..=mask];
        for (n, d) in nodes.iter().zip(solution.iter()) {
            let (idx, c) = cov.of(site(n) as u32);
            for (&t, &ct) in idx.iter().zip(c) {
                change_all[t as usize & mask] += ct * d;
            }
        }
        self.gain_of_change(change, weights)
    }

    /// Conditions the posterior covariance on a capture's samples (those
    /// kept), or ends it (see [`Self::posterior`]'s field).
    fn observe_posterior(&mut self, samples: &[Sample<D>]) {
        if self.posterior.is_none() {
            return;
        }
        if self.jitter != 0.0 {
            self.posterior = None;
            return;
        }
        let kept: Vec<Sample<D>> = samples.iter().filter(|s| self.keep(s)).copied().collect();
        let nodes = merge_samples(&kept, self.params.sigma_n * self.params.sigma_n, true, &self.normals);
        let mut observed = Vec::with_capacity(nodes.len());
        for n in &nodes {
            if self.on_site(n) {
                observed.push((n.site.unwrap_or_default(), n.noise));
            } else if self.near_target(n) {
                self.posterior = None;
                return;
            }
        }
        if let Some(cov) = &mut self.posterior {
            if !cov.observe(&observed, &self.classes) {
                self.posterior = None;
            }
        }
    }

    /// Whether candidates are scored through the posterior covariance, and
    /// its entries.
    #[cfg(test)]
    fn posterior_entries(&self) -> Option<(usize, usize)> {
        self.posterior.as_ref().map(SiteCovariance::len)
    }

    fn keep(&self, s: &Sample<D>) -> bool {
        self.target_buckets.coords(&s.x).is_some()
    }

    fn prior_set(&self) -> NodeSet<'_, D> {
        NodeSet {
            nodes: &self.nodes,
            head: &self.site_head,
            next: &self.site_next,
            free: &self.free_buckets,
            free_ids: &self.free_nodes,
            classes: self.site_classes,
        }
    }
}

/// A borrowed set of nodes with its neighbour-search index.
struct NodeSet<'a, const D: usize> {
    nodes: &'a [Node<D>],
    /// Target index -> first node on it (chained through `next`), of a
    /// power-of-two length (the padding `NO_NODE`).
    head: &'a [u32],
    next: &'a [u32],
    /// Buckets over the nodes on no target point, holding indices into `free_ids`.
    free: &'a Buckets<D>,
    free_ids: &'a [u32],
    /// The classes of the points that hold a node (a mask).
    classes: u8,
}

impl<const D: usize> CoverageModel<D> for LocalCoverage<D> {
    fn prior_mean(&self) -> &[f64] {
        &self.mu
    }

    fn gain_over(&self, candidate: &[Sample<D>], weights: Option<&[f64]>) -> f64 {
        self.gain_by(candidate, if D == 2 { DIRECT_BUDGET_2D } else { 0.0 }, weights, true).0
    }

    fn capture(&mut self, samples: &[Sample<D>]) -> Result<(), CoreError> {
        self.samples.extend_from_slice(samples);
        self.jitter = 0.0;
        let kept: Vec<Sample<D>> = self.samples.iter().filter(|s| self.keep(s)).copied().collect();
        let old: Vec<(Node<D>, f64)> = self.nodes.iter().copied().zip(self.alpha.iter().copied()).collect();
        self.nodes =
            merge_samples(&kept, self.params.sigma_n * self.params.sigma_n, self.sites.is_some(), &self.normals);
        // Warm start from the previous weights where a node is unchanged.
        self.alpha = vec![0.0; self.nodes.len()];
        let mut j = 0;
        for (i, n) in self.nodes.iter().enumerate() {
            while j < old.len() && point_order(&old[j].0.x, old[j].0.y, &n.x, n.y).is_lt() {
                j += 1;
            }
            if j < old.len() && old[j].0.x == n.x && old[j].0.y == n.y {
                self.alpha[i] = old[j].1;
            }
        }
        let mut head = vec![NO_NODE; self.targets.len().next_power_of_two()];
        let mut next = Vec::new();
        let (free, free_ids, classes) = self.index(&self.nodes, &mut head, &mut next);
        self.site_classes = classes;
        self.site_head = head;
        self.site_next = next;
        self.free_buckets = free;
        self.free_nodes = free_ids;
        let system = self.system(&self.prior_set());
        let y: Vec<f64> = self.nodes.iter().map(|n| n.y).collect();
        let start = self.alpha.clone();
        let mut jitter = 0.0;
        let mut sliced = Sliced::default();
        sliced.fill(&system);
        while !conjugate_gradient(&sliced, &y, &mut self.alpha, CG_TOLERANCE_CAPTURE, CG_MAX_ITER) {
            // The truncated kernel is not exactly positive definite (it
            // drops values below `cutoff`), and once a point has been seen
            // by many rays its merged noise `sigma_n^2 / n` is too small to
            // make up for it: conjugate gradients then broke down
            // (`p^T A p <= 0`, residual 0.1 to 16) and a robot's belief fell
            // after each photo of a face it had photographed before, so it
            // photographed it again and again. Add noise to the diagonal
            // until the system is positive definite instead.
            jitter = if jitter == 0.0 { 0.25 * self.params.sigma_n * self.params.sigma_n } else { 2.0 * jitter };
            self.alpha.clone_from(&start);
            self.jitter = jitter;
            sliced.fill(&system_with(&system, jitter));
        }
        let mut mu_raw = vec![0.0; self.targets.len()];
        for (n, a) in self.nodes.iter().zip(&self.alpha) {
            self.for_each_target(n, |t, k| mu_raw[t] += k * a);
        }
        self.mu = mu_raw.iter().map(|&m| clamp01(m)).collect();
        self.mu_raw = mu_raw;
        self.observe_posterior(samples);
        Ok(())
    }

    fn samples(&self) -> &[Sample<D>] {
        &self.samples
    }

    fn params(&self) -> GpParams {
        self.params
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// The paper-3d target: two 10 x 10 m faces 1 m apart, a 0.5 m lattice.
    fn faces() -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
        let (mut points, mut normals) = (Vec::new(), Vec::new());
        for (y, ny) in [(0.0, -1.0), (1.0, 1.0)] {
            for i in 0..21 {
                for k in 0..21 {
                    points.push(Vector3::new(0.5 * i as f64, y, 0.5 * k as f64));
                    normals.push(Vector3::new(0.0, ny, 0.0));
                }
            }
        }
        (points, normals)
    }

    #[test]
    fn a_normal_the_gate_closes_to_itself_is_refused_by_name() {
        // A degenerate (zero) normal: the normal gate would close its point
        // to itself, leaving the point no variance of its own, and every
        // photo holding it would gain 0 (conjugate gradients break down on
        // the missing diagonal). Both beliefs refuse it, naming the point;
        // without a gate it is harmless to them.
        let (points, mut normals) = faces();
        normals[100] = Vector3::zeros();
        let gated = GpParams { sigma_l: 0.5, normal_gate: Some(0.5), ..GpParams::default() };
        for err in [
            LocalCoverage::new(&points, &normals, gated).map(|_| ()),
            crate::gp::ExactCoverage::new(&points, &normals, gated).map(|_| ()),
        ] {
            match err {
                Err(CoreError::Invalid { field, reason }) => {
                    assert_eq!(field, "target.normals[100]");
                    assert!(reason.contains("gp.normal_gate"), "{reason}");
                }
                other => panic!("{other:?}"),
            }
        }
        let free = GpParams { normal_gate: None, ..gated };
        let gp = LocalCoverage::new(&points, &normals, free).unwrap();
        let seen: Vec<Sample<3>> = (300..360).map(|i| Sample { x: points[i], y: 1.0, site: Some(i as u32) }).collect();
        assert!(gp.gain(&seen) > 10.0, "{}", gp.gain(&seen));
    }

    /// After photos of target points, a 3D candidate is scored through the
    /// posterior covariance, photo by photo: it gains what the exact GP
    /// gains, within 0.5 % (0.05 points on small gains), and what the local
    /// system gains. A photo with an obstacle's ray end near the target ends
    /// the table, and the local system goes on (within 1 % of the exact GP).
    #[test]
    fn the_posterior_covariance_gains_what_the_exact_gp_gains() {
        let (points, normals) = faces();
        let params = GpParams { sigma_l: 0.5, ..GpParams::default() };
        let mut gp = LocalCoverage::new(&points, &normals, params).unwrap();
        let mut exact = crate::gp::ExactCoverage::new(&points, &normals, params).unwrap();
        // Points `i, k` of face 0 in a rectangle, seen `times` times.
        let patch = |i: std::ops::Range<usize>, k: std::ops::Range<usize>, times: usize| -> Vec<Sample<3>> {
            let mut out = Vec::new();
            for i in i {
                for k in k.clone() {
                    let t = i * 21 + k;
                    out.extend(std::iter::repeat_n(Sample { x: points[t], y: 1.0, site: Some(t as u32) }, times));
                }
            }
            out
        };
        let miss = |x: f64, z: f64| Sample { x: Vector3::new(x, -6.0, z), y: 0.0, site: None };
        // The same point of face 1, 1 m behind face 0's.
        let back = |s: &Sample<3>| {
            let t = s.site.unwrap_or_default() as usize + 21 * 21;
            Sample { x: points[t], y: 1.0, site: Some(t as u32) }
        };
        let cands: Vec<Vec<Sample<3>>> = vec![
            patch(0..8, 0..8, 1),
            patch(4..14, 2..10, 2),
            patch(10..21, 10..21, 1),
            [patch(12..16, 0..6, 1), vec![miss(3.0, 3.0), miss(3.5, 3.0)]].concat(),
            patch(0..21, 18..21, 1),
            // Both faces: rows read two classes' groups.
            [patch(3..9, 3..9, 1), patch(3..9, 3..9, 1).iter().map(back).collect()].concat(),
        ];
        let check = |gp: &LocalCoverage<3>, exact: &crate::gp::ExactCoverage<3>, rel: f64, label: &str| {
            let local = LocalCoverage { posterior: None, ..gp.clone() };
            for (c, cand) in cands.iter().enumerate() {
                let (g, e, l) = (gp.gain(cand), exact.gain(cand), local.gain(cand));
                let tol = (rel * e).max(0.05);
                assert!((g - e).abs() <= tol, "{label}, candidate {c}: {g} against the exact {e}");
                assert!((g - l).abs() <= 2.0 * tol, "{label}, candidate {c}: {g} against the local system's {l}");
            }
        };
        for (n, photo) in [patch(2..10, 0..9, 3), patch(6..15, 5..14, 1), patch(14..21, 0..21, 2)].iter().enumerate() {
            gp.capture(photo).unwrap();
            exact.capture(photo).unwrap();
            let (used, kept) = gp.posterior_entries().expect("photos of target points keep the table");
            assert!(used < kept, "photo {n}: {used} of {kept} entries read");
            check(&gp, &exact, 0.005, &format!("after {} photos", n + 1));
        }
        // An obstacle's ray end 0.4 m in front of face 0.
        let near = [Sample { x: Vector3::new(5.0, -0.4, 5.0), y: 0.0, site: None }];
        gp.capture(&near).unwrap();
        exact.capture(&near).unwrap();
        assert!(gp.posterior_entries().is_none(), "a ray end near the target ends the table");
        check(&gp, &exact, 0.01, "after an obstacle's ray end");
    }

    /// A row gathered from the groups of its system's classes only holds
    /// every pair of nodes within the cutoff, with the kernel's value (and
    /// the noise on the diagonal), on one face or two.
    #[test]
    fn a_row_read_by_its_classes_holds_every_neighbour_within_the_cutoff() {
        let (points, normals) = faces();
        let params = GpParams { sigma_l: 0.5, ..GpParams::default() };
        let gp = LocalCoverage::new(&points, &normals, params).unwrap();
        let sample = |t: usize| Sample { x: points[t], y: 1.0, site: Some(t as u32) };
        let front: Vec<Sample<3>> = (0..441).filter(|t| t % 3 == 0).map(sample).collect();
        let both: Vec<Sample<3>> = [front.clone(), (441..882).filter(|t| t % 5 == 0).map(sample).collect()].concat();
        for (label, cand) in [("one face", front), ("two faces", both)] {
            let nodes = gp.merge_candidate(&cand, &mut Vec::new());
            let mut head = vec![NO_NODE; points.len().next_power_of_two()];
            let mut next = Vec::new();
            let (free, free_ids, classes) = gp.index(&nodes, &mut head, &mut next);
            let set = NodeSet { nodes: &nodes, head: &head, next: &next, free: &free, free_ids: &free_ids, classes };
            let m = gp.system(&set);
            for (i, a) in nodes.iter().enumerate() {
                let mut got: Vec<(u32, f64)> = (m.starts[i]..m.starts[i + 1]).map(|e| (m.cols[e], m.vals[e])).collect();
                got.sort_by_key(|e| e.0);
                let want: Vec<(u32, f64)> = nodes
                    .iter()
                    .enumerate()
                    .filter_map(|(j, b)| {
                        let k = gp.k_trunc(&a.x, &b.x)?;
                        Some((j as u32, if i == j { k + a.noise } else { k }))
                    })
                    .collect();
                assert_eq!(got, want, "{label}, row {i}");
            }
        }
    }

    #[test]
    fn the_sliced_product_sums_each_row_as_its_csr_row_bit_for_bit() {
        // Rows of 0 to 41 entries (columns in any order), orders that are
        // and are not a multiple of a slice.
        let mut rng = crate::rng::Rng::new(7);
        // One layout for every order: the small and the large columns
        // replace each other.
        let mut sliced = Sliced::default();
        for n in [1usize, 3, 300, 4, 5, 17, 64, 150, 256, 257, 300, 64] {
            let mut a = SparseSym { starts: vec![0], ..SparseSym::default() };
            for i in 0..n {
                let len = (rng.next_u64() % 42) as usize;
                for _ in 0..len {
                    a.cols.push((rng.next_u64() % n as u64) as u32);
                    a.vals.push(2.0 * rng.next_f64() - 1.0);
                }
                if i % 7 == 3 {
                    a.cols.truncate(a.starts[i]);
                    a.vals.truncate(a.starts[i]);
                }
                a.starts.push(a.cols.len());
            }
            sliced.fill(&a);
            let mut x: Vec<f64> = (0..sliced.x_len()).map(|_| 4.0 * rng.next_f64() - 2.0).collect();
            x[n..].iter_mut().for_each(|v| *v = f64::NAN);
            // Twice: the second fill reuses (and must rewrite) the first's memory.
            for _ in 0..2 {
                sliced.fill(&a);
                let mut y = vec![f64::NAN; n];
                sliced.mul(&x, &mut y);
                for i in 0..n {
                    let mut acc = [0.0f64; 4];
                    for (k, kk) in (a.starts[i]..a.starts[i + 1]).enumerate() {
                        acc[k % 4] += a.vals[kk] * x[a.cols[kk] as usize];
                    }
                    let want = (acc[0] + acc[1]) + (acc[2] + acc[3]);
                    assert_eq!(y[i].to_bits(), want.to_bits(), "order {n}, row {i}: {} against {want}", y[i]);
                }
            }
        }
    }

    #[test]
    fn sparse_buckets_answer_every_query_as_the_dense_ones_in_the_same_order() {
        let mut rng = crate::rng::Rng::new(7);
        let lo = Vector3::new(-1.0, -2.0, 0.0);
        let hi = Vector3::new(30.0, 12.0, 9.0);
        let mut dense = Buckets::empty(lo, hi, 1.5);
        let mut sparse = dense.same_geometry();
        let mut points: Vec<Vector3<f64>> =
            (0..300).map(|_| Vector3::from_fn(|a, _| lo[a] - 0.5 + rng.next_f64() * (hi[a] - lo[a] + 1.0))).collect();
        // Repeated points share a cell: their order within it must hold.
        points.extend_from_within(0..40);
        dense.fill(points.iter().copied());
        sparse.fill_sparse(points.iter().copied());
        assert!(sparse.starts.is_empty() && sparse.entries.len() == dense.entries.len());
        assert!(dense.entries.len() < points.len(), "some points lie outside the grid");
        for q in 0..2000 {
            let x = if q % 2 == 0 {
                points[q % points.len()]
            } else {
                Vector3::from_fn(|a, _| lo[a] - 3.0 + rng.next_f64() * (hi[a] - lo[a] + 6.0))
            };
            let (mut a, mut b) = (Vec::new(), Vec::new());
            dense.for_each_near(&x, |i, p| a.push((i, *p)));
            sparse.for_each_near(&x, |i, p| b.push((i, *p)));
            assert!(a.iter().all(|(i, p)| *p == points[*i]), "query {x:?}: a point not its index's");
            assert_eq!(a, b, "query {x:?}");
        }
    }

    #[test]
    fn photographing_a_face_again_never_lowers_its_belief() {
        let (points, normals) = faces();
        let params = GpParams { sigma_l: 0.5, ..GpParams::default() };
        let mut gp = LocalCoverage::new(&points, &normals, params).unwrap();
        // A photo of a face: a dense ray pattern hits each of its points
        // about 5 times; a few rays pass its edge.
        let photo = |face: usize| -> Vec<Sample<3>> {
            let mut s: Vec<Sample<3>> = (0..441)
                .flat_map(|i| {
                    std::iter::repeat_n(
                        Sample { x: points[441 * face + i], y: 1.0, site: Some((441 * face + i) as u32) },
                        5,
                    )
                })
                .collect();
            let y = if face == 0 { -0.6 } else { 1.6 };
            s.extend((0..11).map(|k| Sample { x: Vector3::new(-0.6, y, k as f64), y: 0.0, site: None }));
            s
        };
        gp.capture(&photo(1)).unwrap();
        let mut last = 0.0;
        let mut jittered = false;
        for n in 1..=8 {
            gp.capture(&photo(0)).unwrap();
            let covered = gp.prior_mean().iter().filter(|&&m| m >= 0.5).count();
            let mean: f64 = gp.prior_mean().iter().sum::<f64>() / points.len() as f64;
            jittered |= gp.jitter() > 0.0;
            assert!(covered == points.len(), "photo {n}: {covered} of {} covered", points.len());
            // The jittered solve is a little less certain: within 0.5 %.
            assert!(mean >= last - 0.005, "photo {n}: mean belief fell from {last} to {mean}");
            last = mean;
        }
        assert!(last > 0.95, "{last}");
        // The case this guards: without the jitter the solve broke down.
        assert!(jittered, "the system stayed positive definite: the test no longer covers the breakdown");
    }

    /// A 2D target's outline: a 12 x 6 m rectangle at 0.5 m, normals out.
    fn outline() -> (Vec<Vector<2>>, Vec<Vector<2>>) {
        let (mut points, mut normals) = (Vec::new(), Vec::new());
        for i in 0..24 {
            let t = 0.5 * i as f64 + 0.25;
            points.extend([Vector::<2>::new(t, 0.0), Vector::<2>::new(t, 6.0)]);
            normals.extend([Vector::<2>::new(0.0, -1.0), Vector::<2>::new(0.0, 1.0)]);
        }
        for i in 0..12 {
            let t = 0.5 * i as f64 + 0.25;
            points.extend([Vector::<2>::new(0.0, t), Vector::<2>::new(12.0, t)]);
            normals.extend([Vector::<2>::new(-1.0, 0.0), Vector::<2>::new(1.0, 0.0)]);
        }
        (points, normals)
    }

    /// Candidates of a few target points each (several rays per point) and
    /// samples on no target point, along the target's sides.
    fn candidates<const D: usize>(points: &[Vector<D>], free: impl Fn(usize) -> Vector<D>) -> Vec<Vec<Sample<D>>> {
        (0..points.len())
            .step_by(7)
            .map(|start| {
                let mut c: Vec<Sample<D>> = (start..points.len().min(start + 40))
                    .flat_map(|i| std::iter::repeat_n(Sample { x: points[i], y: 1.0, site: Some(i as u32) }, 1 + i % 3))
                    .collect();
                c.extend((0..5).map(|k| Sample { x: free(start + k), y: 0.0, site: None }));
                c
            })
            .collect()
    }

    /// Solving only the nodes connected to the target gives the gain of
    /// the whole system: to rounding when factored, within the iteration's
    /// tolerance by conjugate gradients; before and after a photo. A node
    /// far from every target point but linked to one near it still counts.
    #[test]
    fn the_connected_system_gains_what_the_whole_system_gains() {
        let params = GpParams { sigma_l: 0.6, ..GpParams::default() };
        let (points, normals) = outline();
        let mut gp = LocalCoverage::new(&points, &normals, params).unwrap();
        let free = |x: f64, y: f64| Sample { x: Vector::<2>::new(x, y), y: 0.0, site: None };
        // Hits on the bottom side's left half; a chain of free samples
        // from just inside the side where the hits end (its partly covered
        // points) towards the rectangle's middle, only its first link within
        // the cutoff (2.2 m) of a target point; a cluster apart from the
        // chain and the target.
        let hits: Vec<Sample<2>> =
            (0..10).map(|i| Sample { x: points[2 * i], y: 1.0, site: Some(2 * i as u32) }).collect();
        let chain = [free(5.5, 1.2), free(5.5, 2.7), free(7.0, 3.0)];
        let cluster = [free(9.6, 3.0), free(9.9, 3.1), free(10.2, 2.9)];
        let with = |parts: &[&[Sample<2>]]| -> Vec<Sample<2>> { parts.concat() };
        for photo in [false, true] {
            if photo {
                gp.capture(&with(&[&hits[..4], &[free(1.0, 2.5), free(2.0, 3.0)]])).unwrap();
            }
            let c = with(&[&hits, &chain, &cluster]);
            for budget in [DIRECT_BUDGET_2D, 0.0] {
                let (g, _) = gp.gain_by(&c, budget, None, true);
                let (g_whole, _) = gp.gain_by(&c, budget, None, false);
                let tol = if budget > 0.0 { 1e-9 } else { 1e-3 } * g_whole.max(1.0);
                assert!((g - g_whole).abs() <= tol, "photo {photo}, budget {budget}: {g} against {g_whole}");
            }
            // The chain's far links change the gain: a solve that left out
            // every node far from the target would be caught above.
            let (g, _) = gp.gain_by(&c, DIRECT_BUDGET_2D, None, true);
            let (g_short, _) = gp.gain_by(&with(&[&hits, &chain[..1], &cluster]), DIRECT_BUDGET_2D, None, true);
            assert!((g - g_short).abs() > 1e-6, "photo {photo}: the far links changed nothing ({g}, {g_short})");
        }
    }

    /// The direct solve gives the gain conjugate gradients give, within
    /// their tolerance's reach, in 2D and 3D, before and after a photo; and
    /// in 2D it is the path the shipped budget takes (3D keeps conjugate
    /// gradients).
    #[test]
    fn a_directly_factored_candidate_gains_what_conjugate_gradients_give() {
        // 3D systems are solved directly only when asked to.
        fn check<const D: usize>(gp: &LocalCoverage<D>, cands: &[Vec<Sample<D>>], label: &str) {
            let budget = if D == 2 { DIRECT_BUDGET_2D } else { 1e6 };
            let mut direct = 0;
            for c in cands {
                let (g_direct, used) = gp.gain_by(c, budget, None, true);
                let (g_cg, cg_used) = gp.gain_by(c, 0.0, None, true);
                assert!(!cg_used);
                direct += usize::from(used);
                assert!(
                    (g_direct - g_cg).abs() <= 1e-3 * g_cg.max(1.0),
                    "{label}: direct gain {g_direct}, conjugate gradients {g_cg}"
                );
            }
            assert!(direct * 10 >= cands.len() * 9, "{label}: {direct} of {} solved directly", cands.len());
        }
        let params = GpParams { sigma_l: 0.6, ..GpParams::default() };
        let (points, normals) = outline();
        let mut gp = LocalCoverage::new(&points, &normals, params).unwrap();
        let cands = candidates(&points, |k| Vector::<2>::new(-1.0 - 0.3 * (k % 5) as f64, 0.7 * (k % 9) as f64));
        check(&gp, &cands, "2d, nothing captured");
        gp.capture(&cands[1]).unwrap();
        gp.capture(&cands[4]).unwrap();
        check(&gp, &cands, "2d, two photos");
        let (points, normals) = faces();
        let mut gp = LocalCoverage::new(&points, &normals, GpParams { sigma_l: 0.5, ..params }).unwrap();
        let cands = candidates(&points, |k| Vector3::new(-0.6, -0.6, 0.9 * (k % 11) as f64));
        check(&gp, &cands, "3d, nothing captured");
        gp.capture(&cands[3]).unwrap();
        check(&gp, &cands, "3d, one photo");
    }
}
