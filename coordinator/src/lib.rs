//! `bestshot-coordinator`: splits the target among the fleet and assigns
//! the parts to agents. It holds no state the agents cannot give back: its
//! inputs are the target model (shared by the fleet) and the agents'
//! published states; after a restart it rebuilds everything from them.
//!
//! Regions ([`split`]): target points are grouped by the direction of their
//! outward normal (eight horizontal directions, plus up and down in 3D),
//! and each group into its connected parts (points closer than
//! [`GAP_RESOLUTIONS`] target resolutions are connected), so each region
//! is a face, or adjacent faces looking the same way, of one structure;
//! while there are fewer regions than asked for, the largest is halved
//! across its longest extent (at the median). Each region gets a standoff
//! viewpoint guess in front of it, used for the travel cost.
//!
//! Assignment ([`assign`]): the cost of giving a region to an agent is
//! `travel / sqrt(points)` (how soon it gets there per unit of expected
//! gain); the agents and regions are matched jointly, minimising the total
//! cost (the Hungarian method, [`min_cost_matching`]), so two agents never
//! cross the site to each other's nearest region, and no region is held by
//! two agents at once. [`assign_greedy`] (cheapest pair first) is the
//! simple reference the joint matching never does worse than.
//!
//! The process around them ([`service`]) listens to the fleet over
//! `bestshot-link`, feeds [`dispatch::Dispatcher`], publishes its
//! assignments and answers the dashboards ([`dashboard`]). It loads a
//! mission file only and does not depend on `bestshot-sim`.

use std::collections::BTreeMap;

use bestshot_core::math::Vector;

pub mod balance;
pub mod dashboard;
pub mod dispatch;
pub mod service;
use bestshot_core::target::Target;

/// A part of the target.
#[derive(Debug, Clone, PartialEq)]
pub struct Region<const D: usize> {
    /// Region id (its index in the split).
    pub id: u32,
    /// Indices of its target points, sorted.
    pub points: Vec<u32>,
    /// Centroid of its points.
    pub centroid: Vector<D>,
    /// A viewpoint guess: `standoff` in front of the centroid along the
    /// region's mean normal.
    pub viewpoint: Vector<D>,
}

fn normal_bin<const D: usize>(n: &Vector<D>) -> usize {
    if D == 3 && n[D - 1].abs() > 0.7 {
        return if n[D - 1] > 0.0 { 8 } else { 9 };
    }
    let a = n[1].atan2(n[0]).rem_euclid(std::f64::consts::TAU);
    ((a / (std::f64::consts::TAU / 8.0)).round() as usize) % 8
}

/// Points of one normal group closer than this many target resolutions
/// belong to one region.
pub const GAP_RESOLUTIONS: f64 = 3.0;

/// Splits `target` into at least `min_regions` regions (fewer only if it has
/// fewer points), with viewpoint guesses `standoff` metres out.
pub fn split<const D: usize>(target: &Target<D>, min_regions: usize, standoff: f64) -> Vec<Region<D>> {
    let mut groups: BTreeMap<usize, Vec<u32>> = BTreeMap::new();
    for (i, n) in target.normals.iter().enumerate() {
        groups.entry(normal_bin(n)).or_default().push(i as u32);
    }
    let gap = GAP_RESOLUTIONS * target.resolution;
    let mut parts: Vec<Vec<u32>> = groups.values().flat_map(|g| target.connected_parts(g, gap, |_, _| true)).collect();
    while parts.len() < min_regions {
        let (k, _) = parts.iter().enumerate().max_by_key(|(_, p)| p.len()).expect("a target has points");
        if parts[k].len() < 2 {
            break;
        }
        let part = parts.swap_remove(k);
        let (first, second) = halve_points(target, part);
        parts.push(first);
        parts.push(second);
    }
    parts.into_iter().enumerate().map(|(id, points)| make_region(target, id as u32, points, standoff)).collect()
}

/// A region of `points` (any order) with id `id`.
fn make_region<const D: usize>(target: &Target<D>, id: u32, mut points: Vec<u32>, standoff: f64) -> Region<D> {
    points.sort_unstable();
    let n = points.len() as f64;
    let centroid = points.iter().map(|&i| target.points[i as usize]).sum::<Vector<D>>() / n;
    let normal = points.iter().map(|&i| target.normals[i as usize]).sum::<Vector<D>>();
    let normal = if normal.norm() > 1e-9 { normal / normal.norm() } else { Vector::<D>::zeros() };
    Region { id, points, centroid, viewpoint: centroid + normal * standoff }
}

