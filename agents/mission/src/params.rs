//! The agent's `[mission]` parameters and the coordinator's `[regions]`.

use bestshot_core::aim::AimParams;
use bestshot_core::bayes::LogOddsParams;
use bestshot_core::plan::CollisionParams;
use bestshot_core::pso::PsoParams;
use bestshot_core::CoreError;
use serde::Deserialize;

/// `[mission]`: how an agent searches, moves and photographs.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionParams {
    /// PSO parameters (20 particles by default, as in the paper).
    pub pso: PsoParams,
    /// PSO steps run each control tick (the swarm persists across ticks).
    pub pso_steps_per_tick: usize,
    /// Particles with the lowest personal bests redrawn at random each tick
    /// after the steps (random immigrants: the persistent swarm keeps
    /// looking beyond the basin it converged on while the robot flies).
    pub pso_renew_per_tick: usize,
    /// Keep particles out of never-observed space.
    pub particles_avoid_unknown: bool,
    /// Collision checking for planning.
    pub collision: CollisionParams,
    /// Distance from the chosen viewpoint at which the photo is taken.
    pub arrive_tolerance: f64,
    /// Replan when the best viewpoint moves farther than this from the goal.
    pub replan_distance: f64,
    /// ... or, if more, farther than this fraction of the distance still to
    /// go (a far viewpoint's drift does not replan the whole path).
    pub replan_fraction: f64,
    /// A view is worth a photo only if its `G` is at least this fraction of
    /// the number of target points (the gain is counted in target points).
    pub min_score_fraction: f64,
    /// The job's goal: while a robot (on a region or on the whole target)
    /// believes less than this fraction of the target captured, a view is
    /// worth a photo from `finish_min_score_fraction` on. The paper's
    /// threshold alone leaves scattered remnants (a corner here, a frame's
    /// edge there), each under it; a fleet's splits make more of them.
    pub finish_belief: f64,
    /// The smaller threshold that applies below `finish_belief`, as a
    /// fraction of the target points (at most `min_score_fraction`).
    pub finish_min_score_fraction: f64,
    /// The frontier baseline, which does not score views, stops once its own
    /// coverage belief holds this fraction of the target captured (it would
    /// explore on to the time limit otherwise).
    pub baseline_stop_coverage: f64,
    /// Fresh-seeded PSO solves tried before concluding that no view is
    /// worth a photo.
    pub pso_restarts: usize,
    /// Consecutive planning failures before the viewpoint is given up.
    pub max_plan_failures: usize,
    /// Occupancy map update parameters.
    pub map: LogOddsParams,
    /// After a photo, its coverage enters the belief through a ray pattern
    /// this many times denser per axis than the one candidates are scored
    /// with: the photo shows everything in its frame, not only the sparse
    /// rays' targets.
    pub capture_ray_factor: usize,
    /// Per metre: the swarm prefers nearer views, maximising `G` times
    /// `exp(-travel_discount * travel)` (straight-line travel from where
    /// the robot is when it starts a search). 0, the default, is the
    /// paper's `G` alone. Whether a view is worth a photo, and whether
    /// anything is left, is still judged on `G` alone.
    pub travel_discount: f64,
    /// In a fleet, a robot on a region weighs what a view adds outside its
    /// region by this (1, the default: every point alike, the paper's
    /// gain; docs/results.md, "Weighing the others' parts", measures 0,
    /// 0.25 and 0.5).
    pub fleet_outside_weight: f64,
    /// Metres: with `fleet_outside_weight` below 1, the target points
    /// outside the region within this distance of where the robot starts
    /// a search still count fully (a view across a corner serves two
    /// regions); only farther ones, which an owner nearer to them would
    /// photograph first, count for the weight. 0, the default: every point
    /// outside the region counts for the weight.
    pub fleet_outside_reach: f64,
    /// How far the camera may turn from the look-at direction: the swarm
    /// searches these offsets with the position (`[mission.aim]`).
    pub aim: AimParams,
}

