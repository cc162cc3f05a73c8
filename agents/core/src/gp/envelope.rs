//! A direct solve of a candidate's local GP system: reverse Cuthill-McKee
//! ordering, then a Cholesky factorisation in envelope (skyline) form.
//!
//! The local system of [`super::LocalCoverage`] is sparse, symmetric and,
//! in 2D, nearly banded: its nodes lie along one or two building sides.
//! Ordered by reverse Cuthill-McKee, each row's envelope (from its first
//! non-zero to the diagonal) is a few dozen entries, and the factorisation
//! costs about half the sum of their squares: less than the 20 to 40
//! conjugate-gradient iterations it replaces, each a product with every
//! non-zero. On a 3D surface patch the envelope is wider; the caller
//! compares the two costs first ([`Envelope::flops`]).
//!
//! The solution is exact to rounding (the iterative solve stops at a
//! relative residual of 1e-4). A system that is not positive definite (the
//! truncated kernel need not be) gives `None`, and the caller falls back
//! to conjugate gradients.

/// A symmetric matrix, given as CSR rows holding both triangles, ordered
/// and laid out for a Cholesky factorisation `A = L L^T` in staircase form:
/// row `p` of `L` is non-zero from `first[p]` (non-decreasing in `p`) to
/// the diagonal, so column `j` is from the diagonal to `last[j]`, and `L`
/// is stored by columns. The factorisation then adds, into each column,
/// multiples of whole earlier columns: independent operations the
/// processor overlaps, where the dot products of a row-wise factorisation
/// wait on each other.
pub(super) struct Envelope {
    /// Position -> original row.
    order: Vec<u32>,
    /// Original row -> position.
    pos: Vec<u32>,
    /// Per position, the first column of its row of `L`.
    first: Vec<u32>,
    /// Per column, the last row of its entries.
    last: Vec<u32>,
    /// Per column, the offset of its entries in `vals` (one more at the end).
    starts: Vec<usize>,
    /// The columns of `L`, each from its diagonal down.
    vals: Vec<f64>,
    /// `1 / L[j][j]`.
    inv_diag: Vec<f64>,
}

/// Reverse Cuthill-McKee: breadth first from a node of least degree (of
/// each connected part, taken in index order), neighbours by increasing
/// degree, the whole order reversed. Deterministic.
fn reverse_cuthill_mckee(starts: &[usize], cols: &[u32]) -> Vec<u32> {
    let n = starts.len() - 1;
    let degree = |i: usize| starts[i + 1] - starts[i];
    let mut order: Vec<u32> = Vec::with_capacity(n);
    let mut seen = vec![false; n];
    let mut neighbours: Vec<u32> = Vec::new();
    while order.len() < n {
        // The first node of least degree not yet ordered.
        let root = (0..n).filter(|&i| !seen[i]).min_by_key(|&i| degree(i)).unwrap_or(0) as u32;
        seen[root as usize] = true;
        let mut head = order.len();
        order.push(root);
        while head < order.len() {
            let i = order[head] as usize;
            head += 1;
            neighbours.clear();
            neighbours.extend(cols[starts[i]..starts[i + 1]].iter().copied().filter(|&j| !seen[j as usize]));
            neighbours.sort_unstable_by_key(|&j| (degree(j as usize), j));
            for &j in &neighbours {
                if !seen[j as usize] {
                    seen[j as usize] = true;
                    order.push(j);
                }
            }
        }
    }
    order.reverse();
    order
}

