//! The first partition balanced by travel plus capture time.
//!
//! [`crate::split`] makes one region per face (or adjacent faces looking
//! the same way), whatever the fleet. Before the first assignment, with
//! every agent's start known, [`balance`] halves regions ([`crate::halve`])
//! while that shortens the fleet's estimated mission ([`schedule`]) by at
//! least [`BALANCE_GAIN`]: a long face far from everyone is shared by the
//! two robots that reach its halves first, and a fleet with more robots
//! than faces gets a region for each.
//!
//! The estimate is a list schedule in seconds, [`Workload`]: the
//! coordinator's own matching ([`crate::assign`]) gives every agent its
//! first region; whoever is free first then takes the region left that
//! the matching would give it ([`crate::cost`]: travel per square root of
//! size).
//! An agent's time on a region is its drive to the region (to its
//! viewpoint guess, less half the drive along it: it starts at the nearer
//! end), then the region's photos (its size over one photo's footprint at
//! the standoff) at `photo_s` each, and the drive along it from the first
//! photo's footprint to its far end.

use bestshot_core::math::Vector;
use bestshot_core::target::Target;

use crate::{assign, cost, halve, Region};

/// A split is kept only if it shortens the estimated mission by at least
/// this fraction: a smaller gain is within the estimate's error, and each
/// split costs a photo's overlap.
pub const BALANCE_GAIN: f64 = 0.05;

/// How long the fleet takes to drive and to photograph, for the estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Workload {
    /// The robots' cruise speed, m/s.
    pub speed_mps: f64,
    /// One photo's stop and shot, s.
    pub photo_s: f64,
    /// The width of the target one photo holds at the standoff, m (in 3D
    /// the footprint is its square).
    pub footprint_m: f64,
}

impl Workload {
    /// From the camera's field of view per image axis (degrees) and the
    /// standoff (m) at which its footprint is measured.
    pub fn new(speed_mps: f64, photo_s: f64, fov_deg: &[f64], standoff_m: f64) -> Self {
        let fov = fov_deg.iter().copied().fold(f64::INFINITY, f64::min).clamp(1.0, 170.0);
        let footprint_m = (2.0 * standoff_m * (fov.to_radians() / 2.0).tan()).max(1e-3);
        Workload { speed_mps, photo_s, footprint_m }
    }

    /// The drive along `r` while photographing it, m: its length (2D), or
    /// a lawnmower's rows over its area (3D), less one footprint.
    fn along_m<const D: usize>(&self, target: &Target<D>, r: &Region<D>) -> f64 {
        (size_m(target, r) / self.footprint_m.powi(D as i32 - 2) - self.footprint_m).max(0.0)
    }

    /// Seconds to photograph `r` once at it: its photos (its length or
    /// area over a footprint's, at least one), and the drive along it.
    pub fn capture_s<const D: usize>(&self, target: &Target<D>, r: &Region<D>) -> f64 {
        let photos = (size_m(target, r) / self.footprint_m.powi(D as i32 - 1)).ceil().max(1.0);
        photos * self.photo_s + self.along_m(target, r) / self.speed_mps
    }

    /// Seconds to drive from `p` to where the work on `r` starts: its
    /// viewpoint guess (in front of its middle), less half the drive along
    /// it (the robot starts at the end nearer to it).
    pub fn reach_s<const D: usize>(&self, target: &Target<D>, p: &Vector<D>, r: &Region<D>) -> f64 {
        ((r.viewpoint - p).norm() - self.along_m(target, r) / 2.0).max(0.0) / self.speed_mps
    }
}

/// A region's length (2D, m) or area (3D, m^2): its points times what
/// each stands for.
fn size_m<const D: usize>(target: &Target<D>, r: &Region<D>) -> f64 {
    r.points.len() as f64 * target.resolution.powi(D as i32 - 1)
}