impl Default for MissionParams {
    fn default() -> Self {
        MissionParams {
            pso: PsoParams::default(),
            pso_steps_per_tick: 3,
            pso_renew_per_tick: 2,
            particles_avoid_unknown: false,
            collision: CollisionParams::default(),
            arrive_tolerance: 0.75,
            replan_distance: 1.5,
            replan_fraction: 0.1,
            min_score_fraction: 0.02,
            finish_belief: 0.99,
            finish_min_score_fraction: 0.005,
            baseline_stop_coverage: 0.95,
            pso_restarts: 3,
            max_plan_failures: 3,
            map: LogOddsParams::default(),
            capture_ray_factor: 4,
            aim: AimParams::default(),
            travel_discount: 0.0,
            fleet_outside_weight: 1.0,
            fleet_outside_reach: 0.0,
        }
    }
}

impl MissionParams {
    /// Checks every parameter; errors name the key under `mission.`.
    pub fn validate(&self) -> Result<(), CoreError> {
        let prefixed = |e: CoreError| match e {
            CoreError::Invalid { field, reason } => CoreError::Invalid { field: format!("mission.{field}"), reason },
            other => other,
        };
        self.pso.validate().map_err(prefixed)?;
        self.map.validate().map_err(prefixed)?;
        self.collision.validate().map_err(prefixed)?;
        self.aim.validate().map_err(prefixed)?;
        for (name, v) in
            [("mission.arrive_tolerance", self.arrive_tolerance), ("mission.replan_distance", self.replan_distance)]
        {
            if !(v.is_finite() && v > 0.0) {
                return Err(CoreError::invalid(name, format!("{v} is not positive")));
            }
        }
        if !(self.replan_fraction.is_finite() && (0.0..1.0).contains(&self.replan_fraction)) {
            return Err(CoreError::invalid(
                "mission.replan_fraction",
                format!("{} is not in [0, 1)", self.replan_fraction),
            ));
        }
        if !(self.min_score_fraction.is_finite() && (0.0..=1.0).contains(&self.min_score_fraction)) {
            return Err(CoreError::invalid(
                "mission.min_score_fraction",
                format!("{} is not in [0, 1]", self.min_score_fraction),
            ));
        }
        if self.pso_renew_per_tick >= self.pso.particles {
            return Err(CoreError::invalid(
                "mission.pso_renew_per_tick",
                format!("{} is not fewer than mission.pso.particles = {}", self.pso_renew_per_tick, self.pso.particles),
            ));
        }
        if !(self.finish_belief.is_finite() && (0.0..=1.0).contains(&self.finish_belief)) {
            return Err(CoreError::invalid(
                "mission.finish_belief",
                format!("{} is not in [0, 1]", self.finish_belief),
            ));
        }
        if !(self.finish_min_score_fraction.is_finite()
            && (0.0..=self.min_score_fraction).contains(&self.finish_min_score_fraction))
        {
            return Err(CoreError::invalid(
                "mission.finish_min_score_fraction",
                format!(
                    "{} is not in [0, mission.min_score_fraction = {}]",
                    self.finish_min_score_fraction, self.min_score_fraction
                ),
            ));
        }
        if !(self.fleet_outside_weight.is_finite() && (0.0..=1.0).contains(&self.fleet_outside_weight)) {
            return Err(CoreError::invalid(
                "mission.fleet_outside_weight",
                format!("{} is not in [0, 1]", self.fleet_outside_weight),
            ));
        }
        if !(self.fleet_outside_reach.is_finite() && self.fleet_outside_reach >= 0.0) {
            return Err(CoreError::invalid(
                "mission.fleet_outside_reach",
                format!("{} is not a distance >= 0 (m)", self.fleet_outside_reach),
            ));
        }
        if !(self.baseline_stop_coverage > 0.0 && self.baseline_stop_coverage <= 1.0) {
            return Err(CoreError::invalid(
                "mission.baseline_stop_coverage",
                format!("{} is not in (0, 1]", self.baseline_stop_coverage),
            ));
        }
        if !(self.travel_discount.is_finite() && (0.0..=10.0).contains(&self.travel_discount)) {
            return Err(CoreError::invalid(
                "mission.travel_discount",
                format!("{} is not in [0, 10] (per metre)", self.travel_discount),
            ));
        }
        if self.max_plan_failures == 0 {
            return Err(CoreError::invalid("mission.max_plan_failures", "must be at least 1"));
        }
        if !(1..=16).contains(&self.capture_ray_factor) {
            return Err(CoreError::invalid(
                "mission.capture_ray_factor",
                format!("{} is not in 1..=16", self.capture_ray_factor),
            ));
        }
        Ok(())
    }
}