impl Envelope {
    /// Orders the rows and finds the staircase holding `L` (no values yet).
    pub(super) fn new(starts: &[usize], cols: &[u32]) -> Self {
        let n = starts.len() - 1;
        let order = reverse_cuthill_mckee(starts, cols);
        let mut pos = vec![0u32; n];
        for (p, &i) in order.iter().enumerate() {
            pos[i as usize] = p as u32;
        }
        // Each row's first non-zero, then the least of those at or after
        // it: a staircase holding the row envelopes, which the
        // factorisation fills no further.
        let mut first: Vec<u32> = order
            .iter()
            .enumerate()
            .map(|(p, &i)| {
                let i = i as usize;
                cols[starts[i]..starts[i + 1]].iter().map(|&j| pos[j as usize]).fold(p as u32, u32::min)
            })
            .collect();
        for p in (1..n).rev() {
            first[p - 1] = first[p - 1].min(first[p]);
        }
        let mut last = vec![0u32; n];
        let mut p = 0;
        for (j, l) in last.iter_mut().enumerate() {
            while p + 1 < n && first[p + 1] as usize <= j {
                p += 1;
            }
            *l = p.max(j) as u32;
        }
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0);
        for (j, &l) in last.iter().enumerate() {
            offsets.push(offsets[j] + (l as usize - j + 1));
        }
        Envelope { order, pos, first, last, starts: offsets, vals: Vec::new(), inv_diag: Vec::new() }
    }

    /// Multiply-adds the factorisation takes.
    pub(super) fn flops(&self) -> usize {
        let mut f = 0;
        for j in 0..self.first.len() {
            for k in self.first[j] as usize..j {
                f += self.last[k] as usize - j + 1;
            }
        }
        f
    }

    /// Factorises `A = L L^T` in place (values from the CSR rows given to
    /// [`Self::new`]); `None` if `A` is not positive definite.
    pub(super) fn factor(&mut self, starts: &[usize], cols: &[u32], vals: &[f64]) -> Option<()> {
        let n = self.order.len();
        self.vals.clear();
        self.vals.resize(self.starts[n], 0.0);
        // The lower triangle of A, by columns: entry (row p, column q <= p).
        for (p, &i) in self.order.iter().enumerate() {
            let i = i as usize;
            for k in starts[i]..starts[i + 1] {
                let q = self.pos[cols[k] as usize] as usize;
                if q <= p {
                    self.vals[self.starts[q] + p - q] += vals[k];
                }
            }
        }
        self.inv_diag.clear();
        self.inv_diag.resize(n, 0.0);
        for j in 0..n {
            let (done, rest) = self.vals.split_at_mut(self.starts[j]);
            let col = &mut rest[..self.starts[j + 1] - self.starts[j]];
            // Column j less every earlier column k with L[j][k] != 0, from
            // row j to the end of column k (no further than column j's).
            for k in self.first[j] as usize..j {
                let ck = &done[self.starts[k] + (j - k)..self.starts[k + 1]];
                let ljk = ck[0];
                for (c, l) in col.iter_mut().zip(ck) {
                    *c -= ljk * l;
                }
            }
            let d = col[0];
            if d.is_nan() || d <= 0.0 {
                return None;
            }
            let l = d.sqrt();
            let inv = 1.0 / l;
            col[0] = l;
            col[1..].iter_mut().for_each(|c| *c *= inv);
            self.inv_diag[j] = inv;
        }
        Some(())
    }

    /// Solves `A x = b` with the factor.
    pub(super) fn solve(&self, b: &[f64], x: &mut [f64]) {
        let n = self.order.len();
        // L y = P b, by columns.
        let mut y: Vec<f64> = self.order.iter().map(|&i| b[i as usize]).collect();
        for j in 0..n {
            let col = &self.vals[self.starts[j]..self.starts[j + 1]];
            let yj = y[j] * self.inv_diag[j];
            y[j] = yj;
            for (t, l) in y[j + 1..=self.last[j] as usize].iter_mut().zip(&col[1..]) {
                *t -= l * yj;
            }
        }
        // L^T z = y: column j of L is row j of L^T.
        for j in (0..n).rev() {
            let col = &self.vals[self.starts[j]..self.starts[j + 1]];
            let s = dot(&col[1..], &y[j + 1..=self.last[j] as usize]);
            y[j] = (y[j] - s) * self.inv_diag[j];
        }
        for (p, &i) in self.order.iter().enumerate() {
            x[i as usize] = y[p];
        }
    }
}

