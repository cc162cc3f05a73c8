//! A direct solver for a candidate's local GP system: an envelope
//! (profile) Cholesky factorization after a reverse Cuthill-McKee ordering
//! (George & Liu, *Computer Solution of Large Sparse Positive Definite
//! Systems*, 1981, ch. 4).
//!
//! A 2D target is a set of outlines, so the target points near a candidate
//! lie along curves and the kernel matrix over them is, once ordered along
//! the curve, a band a few entries wide: factoring it costs a few thousand
//! multiply-adds, where conjugate gradients took about 40 products with the
//! whole matrix (district missions: about 80 unknowns, 900 non-zeros, 41
//! iterations). On a 3D surface the band is a lattice row wide and the
//! factorization can cost more than the iterations; the caller gives a
//! budget and this solver declines beyond it.

use super::dot;

/// The order that numbers the unknowns along the matrix's graph (reverse
/// Cuthill-McKee, from a pseudo-peripheral node of each connected part):
/// `order[new] = old`.
fn reverse_cuthill_mckee(starts: &[usize], cols: &[u32], ws: &mut Workspace) {
    let n = starts.len() - 1;
    let degree = |i: usize| starts[i + 1] - starts[i];
    let Workspace { order, placed, level, queue, next, .. } = ws;
    order.clear();
    placed.clear();
    placed.resize(n, false);
    // Breadth-first levels from a root, for the pseudo-peripheral search:
    // `level[i]` is valid for the nodes of the current part only.
    level.clear();
    level.resize(n, u32::MAX);
    let (placed, level) = (&mut placed[..], &mut level[..]);
    let bfs = |root: usize, level: &mut [u32], queue: &mut Vec<u32>| -> usize {
        queue.clear();
        queue.push(root as u32);
        level[root] = 0;
        let mut head = 0;
        while head < queue.len() {
            let i = queue[head] as usize;
            head += 1;
            for &c in &cols[starts[i]..starts[i + 1]] {
                if level[c as usize] == u32::MAX {
                    level[c as usize] = level[i] + 1;
                    queue.push(c);
                }
            }
        }
        // The last level's node of least degree.
        let last = level[*queue.last().unwrap_or(&(root as u32)) as usize];
        let far = queue
            .iter()
            .rev()
            .take_while(|&&q| level[q as usize] == last)
            .min_by_key(|&&q| (degree(q as usize), q))
            .copied()
            .unwrap_or(root as u32);
        far as usize
    };
    for seed in 0..n {
        if placed[seed] {
            continue;
        }
        // Two sweeps find a node at the far end of the part.
        let far = bfs(seed, level, queue);
        let depth = level[far];
        queue.iter().for_each(|&q| level[q as usize] = u32::MAX);
        let mut root = bfs(far, level, queue);
        if level[root] <= depth {
            root = far;
        }
        queue.iter().for_each(|&q| level[q as usize] = u32::MAX);
        // Cuthill-McKee from the root: each node's unplaced neighbours, by
        // increasing degree.
        let first = order.len();
        order.push(root as u32);
        placed[root] = true;
        let mut head = first;
        while head < order.len() {
            let i = order[head] as usize;
            head += 1;
            next.clear();
            next.extend(cols[starts[i]..starts[i + 1]].iter().copied().filter(|&c| !placed[c as usize]));
            next.sort_unstable_by_key(|&c| (degree(c as usize), c));
            for &c in next.iter() {
                if !placed[c as usize] {
                    placed[c as usize] = true;
                    order.push(c);
                }
            }
        }
    }
    order.reverse();
}

/// The working memory of [`solve_in`], kept between solves so that a
/// candidate's solve allocates nothing once the buffers have grown.
#[derive(Debug, Default)]
pub(super) struct Workspace {
    /// `order[new] = old`.
    order: Vec<u32>,
    placed: Vec<bool>,
    level: Vec<u32>,
    queue: Vec<u32>,
    next: Vec<u32>,
    /// `place[old] = new`.
    place: Vec<u32>,
    first: Vec<usize>,
    offset: Vec<usize>,
    l: Vec<f64>,
    y: Vec<f64>,
}