/// The fleet's estimated mission for agents at `agents` and the regions
/// `regions` (see the module documentation): the list schedule's last
/// finish (the makespan) and the sum of every agent's finish, s.
pub fn schedule<const D: usize>(
    target: &Target<D>,
    agents: &[Vector<D>],
    regions: &[&Region<D>],
    w: &Workload,
) -> (f64, f64) {
    if agents.is_empty() || regions.is_empty() {
        return (0.0, 0.0);
    }
    let indexed: Vec<(usize, Vector<D>)> = agents.iter().copied().enumerate().collect();
    let mut free: Vec<(f64, Vector<D>)> = agents.iter().map(|p| (0.0, *p)).collect();
    let mut left: Vec<&Region<D>> = regions.to_vec();
    for (a, id) in assign(&indexed, regions) {
        let at = left.iter().position(|r| r.id == id).expect("a matched region is open");
        let r = left.swap_remove(at);
        free[a] = (w.reach_s(target, &free[a].1, r) + w.capture_s(target, r), r.viewpoint);
    }
    while !left.is_empty() {
        // Whoever is free first (the lowest index on a tie) takes the
        // region the coordinator's matching would give it alone: the
        // cheapest by [`cost`].
        let a = (0..free.len()).min_by(|&i, &j| free[i].0.total_cmp(&free[j].0)).expect("an agent");
        let (t, p) = free[a];
        let k = (0..left.len()).min_by(|&i, &j| cost(&p, left[i]).total_cmp(&cost(&p, left[j]))).expect("a region");
        let r = left.swap_remove(k);
        free[a] = (t + w.reach_s(target, &p, r) + w.capture_s(target, r), r.viewpoint);
    }
    (free.iter().map(|f| f.0).fold(0.0, f64::max), free.iter().map(|f| f.0).sum())
}

