//! The shortest collision-free path on a fine lattice: the yardstick the
//! sampling planners are measured against (`bestshot plan --optimum`).
//!
//! Lazy Theta* (Nash, Koenig & Tovey, AAAI 2010) on the lattice of spacing
//! `step` anchored at the start, with all `3^D - 1` neighbours: a node's
//! parent may be any earlier node it sees in a straight line, so paths are
//! not bound to the lattice's 8 or 26 directions. The path is then
//! shortcut (a waypoint is dropped whenever its neighbours see each other)
//! with the same [`Collision`] check every planner uses. On a lattice of
//! spacing `h` the length found lies within a few per cent of the true
//! optimum, and converges to it as `h` shrinks (unit test below).

use std::collections::{BinaryHeap, HashMap};

use crate::math::{for_each_offset, Vector};
use crate::occupancy::OccupancyQuery;
use crate::plan::{Collision, Open, PlanError};

/// The length of a polyline.
pub fn path_length<const D: usize>(path: &[Vector<D>]) -> f64 {
    path.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

struct Node<const D: usize> {
    key: [i64; D],
    x: Vector<D>,
    g: f64,
    parent: usize,
    closed: bool,
}

/// The shortest path from `start` to `goal` that Lazy Theta* finds on a
/// lattice of spacing `step`, shortcut; at most `max_expansions` nodes.
pub fn lattice_shortest_path<const D: usize, M: OccupancyQuery<D>>(
    check: &Collision<'_, D, M>,
    start: Vector<D>,
    goal: Vector<D>,
    step: f64,
    max_expansions: usize,
) -> Result<Vec<Vector<D>>, PlanError> {
    if let Some(straight) = check.direct(&start, &goal)? {
        return Ok(straight);
    }
    let at = |key: &[i64; D]| -> Vector<D> { Vector::<D>::from_fn(|a, _| start[a] + key[a] as f64 * step) };
    let mut offsets: Vec<[i64; D]> = Vec::new();
    for_each_offset::<D>(1, |o| {
        if o.iter().any(|&c| c != 0) {
            offsets.push(o);
        }
        true
    });
    let mut nodes: Vec<Node<D>> = vec![Node { key: [0; D], x: start, g: 0.0, parent: 0, closed: false }];
    let mut index: HashMap<[i64; D], usize> = HashMap::from([([0; D], 0)]);
    let mut open = BinaryHeap::from([Open { f: (goal - start).norm(), id: 0 }]);
    let mut expansions = 0;
    while let Some(Open { f, id }) = open.pop() {
        if nodes[id].closed || f > nodes[id].g + (goal - nodes[id].x).norm() + 1e-9 {
            continue;
        }
        // Lazy Theta*: the parent was assumed visible; check it now, and
        // fall back to the best closed lattice neighbour if it is not.
        let parent = nodes[id].parent;
        if id != 0 && !check.segment_free(&nodes[parent].x, &nodes[id].x) {
            let key = nodes[id].key;
            let mut best: Option<(usize, f64)> = None;
            for o in &offsets {
                let k: [i64; D] = std::array::from_fn(|a| key[a] + o[a]);
                if let Some(&j) = index.get(&k) {
                    if nodes[j].closed && check.segment_free(&nodes[j].x, &nodes[id].x) {
                        let g = nodes[j].g + (nodes[id].x - nodes[j].x).norm();
                        if best.is_none_or(|b| g < b.1) {
                            best = Some((j, g));
                        }
                    }
                }
            }
            let Some((j, g)) = best else { continue };
            nodes[id].parent = j;
            nodes[id].g = g;
        }
        nodes[id].closed = true;
        if check.segment_free(&nodes[id].x, &goal) {
            let mut path = vec![goal];
            let mut cur = id;
            loop {
                path.push(nodes[cur].x);
                if cur == 0 {
                    break;
                }
                cur = nodes[cur].parent;
            }
            path.reverse();
            return Ok(tighten(check, &shortcut(check, &path)));
        }
        expansions += 1;
        if expansions > max_expansions {
            break;
        }
        let key = nodes[id].key;
        let anchor = nodes[id].parent;
        for o in &offsets {
            let k: [i64; D] = std::array::from_fn(|a| key[a] + o[a]);
            let x = at(&k);
            let j = match index.get(&k) {
                Some(&j) => j,
                None => {
                    if !check.free(&x) {
                        continue;
                    }
                    nodes.push(Node { key: k, x, g: f64::INFINITY, parent: usize::MAX, closed: false });
                    index.insert(k, nodes.len() - 1);
                    nodes.len() - 1
                }
            };
            if nodes[j].closed || !check.segment_free(&nodes[id].x, &x) {
                continue;
            }
            // Through the expanded node's parent (visibility checked when
            // `j` is expanded), else through the node itself.
            let (p, g) = if id == 0 {
                (id, nodes[id].g + (x - nodes[id].x).norm())
            } else {
                (anchor, nodes[anchor].g + (x - nodes[anchor].x).norm())
            };
            if g + 1e-12 < nodes[j].g {
                nodes[j].g = g;
                nodes[j].parent = p;
                open.push(Open { f: g + (goal - x).norm(), id: j });
            }
        }
    }
    Err(PlanError::Exhausted(expansions.min(max_expansions)))
}

/// Drops every waypoint whose predecessor sees a later one (greedy, from
/// the start), keeping the first and last.
pub fn shortcut<const D: usize, M: OccupancyQuery<D>>(
    check: &Collision<'_, D, M>,
    path: &[Vector<D>],
) -> Vec<Vector<D>> {
    let Some(first) = path.first() else { return Vec::new() };
    let mut out = vec![*first];
    let mut i = 0;
    while i + 1 < path.len() {
        let mut j = path.len() - 1;
        while j > i + 1 && !check.segment_free(&path[i], &path[j]) {
            j -= 1;
        }
        out.push(path[j]);
        i = j;
    }
    out
}

/// Pulls a path tight: each interior waypoint moves, as far as the check
/// allows (bisection), towards the point of the straight line between its
/// neighbours nearest to it, and waypoints whose neighbours then see each
/// other are dropped; a few passes. A shortcut path bends only at
/// obstacles, and this moves each bend onto the obstacle's margin.
pub fn tighten<const D: usize, M: OccupancyQuery<D>>(
    check: &Collision<'_, D, M>,
    path: &[Vector<D>],
) -> Vec<Vector<D>> {
    let mut path = path.to_vec();
    for _ in 0..8 {
        let before = path_length(&path);
        for i in 1..path.len().saturating_sub(1) {
            let (a, b) = (path[i - 1], path[i + 1]);
            let ab = b - a;
            let t = ((path[i] - a).dot(&ab) / ab.norm_squared().max(1e-12)).clamp(0.0, 1.0);
            let target = a + ab * t;
            let from = path[i];
            let ok = |x: &Vector<D>| check.segment_free(&a, x) && check.segment_free(x, &b);
            let (mut lo, mut hi) = (0.0, 1.0);
            if ok(&target) {
                lo = 1.0;
            } else {
                for _ in 0..10 {
                    let mid = 0.5 * (lo + hi);
                    if ok(&(from + (target - from) * mid)) {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
            }
            if lo > 0.0 {
                path[i] = from + (target - from) * lo;
            }
        }
        path = shortcut(check, &path);
        if before - path_length(&path) < 1e-4 {
            break;
        }
    }
    path
}

/// The smallest distance from any point of `path` (sampled every `step`)
/// to any of the axis-aligned cubes of half edge `half` centred on
/// `centres` (occupied map cells; `half = 0` for points); infinite if there
/// are none.
pub fn clearance<const D: usize>(path: &[Vector<D>], centres: &[Vector<D>], half: f64, step: f64) -> f64 {
    let mut best = f64::INFINITY;
    let mut visit = |x: &Vector<D>| {
        for c in centres {
            let mut d2 = 0.0;
            for a in 0..D {
                let gap = ((x[a] - c[a]).abs() - half).max(0.0);
                d2 += gap * gap;
            }
            best = best.min(d2);
        }
    };
    if let [only] = path {
        visit(only);
    }
    for w in path.windows(2) {
        let n = ((w[1] - w[0]).norm() / step).ceil().max(1.0) as usize;
        for i in 0..=n {
            visit(&(w[0] + (w[1] - w[0]) * (i as f64 / n as f64)));
        }
    }
    best.sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::occupancy::StaticOccupancy;
    use crate::plan::CollisionParams;
    use nalgebra::{Vector2, Vector3};

    #[test]
    fn around_a_square_the_lattice_path_approaches_the_optimum() {
        // A 4 x 4 m block between start and goal; with a 0.5 m margin the
        // optimum hugs the inflated block: two tangents and an arc.
        let mut map = StaticOccupancy::new(Vector2::zeros(), Vector2::new(20.0, 20.0), 0.25).unwrap();
        map.fill_where(|c| (8.0..12.0).contains(&c.x) && (8.0..12.0).contains(&c.y));
        let none = |_: &Vector2<f64>| false;
        let params = CollisionParams { margin: 0.5, unknown_is_free: true };
        let check = Collision::new(&map, params, &none, Vector2::zeros(), Vector2::new(20.0, 20.0));
        let (s, g) = (Vector2::new(2.0, 10.0), Vector2::new(18.0, 10.0));
        let coarse = path_length(&lattice_shortest_path(&check, s, g, 1.0, 1_000_000).unwrap());
        let fine = lattice_shortest_path(&check, s, g, 0.25, 1_000_000).unwrap();
        for w in fine.windows(2) {
            assert!(check.segment_free(&w[0], &w[1]));
        }
        let fine = path_length(&fine);
        // Lower bound: around the block's corner (8, 8)-(12, 8) grown by
        // the margin, corners cut: through (8, 7.5) and (12, 7.5) at best.
        let bound = 2.0 * (6.0f64.powi(2) + 2.5f64.powi(2)).sqrt() + 4.0;
        assert!(fine >= bound - 0.5 && fine <= bound * 1.03, "fine {fine} bound {bound}");
        assert!(fine <= coarse + 1e-9, "fine {fine} coarse {coarse}");
    }

    #[test]
    fn blocked_ends_and_clearance() {
        let mut map = StaticOccupancy::new(Vector3::zeros(), Vector3::new(10.0, 10.0, 10.0), 0.5).unwrap();
        map.fill_where(|c| (4.0..6.0).contains(&c.x));
        let none = |_: &Vector3<f64>| false;
        let check =
            Collision::new(&map, CollisionParams::default(), &none, Vector3::zeros(), Vector3::new(10.0, 10.0, 10.0));
        let r = lattice_shortest_path(&check, Vector3::new(1.0, 5.0, 5.0), Vector3::new(5.0, 5.0, 5.0), 0.5, 1000);
        assert!(matches!(r, Err(PlanError::GoalBlocked(_))));
        let r = lattice_shortest_path(&check, Vector3::new(1.0, 5.0, 5.0), Vector3::new(9.0, 5.0, 5.0), 0.5, 10_000);
        assert!(matches!(r, Err(PlanError::Exhausted(_))), "{r:?}");
        let path = [Vector3::new(1.0, 5.0, 5.0), Vector3::new(3.0, 5.0, 5.0)];
        let c = clearance(&path, &map.occupied_centers(), 0.25, 0.1);
        assert!((c - 1.0).abs() < 1e-9, "{c}");
    }
}