/// Solves `A x = b` for the symmetric matrix `A` in CSR form (both
/// triangles stored; the lower one is read) by an envelope Cholesky
/// factorization. Returns `None` when the factorization would cost more
/// than `budget` multiply-adds or `A` is not positive definite (a pivot at
/// or below `1e-12` of its diagonal entry).
#[cfg(test)]
fn solve(starts: &[usize], cols: &[u32], vals: &[f64], b: &[f64], budget: f64) -> Option<Vec<f64>> {
    let mut x = Vec::new();
    solve_in(&mut Workspace::default(), starts, cols, vals, b, budget, &mut x).then_some(x)
}

/// [`solve`], in `ws`'s memory, into `x`; `false` (`x` unspecified) where
/// [`solve`] returns `None`.
pub(super) fn solve_in(
    ws: &mut Workspace,
    starts: &[usize],
    cols: &[u32],
    vals: &[f64],
    b: &[f64],
    budget: f64,
    x: &mut Vec<f64>,
) -> bool {
    let n = b.len();
    x.clear();
    if n == 0 {
        return true;
    }
    reverse_cuthill_mckee(starts, cols, ws);
    let Workspace { order, place, first, offset, l, y, .. } = ws;
    let order = &order[..];
    place.clear();
    place.resize(n, 0);
    let place = &mut place[..];
    for (new, &old) in order.iter().enumerate() {
        place[old as usize] = new as u32;
    }
    // Row `i`'s envelope starts at its first non-zero column.
    first.clear();
    first.resize(n, 0);
    offset.clear();
    offset.resize(n + 1, 0);
    let (first, offset) = (&mut first[..], &mut offset[..]);
    let mut cost = 0.0;
    for (i, &old) in order.iter().enumerate() {
        let row = &cols[starts[old as usize]..starts[old as usize + 1]];
        first[i] = row.iter().map(|&c| place[c as usize] as usize).min().unwrap_or(i).min(i);
        let w = i - first[i];
        cost += (w * w) as f64 * 0.5;
        offset[i + 1] = offset[i] + w + 1;
    }
    if cost > budget {
        return false;
    }
    // `l[offset[i] + (j - first[i])]` holds row `i`, column `j <= i`.
    l.clear();
    l.resize(offset[n], 0.0);
    let l = &mut l[..];
    for (i, &old) in order.iter().enumerate() {
        let (s, e) = (starts[old as usize], starts[old as usize + 1]);
        for (&c, &v) in cols[s..e].iter().zip(&vals[s..e]) {
            let j = place[c as usize] as usize;
            if j <= i {
                l[offset[i] + j - first[i]] += v;
            }
        }
    }
    for i in 0..n {
        let fi = first[i];
        for j in fi..i {
            let fj = first[j];
            let k0 = fi.max(fj);
            let (row_i, row_j) = (offset[i] - fi, offset[j] - fj);
            let s = l[row_i + j] - dot(&l[row_i + k0..row_i + j], &l[row_j + k0..row_j + j]);
            // `l[row_j + j]` is row `j`'s diagonal, already its square root.
            l[row_i + j] = s / l[row_j + j];
        }
        let row_i = offset[i] - fi;
        let diag = l[row_i + i];
        let d = diag - dot(&l[row_i + fi..row_i + i], &l[row_i + fi..row_i + i]);
        if d.is_nan() || d <= 1e-12 * diag.abs() || d.is_infinite() {
            return false;
        }
        l[row_i + i] = d.sqrt();
    }
    // L y = b (in the new order), then L^T z = y.
    y.clear();
    y.extend(order.iter().map(|&old| b[old as usize]));
    let y = &mut y[..];
    for i in 0..n {
        let row_i = offset[i] - first[i];
        let s = y[i] - dot(&l[row_i + first[i]..row_i + i], &y[first[i]..i]);
        y[i] = s / l[row_i + i];
    }
    for i in (0..n).rev() {
        let row_i = offset[i] - first[i];
        let zi = y[i] / l[row_i + i];
        y[i] = zi;
        for j in first[i]..i {
            y[j] -= l[row_i + j] * zi;
        }
    }
    x.resize(n, 0.0);
    for (new, &old) in order.iter().enumerate() {
        x[old as usize] = y[new];
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The CSR form of a dense symmetric matrix's non-zeros.
    fn csr(a: &[Vec<f64>]) -> (Vec<usize>, Vec<u32>, Vec<f64>) {
        let (mut starts, mut cols, mut vals) = (vec![0], Vec::new(), Vec::new());
        for row in a {
            for (j, &v) in row.iter().enumerate() {
                if v != 0.0 {
                    cols.push(j as u32);
                    vals.push(v);
                }
            }
            starts.push(cols.len());
        }
        (starts, cols, vals)
    }

    /// A truncated RBF kernel plus noise over points: positive definite for
    /// points spread enough.
    fn kernel_matrix(points: &[[f64; 2]], cutoff: f64) -> Vec<Vec<f64>> {
        points
            .iter()
            .map(|p| {
                points
                    .iter()
                    .map(|q| {
                        let d2 = (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2);
                        let k = (-d2 / 0.5).exp();
                        let noise = if d2 == 0.0 { 0.04 } else { 0.0 };
                        if d2 < cutoff * cutoff {
                            k + noise
                        } else {
                            noise
                        }
                    })
                    .collect()
            })
            .collect()
    }

    /// Outlines of two rectangles and a loose point, in a shuffled order:
    /// the solution is `A x = b`'s to rounding, and the ordering keeps the
    /// envelope near the band's width (a closed loop numbered in the given
    /// order would span the whole matrix).
    #[test]
    fn the_envelope_solve_matches_the_system_and_stays_narrow() {
        let mut points = Vec::new();
        for (x0, y0, w, h) in [(0.0, 0.0, 6.0, 3.0), (10.0, 0.0, 4.0, 4.0)] {
            let steps = |len: f64| (len / 0.5) as usize;
            for i in 0..steps(w) {
                points.push([x0 + 0.5 * i as f64, y0]);
                points.push([x0 + w - 0.5 * i as f64, y0 + h]);
            }
            for i in 0..steps(h) {
                points.push([x0 + w, y0 + 0.5 * i as f64]);
                points.push([x0, y0 + h - 0.5 * i as f64]);
            }
        }
        points.push([30.0, 30.0]);
        // A fixed shuffle.
        let mut state = 12345u64;
        for i in (1..points.len()).rev() {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            points.swap(i, (state >> 33) as usize % (i + 1));
        }
        let a = kernel_matrix(&points, 1.5);
        let (starts, cols, vals) = csr(&a);
        let b: Vec<f64> = (0..points.len()).map(|i| (i as f64 * 0.37).sin()).collect();
        let x = solve(&starts, &cols, &vals, &b, f64::INFINITY).expect("positive definite");
        for (i, row) in a.iter().enumerate() {
            let ax: f64 = row.iter().zip(&x).map(|(a, x)| a * x).sum();
            assert!((ax - b[i]).abs() < 1e-9, "row {i}: {ax} against {}", b[i]);
        }
        // The band: with a 1.5 m cutoff at 0.5 m spacing a point has 3
        // neighbours each way; RCM's envelope is about twice that per row.
        let mut ws = Workspace::default();
        reverse_cuthill_mckee(&starts, &cols, &mut ws);
        let order = ws.order;
        let mut place = vec![0usize; order.len()];
        for (new, &old) in order.iter().enumerate() {
            place[old as usize] = new;
        }
        let widest = (0..order.len())
            .map(|old| {
                let row = &cols[starts[old]..starts[old + 1]];
                let lo = row.iter().map(|&c| place[c as usize]).min().unwrap();
                place[old] - lo.min(place[old])
            })
            .max()
            .unwrap();
        assert!(widest <= 8, "the envelope is {widest} wide");
        // Declined: over budget, and not positive definite.
        assert!(solve(&starts, &cols, &vals, &b, 10.0).is_none());
        let indefinite = vec![vec![1.0, 2.0], vec![2.0, 1.0]];
        let (s2, c2, v2) = csr(&indefinite);
        assert!(solve(&s2, &c2, &v2, &[1.0, 1.0], f64::INFINITY).is_none());
    }
}