/// Halves `points` across their longest extent, at the median (ties by
/// index, so the halves depend on the set only).
fn halve_points<const D: usize>(target: &Target<D>, mut points: Vec<u32>) -> (Vec<u32>, Vec<u32>) {
    let (lo, hi) =
        points.iter().fold((Vector::<D>::repeat(f64::MAX), Vector::<D>::repeat(f64::MIN)), |(lo, hi), &i| {
            let p = target.points[i as usize];
            (lo.inf(&p), hi.sup(&p))
        });
    let axis = (0..D).max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b]))).unwrap_or(0);
    points
        .sort_by(|&a, &b| target.points[a as usize][axis].total_cmp(&target.points[b as usize][axis]).then(a.cmp(&b)));
    let second = points.split_off(points.len() / 2);
    (points, second)
}

pub use bestshot_proto::region_ids::{child_id, is_within, overlaps, parent_id, MAX_BASE_REGIONS};

/// The two halves of `region` ([`child_id`] 0 and 1), split as [`split`]
/// halves; `None` if a half would hold fewer than `min_points` points or
/// the ids run out.
pub fn halve<const D: usize>(
    target: &Target<D>,
    region: &Region<D>,
    standoff: f64,
    min_points: usize,
) -> Option<[Region<D>; 2]> {
    if region.points.len() < 2 * min_points.max(1) {
        return None;
    }
    let (a, b) = (child_id(region.id, 0)?, child_id(region.id, 1)?);
    let (first, second) = halve_points(target, region.points.clone());
    Some([make_region(target, a, first, standoff), make_region(target, b, second, standoff)])
}

/// The cost of sending an agent at `p` to `r`: travel to its viewpoint
/// guess per square root of its size.
pub fn cost<const D: usize>(p: &Vector<D>, r: &Region<D>) -> f64 {
    (r.viewpoint - p).norm() / (r.points.len() as f64).sqrt().max(1.0)
}

/// Assigns regions to agents: `agents` are (agent index, position),
/// `open` the regions still to photograph. Returns (agent index, region
/// id) pairs, as many as the smaller of the two sets, minimising the total
/// [`cost`]; each region and each agent appears at most once.
pub fn assign<const D: usize>(agents: &[(usize, Vector<D>)], open: &[&Region<D>]) -> Vec<(usize, u32)> {
    assign_weighted(agents, open, |_, _| 1.0)
}

/// [`assign`] with each [`cost`] scaled by `weight(agent index, region id)`
/// (e.g. a discount for the region an agent already holds).
pub fn assign_weighted<const D: usize>(
    agents: &[(usize, Vector<D>)],
    open: &[&Region<D>],
    weight: impl Fn(usize, u32) -> f64,
) -> Vec<(usize, u32)> {
    let costs: Vec<Vec<f64>> =
        agents.iter().map(|(i, p)| open.iter().map(|r| cost(p, r) * weight(*i, r.id)).collect()).collect();
    min_cost_matching(&costs)
        .into_iter()
        .enumerate()
        .filter_map(|(i, j)| j.map(|j| (agents[i].0, open[j].id)))
        .collect()
}