/// The regions of `regions` to halve, in order, so that the partition's
/// makespan ([`schedule`]) for `agents` falls by at least [`BALANCE_GAIN`]; none if
/// it cannot. Each round halves the region whose halving gives the
/// shortest schedule (by its last finish, then the sum of all agents'
/// finishes), if that shortens the last finish, or leaves it and shortens
/// the sum, by [`BALANCE_GAIN`]: when several robots finish last
/// together, only splitting each of their regions shortens the mission,
/// and the sum leads there one split at a time. The splits after the
/// shortest makespan are undone. At most `max_regions` regions; halves keep
/// at least `min_points` points, with viewpoint guesses `standoff` out.
/// Also returns the makespan before and after.
pub fn balance<const D: usize>(
    target: &Target<D>,
    regions: &[Region<D>],
    agents: &[Vector<D>],
    w: &Workload,
    standoff: f64,
    min_points: usize,
    max_regions: usize,
) -> (Vec<u32>, f64, f64) {
    let mut leaves: Vec<Region<D>> = regions.to_vec();
    let estimate = |leaves: &[Region<D>]| schedule(target, agents, &leaves.iter().collect::<Vec<_>>(), w);
    let before = estimate(&leaves);
    let mut now = before;
    let mut splits = Vec::new();
    // The makespan after each number of splits.
    let mut after = vec![before.0];
    while leaves.len() < max_regions {
        let mut best: Option<((f64, f64), usize, [Region<D>; 2])> = None;
        for (k, r) in leaves.iter().enumerate() {
            let Some(halves) = halve(target, r, standoff, min_points) else { continue };
            let mut tried: Vec<Region<D>> = leaves.clone();
            tried.swap_remove(k);
            tried.extend(halves.iter().cloned());
            let m = estimate(&tried);
            if best.as_ref().is_none_or(|b| m.0 < b.0 .0 || (m.0 == b.0 .0 && m.1 < b.0 .1)) {
                best = Some((m, k, halves));
            }
        }
        let Some((m, k, halves)) = best else { break };
        let shorter = m.0 <= now.0 * (1.0 - BALANCE_GAIN);
        let spread = m.0 <= now.0 && m.1 <= now.1 * (1.0 - BALANCE_GAIN);
        if !(shorter || spread) {
            break;
        }
        splits.push(leaves.swap_remove(k).id);
        leaves.extend(halves);
        now = m;
        after.push(m.0);
    }
    // Keep the fewest splits that reach the shortest makespan, if it is
    // short enough to pay.
    let least = after.iter().copied().fold(f64::INFINITY, f64::min);
    let keep =
        if least <= before.0 * (1.0 - BALANCE_GAIN) { after.iter().position(|&m| m == least).unwrap_or(0) } else { 0 };
    splits.truncate(keep);
    (splits, before.0, after[keep])
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::Vector2;

    /// A thin wall from (0, 0) to (`len`, 0), points 1 m apart, and one
    /// region: its south side, with its viewpoint guess 10 m out.
    pub(crate) fn wall(len: f64) -> (Target<2>, Vec<Region<2>>) {
        let poly = vec![Vector2::new(0.0, 0.0), Vector2::new(len, 0.0), Vector2::new(len, 1.0), Vector2::new(0.0, 1.0)];
        let t = Target::from_polygons(&[poly], 1.0).unwrap();
        let south: Vec<u32> = (0..t.len() as u32).filter(|&i| t.normals[i as usize][1] < -0.9).collect();
        let c = Vector2::new(len / 2.0, 0.0);
        (t, vec![Region { id: 0, points: south, centroid: c, viewpoint: c - Vector2::new(0.0, 10.0) }])
    }

    fn work() -> Workload {
        Workload::new(2.0, 1.0, &[90.0], 10.0)
    }

    #[test]
    fn a_photo_holds_twice_the_standoff_at_90_degrees_and_a_long_face_takes_more_photos() {
        let w = work();
        assert!((w.footprint_m - 20.0).abs() < 1e-9, "{}", w.footprint_m);
        let (t, long) = wall(60.0);
        let (t2, short) = wall(10.0);
        // About 60 m: three or four photos, and the drive along it past
        // the first footprint; 10 m: one photo.
        let n = long[0].points.len() as f64;
        let photos = (n / w.footprint_m).ceil();
        assert!(photos >= 3.0, "{n} points");
        let want = photos * 1.0 + (n - w.footprint_m) / 2.0;
        assert!((w.capture_s(&t, &long[0]) - want).abs() < 1e-9, "{} against {want}", w.capture_s(&t, &long[0]));
        assert!((w.capture_s(&t2, &short[0]) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn robots_at_both_ends_of_a_long_wall_share_it() {
        let (t, regions) = wall(60.0);
        let agents = [Vector2::new(5.0, -12.0), Vector2::new(55.0, -12.0)];
        let (splits, before, after) = balance(&t, &regions, &agents, &work(), 10.0, 5, 8);
        assert_eq!(splits.first(), Some(&0), "{splits:?}: {before} -> {after}");
        assert!(after <= before * (1.0 - BALANCE_GAIN), "{before} -> {after}");
        // Two halves, one each: no robot has a second region to drive to.
        assert_eq!(splits.len(), 1, "{splits:?}");
    }

    #[test]
    fn one_robot_is_not_helped_by_splits() {
        // A lone robot photographs the halves one after the other: no
        // shorter, and the halves' photos overlap.
        let (t, regions) = wall(60.0);
        let (splits, before, after) = balance(&t, &regions, &[Vector2::new(-20.0, -20.0)], &work(), 10.0, 5, 8);
        assert!(splits.is_empty(), "{splits:?}: {before} -> {after}");
        assert_eq!(before, after);
    }

    #[test]
    fn more_robots_than_regions_get_parts_up_to_the_cap() {
        // Eight robots along a 160 m wall: halving gives the idle ones
        // parts, but never more regions than asked for.
        let (t, regions) = wall(160.0);
        let agents: Vec<Vector2<f64>> = (0..8).map(|k| Vector2::new(10.0 + 20.0 * k as f64, -12.0)).collect();
        let (splits, before, after) = balance(&t, &regions, &agents, &work(), 10.0, 5, 4);
        assert_eq!(splits.len(), 3, "one region made four: {splits:?}");
        assert!(after < before * 0.5, "{before} -> {after}");
        let (all, _, _) = balance(&t, &regions, &agents, &work(), 10.0, 5, 64);
        assert!(all.len() > 3, "{all:?}");
    }
}
