//! `bestshot-coordinator`: splits the target among the fleet and assigns
//! the parts to agents. It holds no state the agents cannot give back: its
//! inputs are the target model (shared by the fleet) and the agents'
//! published states; after a restart it rebuilds everything from them.
//!
//! Regions ([`split`]): target points are grouped by the direction of their
//! outward normal (eight horizontal directions, plus up and down in 3D), so
//! each group is a face, or the faces of a building seen from one side;
//! while there are fewer regions than agents, the largest region is halved
//! across its longest extent (at the median). Each region gets a standoff
//! viewpoint guess in front of it, used for the travel cost.
//!
//! Assignment ([`assign`]): greedy on `travel / sqrt(points)`, the
//! cheapest (agent, region) pair first, so each agent gets the region it
//! reaches soonest per unit of expected gain, and no region is held by two
//! agents at once.

use std::collections::BTreeMap;

use bestshot_core::math::Vector;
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

/// Splits `target` into at least `min_regions` regions (fewer only if it has
/// fewer points), with viewpoint guesses `standoff` metres out.
pub fn split<const D: usize>(target: &Target<D>, min_regions: usize, standoff: f64) -> Vec<Region<D>> {
    let mut groups: BTreeMap<usize, Vec<u32>> = BTreeMap::new();
    for (i, n) in target.normals.iter().enumerate() {
        groups.entry(normal_bin(n)).or_default().push(i as u32);
    }
    let mut parts: Vec<Vec<u32>> = groups.into_values().collect();
    while parts.len() < min_regions {
        let (k, _) = parts.iter().enumerate().max_by_key(|(_, p)| p.len()).expect("a target has points");
        if parts[k].len() < 2 {
            break;
        }
        let part = parts.swap_remove(k);
        let (lo, hi) =
            part.iter().fold((Vector::<D>::repeat(f64::MAX), Vector::<D>::repeat(f64::MIN)), |(lo, hi), &i| {
                let p = target.points[i as usize];
                (lo.inf(&p), hi.sup(&p))
            });
        let axis = (0..D).max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b]))).unwrap_or(0);
        let mut sorted = part;
        sorted.sort_by(|&a, &b| target.points[a as usize][axis].total_cmp(&target.points[b as usize][axis]));
        let second = sorted.split_off(sorted.len() / 2);
        parts.push(sorted);
        parts.push(second);
    }
    parts
        .into_iter()
        .enumerate()
        .map(|(id, mut points)| {
            points.sort_unstable();
            let n = points.len() as f64;
            let centroid = points.iter().map(|&i| target.points[i as usize]).sum::<Vector<D>>() / n;
            let normal = points.iter().map(|&i| target.normals[i as usize]).sum::<Vector<D>>();
            let normal = if normal.norm() > 1e-9 { normal / normal.norm() } else { Vector::<D>::zeros() };
            Region { id: id as u32, points, centroid, viewpoint: centroid + normal * standoff }
        })
        .collect()
}

/// Assigns regions to agents: `agents` are (agent index, position),
/// `open` the regions still to photograph. Returns (agent index, region
/// id) pairs; each region and each agent appears at most once.
pub fn assign<const D: usize>(agents: &[(usize, Vector<D>)], open: &[&Region<D>]) -> Vec<(usize, u32)> {
    let mut pairs: Vec<(f64, usize, u32)> = Vec::new();
    for &(a, p) in agents {
        for r in open {
            let cost = (r.viewpoint - p).norm() / (r.points.len() as f64).sqrt().max(1.0);
            pairs.push((cost, a, r.id));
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

    fn building() -> Target<2> {
        let poly =
            vec![Vector2::new(0.0, 0.0), Vector2::new(30.0, 0.0), Vector2::new(30.0, 15.0), Vector2::new(0.0, 15.0)];
        Target::from_polygons(&[poly], 1.0).unwrap()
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