/// A minimum-cost matching of rows to columns of `cost` (rows x columns,
/// finite entries): `out[i]` is row i's column, every row matched when
/// there are at least as many columns, else every column. The Hungarian
/// method with potentials, O(n^2 m).
pub fn min_cost_matching(cost: &[Vec<f64>]) -> Vec<Option<usize>> {
    let rows = cost.len();
    let cols = cost.first().map_or(0, Vec::len);
    if rows == 0 || cols == 0 {
        return vec![None; rows];
    }
    if rows > cols {
        // Match the columns to rows instead, then invert.
        let t: Vec<Vec<f64>> = (0..cols).map(|j| (0..rows).map(|i| cost[i][j]).collect()).collect();
        let mut out = vec![None; rows];
        for (j, i) in min_cost_matching(&t).into_iter().enumerate() {
            if let Some(i) = i {
                out[i] = Some(j);
            }
        }
        return out;
    }
    // 1-based arrays as in the classic formulation; column 0 is virtual.
    let (n, m) = (rows, cols);
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; m + 1];
    let mut row_of = vec![0usize; m + 1];
    let mut way = vec![0usize; m + 1];
    for i in 1..=n {
        row_of[0] = i;
        let mut j0 = 0usize;
        let mut min_to = vec![f64::INFINITY; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = row_of[j0];
            let (mut delta, mut j1) = (f64::INFINITY, 0usize);
            for j in 1..=m {
                if !used[j] {
                    let c = cost[i0 - 1][j - 1] - u[i0] - v[j];
                    if c < min_to[j] {
                        min_to[j] = c;
                        way[j] = j0;
                    }
                    if min_to[j] < delta {
                        delta = min_to[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[row_of[j]] += delta;
                    v[j] -= delta;
                } else {
                    min_to[j] -= delta;
                }
            }
            j0 = j1;
            if row_of[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            row_of[j0] = row_of[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut out = vec![None; n];
    for j in 1..=m {
        if row_of[j] != 0 {
            out[row_of[j] - 1] = Some(j - 1);
        }
    }
    out
}

/// The greedy reference: the cheapest (agent, region) pair first.
pub fn assign_greedy<const D: usize>(agents: &[(usize, Vector<D>)], open: &[&Region<D>]) -> Vec<(usize, u32)> {
    let mut pairs: Vec<(f64, usize, u32)> = Vec::new();
    for &(a, p) in agents {
        for r in open {
            pairs.push((cost(&p, r), a, r.id));
        }
    }
    pairs.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    let (mut used_agents, mut used_regions) = (Vec::new(), Vec::new());
    let mut out = Vec::new();
    for (_, a, r) in pairs {
        if !used_agents.contains(&a) && !used_regions.contains(&r) {
            used_agents.push(a);
            used_regions.push(r);
            out.push((a, r));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;
    use proptest::prelude::*;

    fn total<const D: usize>(agents: &[(usize, Vector<D>)], regions: &[Region<D>], got: &[(usize, u32)]) -> f64 {
        got.iter()
            .map(|&(a, r)| {
                let p = agents.iter().find(|x| x.0 == a).unwrap().1;
                cost(&p, regions.iter().find(|x| x.id == r).unwrap())
            })
            .sum()
    }

    /// Every way of matching min(n, m) rows and columns, by brute force.
    fn brute_force(cost: &[Vec<f64>]) -> f64 {
        fn go(cost: &[Vec<f64>], i: usize, used: &mut Vec<bool>, left: usize) -> f64 {
            if left == 0 || i == cost.len() {
                return if left == 0 { 0.0 } else { f64::INFINITY };
            }
            // Row i unmatched (only if enough rows remain).
            let mut best = if cost.len() - i > left { go(cost, i + 1, used, left) } else { f64::INFINITY };
            for j in 0..used.len() {
                if !used[j] {
                    used[j] = true;
                    best = best.min(cost[i][j] + go(cost, i + 1, used, left - 1));
                    used[j] = false;
                }
            }
            best
        }
        let m = cost[0].len();
        go(cost, 0, &mut vec![false; m], cost.len().min(m))
    }

    proptest! {
        #[test]
        fn the_matching_is_optimal_and_one_to_one(
            n in 1usize..6,
            m in 1usize..6,
            seed in proptest::collection::vec(0.0f64..100.0, 36),
        ) {
            let cost: Vec<Vec<f64>> = (0..n).map(|i| (0..m).map(|j| seed[i * 6 + j]).collect()).collect();
            let got = min_cost_matching(&cost);
            prop_assert_eq!(got.len(), n);
            let matched: Vec<usize> = got.iter().flatten().copied().collect();
            prop_assert_eq!(matched.len(), n.min(m), "every row or every column is matched");
            let mut dedup = matched.clone();
            dedup.sort_unstable();
            dedup.dedup();
            prop_assert_eq!(dedup.len(), matched.len(), "no column twice");
            let sum: f64 = got.iter().enumerate().filter_map(|(i, j)| j.map(|j| cost[i][j])).sum();
            prop_assert!((sum - brute_force(&cost)).abs() < 1e-6, "{} vs {}", sum, brute_force(&cost));
        }
    }

    #[test]
    fn the_joint_matching_beats_greedy_where_greedy_is_trapped() {
        // Two agents south-west of the building: greedy gives the nearer one
        // the south side it would rather leave to the other, and the other
        // has to go round; the joint matching costs less.
        let t = building();
        let regions = split(&t, 1, 10.0);
        let open: Vec<&Region<2>> = regions.iter().collect();
        let agents = [(0, Vector2::new(-30.0, -40.0)), (1, Vector2::new(-30.0, -25.0))];
        let joint = assign(&agents, &open);
        let greedy = assign_greedy(&agents, &open);
        let (j, g) = (total(&agents, &regions, &joint), total(&agents, &regions, &greedy));
        assert_eq!(joint.len(), 2);
        assert!(j < g - 1.0, "joint {j} ({joint:?}), greedy {g} ({greedy:?})");
    }

    fn building() -> Target<2> {
        let poly =
            vec![Vector2::new(0.0, 0.0), Vector2::new(30.0, 0.0), Vector2::new(30.0, 15.0), Vector2::new(0.0, 15.0)];
        Target::from_polygons(&[poly], 1.0).unwrap()
    }

    #[test]
    fn two_buildings_split_into_their_own_sides() {
        let square = |x0: f64| {
            vec![
                Vector2::new(x0, 0.0),
                Vector2::new(x0 + 10.0, 0.0),
                Vector2::new(x0 + 10.0, 10.0),
                Vector2::new(x0, 10.0),
            ]
        };
        let t = Target::from_polygons(&[square(0.0), square(50.0)], 0.5).unwrap();
        let regions = split(&t, 1, 10.0);
        assert_eq!(regions.len(), 8, "four sides each");
        for r in &regions {
            let xs: Vec<f64> = r.points.iter().map(|&i| t.points[i as usize][0]).collect();
            let west = xs.iter().all(|&x| x <= 10.0 + 1e-9);
            let east = xs.iter().all(|&x| x >= 50.0 - 1e-9);
            assert!(west || east, "region {} spans both buildings", r.id);
        }
    }

    #[test]
    fn a_building_splits_into_its_sides_then_halves_of_the_longest() {
        let t = building();
        let four = split(&t, 1, 10.0);
        assert_eq!(four.len(), 4, "one region per side");
        let all: usize = four.iter().map(|r| r.points.len()).sum();
        assert_eq!(all, t.len(), "every point in exactly one region");
        for r in &four {
            // The viewpoint guess lies outside the building.
            let v = r.viewpoint;
            assert!(!(0.0..=30.0).contains(&v[0]) || !(0.0..=15.0).contains(&v[1]), "{v:?}");
        }
        let six = split(&t, 6, 10.0);
        assert_eq!(six.len(), 6);
        assert_eq!(six.iter().map(|r| r.points.len()).sum::<usize>(), t.len());
    }

    #[test]
    fn each_agent_gets_the_nearest_region_and_no_region_is_shared() {
        let t = building();
        let regions = split(&t, 4, 10.0);
        let open: Vec<&Region<2>> = regions.iter().collect();
        // An agent below the building and one above it.
        let agents = [(0, Vector2::new(15.0, -20.0)), (1, Vector2::new(15.0, 35.0))];
        let got = assign(&agents, &open);
        assert_eq!(got.len(), 2);
        let region_of = |a: usize| regions.iter().find(|r| r.id == got.iter().find(|g| g.0 == a).unwrap().1).unwrap();
        assert!(region_of(0).centroid[1] < 1.0, "agent 0 got {:?}", region_of(0).centroid);
        assert!(region_of(1).centroid[1] > 14.0, "agent 1 got {:?}", region_of(1).centroid);
        // More agents than regions: each region once.
        let many: Vec<(usize, Vector2<f64>)> = (0..6).map(|k| (k, Vector2::new(k as f64, -5.0))).collect();
        let got = assign(&many, &open);
        assert_eq!(got.len(), 4);
        let mut ids: Vec<u32> = got.iter().map(|g| g.1).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), 4);
    }
}