/// `[regions]`: how the coordinator splits the target among the fleet.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegionParams {
    /// Regions at least (the largest is halved until there are this many).
    pub min_regions: usize,
    /// A region's viewpoint guess stands this fraction of the camera's
    /// range in front of it (the travel cost is measured to it).
    pub standoff: f64,
    /// An agent left with no region helps on a held one, splitting it in
    /// two (the coordinator's rules). Off by default: it did not shorten
    /// the measured missions (docs/results.md, "Helpers that split").
    pub split: bool,
    /// Each half of such a split holds at least this many target points.
    pub split_min_points: usize,
    /// A helper splits a region only if it is at most this much farther
    /// from the half it would take than the region's holder is, m.
    pub split_margin_m: f64,
    /// Before the first assignment, halve regions while that shortens the
    /// fleet's estimated mission (travel plus capture time, from the
    /// robots' starts) by 5 % or more (halves of `split_min_points` or
    /// more). Off by default (docs/results.md, "Regions balanced by
    /// travel plus capture time").
    pub balance: bool,
    /// The robots' cruise speed for that estimate, m/s.
    pub balance_speed_mps: f64,
    /// One photo's stop and shot for that estimate, s.
    pub balance_photo_s: f64,
    /// The balance makes at most this many regions.
    pub balance_max_regions: usize,
}

impl Default for RegionParams {
    fn default() -> Self {
        RegionParams {
            min_regions: 1,
            standoff: 0.4,
            split: false,
            split_min_points: 20,
            split_margin_m: 10.0,
            balance: false,
            balance_speed_mps: 2.0,
            balance_photo_s: 1.0,
            balance_max_regions: 32,
        }
    }
}

impl RegionParams {
    /// Checks the values; errors name the key under `regions.`.
    pub fn validate(&self) -> Result<(), CoreError> {
        if !(1..=1024).contains(&self.min_regions) {
            return Err(CoreError::invalid("regions.min_regions", format!("{} is not in 1..=1024", self.min_regions)));
        }
        if !(self.standoff.is_finite() && self.standoff > 0.0 && self.standoff <= 1.0) {
            return Err(CoreError::invalid("regions.standoff", format!("{} is not in (0, 1]", self.standoff)));
        }
        if self.split_min_points == 0 {
            return Err(CoreError::invalid("regions.split_min_points", "0 is not a number of points (at least 1)"));
        }
        if !(self.balance_speed_mps.is_finite() && self.balance_speed_mps > 0.0) {
            return Err(CoreError::invalid(
                "regions.balance_speed_mps",
                format!("{} is not a speed (finite, above 0)", self.balance_speed_mps),
            ));
        }
        if !(self.balance_photo_s.is_finite() && self.balance_photo_s >= 0.0) {
            return Err(CoreError::invalid(
                "regions.balance_photo_s",
                format!("{} is not a duration (finite, 0 or more)", self.balance_photo_s),
            ));
        }
        if !(1..=1024).contains(&self.balance_max_regions) {
            return Err(CoreError::invalid(
                "regions.balance_max_regions",
                format!("{} is not in 1..=1024", self.balance_max_regions),
            ));
        }
        if !(self.split_margin_m.is_finite() && self.split_margin_m >= 0.0) {
            return Err(CoreError::invalid(
                "regions.split_margin_m",
                format!("{} is not a distance (finite, 0 or more)", self.split_margin_m),
            ));
        }
        Ok(())
    }
}
