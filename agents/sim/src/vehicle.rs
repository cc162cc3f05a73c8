//! The simulated robot and the judge, one implementation for `bestshot run`
//! (one robot, in process) and `bestshot sim` (a fleet, over the network):
//! how a vehicle follows the path it is sent, when it collides, where its
//! sensor faces, and what a photo really shows.

use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};

use crate::photo::{self, Photo};
use crate::World;

/// Moves the vehicle along `path` (its first point is the current
/// position) by at most `budget` metres; returns the distance travelled.
/// The heading follows the direction of travel, except that a segment
/// pointing backwards is driven in reverse (the vehicle keeps facing the
/// other way).
pub fn advance<const D: usize>(pose: &mut Vector<D>, heading: &mut f64, path: &[Vector<D>], budget: f64) -> f64 {
    advance_along(pose, heading, path, budget).0
}

/// [`advance`], also returning the index in `path` of the first waypoint
/// not yet reached (`path.len()` once at its end).
fn advance_along<const D: usize>(
    pose: &mut Vector<D>,
    heading: &mut f64,
    path: &[Vector<D>],
    mut budget: f64,
) -> (f64, usize) {
    let mut travelled = 0.0;
    let mut i = 1;
    while budget > 1e-9 && i < path.len() {
        let seg = path[i] - *pose;
        let len = seg.norm();
        if len <= budget {
            *pose = path[i];
            budget -= len;
            travelled += len;
            i += 1;
        } else {
            *pose += seg * (budget / len);
            travelled += budget;
            budget = 0.0;
        }
        if len > 1e-9 {
            let along = seg[1].atan2(seg[0]);
            *heading = if (along - *heading).cos() < 0.0 { along + std::f64::consts::PI } else { along };
        }
    }
    (travelled, i)
}

/// One simulated vehicle: its pose, what it did, where it went.
#[derive(Debug, Clone)]
pub struct SimVehicle<const D: usize> {
    /// Position.
    pub pose: Vector<D>,
    /// Heading, rad.
    pub heading: f64,
    /// The last tick's displacement while moving (`None`: standing).
    pub travel: Option<Vector<D>>,
    /// Distance travelled, m.
    pub path_length: f64,
    /// Ticks spent inside a true obstacle or the target.
    pub collisions: usize,
    /// Positions, in order.
    pub trajectory: Vec<Vector<D>>,
    /// Photo viewpoints and where they looked.
    pub viewpoints: Vec<(Vector<D>, Vector<D>)>,
    /// The waypoints of its goal still ahead (the robot-side contract's
    /// motion goal), in order.
    pub route: Vec<Vector<D>>,
    /// Where its sensor and camera face when it stands.
    pub face: Option<Vector<D>>,
}

/// Where a vehicle is with its goal ([`SimVehicle::follow`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RouteState {
    /// Its goal was to hold, or it has none.
    Holding,
    /// Waypoints are still ahead.
    Moving,
    /// It reached its goal's last waypoint.
    Arrived,
}

impl<const D: usize> SimVehicle<D> {
    /// A vehicle standing at `start`, heading 0.
    pub fn new(start: Vector<D>) -> Self {
        SimVehicle {
            pose: start,
            heading: 0.0,
            travel: None,
            path_length: 0.0,
            collisions: 0,
            trajectory: vec![start],
            viewpoints: Vec::new(),
            route: Vec::new(),
            face: None,
        }
    }

    /// Takes a new goal: `route` to follow from where it is (empty: hold),
    /// then face `face` (`None`: keep facing as before).
    pub fn set_goal(&mut self, route: Vec<Vector<D>>, face: Option<Vector<D>>) {
        self.route = route;
        if face.is_some() {
            self.face = face;
        }
    }

    /// Follows its route for one tick of `budget` metres, dropping the
    /// waypoints it reaches; returns where it is with the route and
    /// whether it now stands in a true obstacle or the target (counted).
    pub fn follow(&mut self, world: &World<D>, budget: f64) -> (RouteState, bool) {
        if self.route.is_empty() {
            self.stop();
            self.trajectory.push(self.pose);
            return (RouteState::Holding, false);
        }
        let mut path = Vec::with_capacity(self.route.len() + 1);
        path.push(self.pose);
        path.extend_from_slice(&self.route);
        let start = self.pose;
        let (travelled, next) = advance_along(&mut self.pose, &mut self.heading, &path, budget);
        let collided = self.moved(world, start, travelled);
        self.route.drain(..next.saturating_sub(1).min(self.route.len()));
        let state = if self.route.is_empty() { RouteState::Arrived } else { RouteState::Moving };
        (state, collided)
    }

    /// The length of the route still ahead, m.
    pub fn remaining(&self) -> f64 {
        let mut at = self.pose;
        let mut total = 0.0;
        for w in &self.route {
            total += (w - at).norm();
            at = *w;
        }
        total
    }