/// `a . b`, four running sums.
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let (a4, b4) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ar, br) = (a4.remainder(), b4.remainder());
    for (x, y) in a4.zip(b4) {
        for l in 0..4 {
            acc[l] += x[l] * y[l];
        }
    }
    for (l, (x, y)) in ar.iter().zip(br).enumerate() {
        acc[l] += x * y;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random sparse symmetric positive definite matrix (diagonally
    /// dominant), CSR with both triangles, columns in random order.
    fn random_spd(n: usize, seed: u64) -> (Vec<usize>, Vec<u32>, Vec<f64>) {
        let mut rng = crate::rng::Rng::new(seed);
        let mut rows: Vec<Vec<(u32, f64)>> = vec![Vec::new(); n];
        for i in 0..n {
            for _ in 0..3 {
                let j = (i + 1 + (rng.next_f64() * 12.0) as usize) % n;
                if j != i && !rows[i].iter().any(|&(c, _)| c as usize == j) {
                    let v = rng.next_f64() - 0.5;
                    rows[i].push((j as u32, v));
                    rows[j].push((i as u32, v));
                }
            }
        }
        let (mut starts, mut cols, mut vals) = (vec![0], Vec::new(), Vec::new());
        for (i, row) in rows.iter_mut().enumerate() {
            let off: f64 = row.iter().map(|&(_, v)| v.abs()).sum();
            row.push((i as u32, off + 0.1 + rng.next_f64()));
            row.sort_by_key(|&(c, _)| (u64::from(c) * 2_654_435_761) % 97);
            for &(c, v) in row.iter() {
                cols.push(c);
                vals.push(v);
            }
            starts.push(cols.len());
        }
        (starts, cols, vals)
    }

    #[test]
    fn the_envelope_solve_satisfies_the_system() {
        for seed in 1..20 {
            let n = 5 + seed as usize * 13;
            let (starts, cols, vals) = random_spd(n, seed);
            let b: Vec<f64> = (0..n).map(|i| ((i * 7919) % 13) as f64 - 6.0).collect();
            let mut env = Envelope::new(&starts, &cols);
            env.factor(&starts, &cols, &vals).expect("positive definite");
            let mut x = vec![0.0; n];
            env.solve(&b, &mut x);
            for i in 0..n {
                let ax: f64 = (starts[i]..starts[i + 1]).map(|k| vals[k] * x[cols[k] as usize]).sum();
                assert!((ax - b[i]).abs() < 1e-10 * (1.0 + b[i].abs()), "seed {seed} row {i}: {ax} vs {}", b[i]);
            }
        }
    }

    #[test]
    fn a_matrix_that_is_not_positive_definite_is_refused() {
        // [[1, 2], [2, 1]]: eigenvalues 3 and -1.
        let (starts, cols, vals) = (vec![0, 2, 4], vec![0, 1, 0, 1], vec![1.0, 2.0, 2.0, 1.0]);
        let mut env = Envelope::new(&starts, &cols);
        assert!(env.factor(&starts, &cols, &vals).is_none());
    }

    #[test]
    fn reverse_cuthill_mckee_orders_a_shuffled_path_into_a_band() {
        // A path 0-1-...-n-1 under a shuffle: its envelope must be one wide.
        let n = 40;
        let perm: Vec<usize> = (0..n).map(|i| (i * 17) % n).collect();
        let mut rows: Vec<Vec<u32>> = vec![Vec::new(); n];
        for i in 0..n {
            rows[perm[i]].push(perm[i] as u32);
            if i + 1 < n {
                rows[perm[i]].push(perm[i + 1] as u32);
                rows[perm[i + 1]].push(perm[i] as u32);
            }
        }
        let mut starts = vec![0];
        let cols: Vec<u32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
        for r in &rows {
            starts.push(starts.last().unwrap() + r.len());
        }
        let env = Envelope::new(&starts, &cols);
        assert!(env.first.iter().enumerate().all(|(p, &f)| p - f as usize <= 1), "{:?}", env.first);
        assert_eq!(env.starts[n], 2 * n - 1);
    }
}
