//! The paper's baselines (Sec. I and V), as pure geometry over what a
//! robot knows: a predetermined orbit around the target, and a
//! sampling-based frontier next-best-view explorer. The agent runs them
//! beside the paper's method (`bestshot_agent::strategy`); they choose
//! where to photograph, the agent's planner and map do the rest.

use crate::math::{for_each_offset, Vector};
use crate::occupancy::{CellState, OccupancyQuery};
use crate::rng::Rng;
use crate::target::Target;

/// `n` photo positions on the arc of `radius` around `centre` from angle
/// `from` to angle `to` (radians, counter-clockwise from +x, both ends
/// included; in 3D horizontal, at the centre's height).
pub fn orbit_arc<const D: usize>(centre: &Vector<D>, radius: f64, n: usize, from: f64, to: f64) -> Vec<Vector<D>> {
    (0..n)
        .map(|k| {
            let a = if n > 1 { from + (to - from) * k as f64 / (n - 1) as f64 } else { from };
            let mut p = *centre;
            p[0] += radius * a.cos();
            p[1] += radius * a.sin();
            p
        })
        .collect()
}

/// `n` photo positions evenly around the whole circle of `radius`.
pub fn orbit<const D: usize>(centre: &Vector<D>, radius: f64, n: usize) -> Vec<Vector<D>> {
    orbit_arc(centre, radius, n, 0.0, std::f64::consts::TAU * (1.0 - 1.0 / n.max(1) as f64))
}

/// The orbit an operator would fly around `target`: 12 photo positions at
/// the distance where the target's largest horizontal extent spans `beta`
/// of the horizontal field of view `hfov` (radians), plus half its smaller
/// extent. A closed target (a building) gets the whole circle; a target
/// that faces one way (a facade against a wall, whose outward normals do
/// not cancel) gets the 160 degree arc in front of it.
pub fn orbit_around<const D: usize>(target: &Target<D>, beta: f64, hfov: f64) -> Vec<Vector<D>> {
    let (lo, hi) = target.bounds();
    let (ex, ey) = (hi[0] - lo[0], hi[1] - lo[1]);
    let half_fov = beta * hfov / 2.0;
    let radius = (ex.max(ey) / 2.0) / half_fov.tan() + ex.min(ey) / 2.0;
    let n = target.len() as f64;
    let facing = target.normals.iter().fold((0.0, 0.0), |(x, y), v| (x + v[0] / n, y + v[1] / n));
    let centre = target.centroid();
    if facing.0.hypot(facing.1) > 0.3 {
        let toward = facing.1.atan2(facing.0);
        let half = 80f64.to_radians();
        orbit_arc(&centre, radius, 12, toward - half, toward + half)
    } else {
        orbit(&centre, radius, 12)
    }
}

/// What the frontier explorer searches.
#[derive(Debug, Clone, Copy)]
pub struct FrontierSearch<const D: usize> {
    /// The box it samples positions in.
    pub lo: Vector<D>,
    /// See `lo`.
    pub hi: Vector<D>,
    /// Radius within which unknown cells count as a view's gain.
    pub view_radius: f64,
    /// Only unknown cells within `region` of `centre` count (the target's
    /// surroundings: an inspection explorer, not a whole-world one).
    pub centre: Vector<D>,
    /// See `centre`.
    pub region: f64,
    /// The camera's field of view per image axis, radians.
    pub fov: [f64; 2],
}

/// The frontier explorer's next view: among sampled free positions (those
/// `allowed` accepts) and eight horizontal viewing directions each, the one
/// whose camera frustum (the horizontal field of view, and in 3D the
/// vertical one, out to `view_radius`) holds the most unknown cells of
/// `map` within `region` of `centre`, discounted by the distance to travel
/// from `position` (`gain * exp(-0.05 d)`). Returns the position and the
/// unit viewing direction; `None` once no sample sees unknown space. Like
/// the explorers the paper compares against, it looks where the unknown
/// is, not at the target. Deterministic for a `seed`.
pub fn frontier_goal<const D: usize>(
    map: &impl OccupancyQuery<D>,
    search: &FrontierSearch<D>,
    position: &Vector<D>,
    seed: u64,
    allowed: impl Fn(&Vector<D>) -> bool,
) -> Option<(Vector<D>, Vector<D>)> {
    const DIRECTIONS: usize = 8;
    let FrontierSearch { lo, hi, view_radius: radius, centre, region, fov } = *search;
    let mut rng = Rng::new(seed);
    let res = map.resolution();
    let spacing = (2.0 * res).max(radius / if D == 2 { 8.0 } else { 5.0 });
    let n = (radius / spacing).ceil() as i64;
    let half_h = 0.5 * fov[0];
    let half_v = 0.5 * fov[1];
    let mut best: Option<(Vector<D>, Vector<D>, f64)> = None;
    for _ in 0..if D == 2 { 200 } else { 100 } {
        let p = Vector::<D>::from_fn(|a, _| lo[a] + (hi[a] - lo[a]) * rng.next_f64());
        if map.state(&p) != CellState::Free || !allowed(&p) {
            continue;
        }
        let mut unknown = [0usize; DIRECTIONS];
        for_each_offset::<D>(n, |off| {
            let d = Vector::<D>::from_fn(|a, _| off[a] as f64 * spacing);
            let q = p + d;
            let dist = d.norm();
            if dist <= radius
                && dist > 0.0
                && (q - centre).norm() <= region
                && (0..D).all(|a| q[a] >= lo[a] && q[a] <= hi[a])
                && map.state(&q) == CellState::Unknown
            {
                let horizontal = d[0].hypot(d[1]);
                let vertical_ok = D == 2 || d[D - 1].atan2(horizontal).abs() <= half_v;
                let yaw = d[1].atan2(d[0]);
                for (k, count) in unknown.iter_mut().enumerate() {
                    let dir = k as f64 * std::f64::consts::TAU / DIRECTIONS as f64;
                    let off_axis =
                        (yaw - dir + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
                    if vertical_ok && off_axis.abs() <= half_h {
                        *count += 1;
                    }
                }
            }
            true
        });
        let (k, &count) = unknown.iter().enumerate().max_by_key(|(k, c)| (**c, usize::MAX - k)).expect("8 directions");
        let utility = count as f64 * (-0.05 * (p - position).norm()).exp();
        if count > 0 && best.as_ref().is_none_or(|b| utility > b.2) {
            let yaw = k as f64 * std::f64::consts::TAU / DIRECTIONS as f64;
            let dir = Vector::<D>::from_fn(|a, _| match a {
                0 => yaw.cos(),
                1 => yaw.sin(),
                _ => 0.0,
            });
            best = Some((p, dir, utility));
        }
    }
    best.map(|b| (b.0, b.1))
}