    /// Where the depth sensor faces: the direction of travel while moving
    /// (so the robot sees what is ahead of it), `look_at` otherwise (a
    /// vehicle given goals passes its `face`).
    pub fn sensor_forward(&self, look_at: &Vector<D>) -> Vector<D> {
        self.travel.unwrap_or(look_at - self.pose)
    }

    /// Follows `path` for one tick of `budget` metres; returns whether the
    /// vehicle now stands in a true obstacle or the target (counted).
    pub fn drive(&mut self, world: &World<D>, path: &[Vector<D>], budget: f64) -> bool {
        let start = self.pose;
        let travelled = advance(&mut self.pose, &mut self.heading, path, budget);
        self.moved(world, start, travelled)
    }

    /// Books a move from `start` to where it is now.
    fn moved(&mut self, world: &World<D>, start: Vector<D>, travelled: f64) -> bool {
        self.path_length += travelled;
        self.travel = ((self.pose - start).norm() > 1e-6).then(|| self.pose - start);
        self.trajectory.push(self.pose);
        let collided = world.truth.state(&self.pose) == CellState::Occupied || world.inside_target(&self.pose);
        if collided {
            self.collisions += 1;
        }
        collided
    }

    /// Stands still this tick (turning to the target, or photographing).
    pub fn stop(&mut self) {
        self.travel = None;
    }
}

/// What a photo really shows (ground truth), judged against what earlier
/// photos showed.
#[derive(Debug, Clone)]
pub struct Shot {
    /// Target points it shows.
    pub captured: Vec<usize>,
    /// Of those, points no earlier photo showed.
    pub new_points: usize,
    /// Of those it shows, points another robot had already photographed.
    pub already_by_others: usize,
}

/// The judge: which target points some photo shows, and whose photo
/// showed each first.
#[derive(Debug, Clone)]
pub struct Judge {
    covered_by: Vec<Option<usize>>,
}

impl Judge {
    /// Nothing photographed yet, for a target of `points` points.
    pub fn new(points: usize) -> Self {
        Judge { covered_by: vec![None; points] }
    }

    /// Judges the photo robot `robot` takes from `vehicle`'s pose looking
    /// at `look_at`, records it, and notes the viewpoint on the vehicle.
    pub fn photograph<const D: usize>(
        &mut self,
        world: &World<D>,
        robot: usize,
        vehicle: &mut SimVehicle<D>,
        look_at: &Vector<D>,
    ) -> Shot {
        vehicle.stop();
        let captured = world.captured_points(&vehicle.pose, look_at);
        let new_points = captured.iter().filter(|&&j| self.covered_by[j].is_none()).count();
        let already_by_others = captured.iter().filter(|&&j| self.covered_by[j].is_some_and(|o| o != robot)).count();
        for &j in &captured {
            self.covered_by[j].get_or_insert(robot);
        }
        vehicle.viewpoints.push((vehicle.pose, *look_at));
        Shot { captured, new_points, already_by_others }
    }

    /// The fraction of target points some photo shows.
    pub fn coverage(&self) -> f64 {
        self.covered_by.iter().filter(|c| c.is_some()).count() as f64 / self.covered_by.len().max(1) as f64
    }

    /// Per target point, whether some photo shows it.
    pub fn covered(&self) -> Vec<bool> {
        self.covered_by.iter().map(|c| c.is_some()).collect()
    }
}

/// Renders the photo a camera at `from` looking at `look_at` takes, at the
/// size reports use (480 x 270 in 2D, 480 x 360 in 3D).
pub fn report_photo<const D: usize>(world: &World<D>, from: &Vector<D>, look_at: &Vector<D>) -> Photo {
    let (w, h) = if D == 2 { (480, 270) } else { (480, 360) };
    photo::render(world, from, look_at, &world.mission.spec.camera.fov_deg, w, h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use bestshot_core::math::Vector;

    #[test]
    fn advancing_along_a_route_reports_the_next_waypoint_not_reached() {
        let path = [Vector::<2>::new(0.0, 0.0), Vector::<2>::new(3.0, 0.0), Vector::<2>::new(3.0, 4.0)];
        let (mut pose, mut heading) = (path[0], 0.0);
        // 2 m: short of the first waypoint.
        let (d, next) = advance_along(&mut pose, &mut heading, &path, 2.0);
        assert!((d - 2.0).abs() < 1e-12 && next == 1 && (pose - Vector::<2>::new(2.0, 0.0)).norm() < 1e-12);
        // 1 m more from the start of a fresh path: exactly on it, so it is reached.
        let path2 = [pose, path[1], path[2]];
        let (_, next) = advance_along(&mut pose, &mut heading, &path2, 1.0);
        assert_eq!(next, 2);
        // Past the end: stops there, every waypoint reached, heading up the last segment.
        let path3 = [pose, path[2]];
        let (d, next) = advance_along(&mut pose, &mut heading, &path3, 10.0);
        assert!((d - 4.0).abs() < 1e-12 && next == 2 && pose == path[2]);
        assert!((heading - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }
}
