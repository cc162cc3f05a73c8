//! Particle swarm optimization of the viewpoint (Sec. IV-D).
//!
//! Each particle `i` has a position `p_i` (a candidate viewpoint), a
//! velocity `v_i`, and remembers its personal best `b_i`; the swarm shares
//! its global best `g`. One step is the paper's update, with `r_1`, `r_2`
//! drawn fresh from `[0, 1)` for every particle at every step:
//!
//! ```text
//! v_i(t+1) = w v_i(t) + r_1 c_1 (b_i(t) - p_i(t)) + r_2 c_2 (g(t) - p_i(t))
//! p_i(t+1) = p_i(t) + v_i(t+1)
//! ```
//!
//! Additions a real robot needs, none of which changes the update itself:
//! velocities are clamped to a fraction of the search box (standard PSO
//! practice against divergence), positions are clamped into the box, and a
//! move into infeasible space (occupied, or unknown if so configured: the
//! caller's `feasible` predicate) is refused: the particle stays and loses
//! its velocity. The swarm persists between map updates: [`Swarm::rescore`]
//! re-evaluates the remembered bests against the new map, so the search is
//! anytime. Candidates are evaluated in parallel (rayon); all random draws
//! happen sequentially from one seeded generator, so a run is deterministic
//! for a given seed whatever the thread count.

use rayon::prelude::*;
use serde::Deserialize;

use crate::error::CoreError;
use crate::math::{check_finite, Vector};
use crate::rng::Rng;

/// PSO parameters.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PsoParams {
    /// Number of particles (the paper uses 20).
    pub particles: usize,
    /// Steps per solve.
    pub iterations: usize,
    /// Inertia `w`, in `[0, 1)`, of the steps a persistent swarm takes
    /// between map updates ([`Swarm::step`]).
    pub w: f64,
    /// Inertia of a full solve ([`Swarm::solve`]: a fresh swarm's search,
    /// and the one-shot solve `pso-study` measures), in `[0, 1)`; 0.7 by
    /// default, as `w`. The paper gives no value for `w`. Measured
    /// (docs/results.md, session 19): a one-shot solve lands nearer the
    /// optimum with 0.6 at equal cost, and most fleet rows get faster, but
    /// two robots on paper-2d seed 1 then stop at 0.972 coverage, below
    /// the fleet test's 0.98, so 0.6 is not the default.
    pub solve_w: f64,
    /// Personal-best weight `c_1 >= 0`.
    pub c1: f64,
    /// Global-best weight `c_2 >= 0`.
    pub c2: f64,
    /// Largest velocity per axis, as a fraction of the search box.
    pub max_velocity: f64,
}

impl Default for PsoParams {
    fn default() -> Self {
        PsoParams { particles: 20, iterations: 30, w: 0.7, solve_w: 0.7, c1: 1.5, c2: 1.5, max_velocity: 0.2 }
    }
}

impl PsoParams {
    /// Checks the paper's constraints (`0 <= w < 1`, `c_1, c_2 >= 0`).
    pub fn validate(&self) -> Result<(), CoreError> {
        if self.particles == 0 || self.particles > 100_000 {
            return Err(CoreError::invalid("pso.particles", format!("{} is not in 1..=100000", self.particles)));
        }
        for (name, w) in [("pso.w", self.w), ("pso.solve_w", self.solve_w)] {
            if !(0.0..1.0).contains(&w) {
                return Err(CoreError::invalid(name, format!("{w} is not in [0, 1)")));
            }
        }
        for (name, v) in [("pso.c1", self.c1), ("pso.c2", self.c2)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(CoreError::invalid(name, format!("{v} is not a non-negative number")));
            }
        }
        if !(self.max_velocity.is_finite() && self.max_velocity > 0.0) {
            return Err(CoreError::invalid("pso.max_velocity", format!("{} is not positive", self.max_velocity)));
        }
        Ok(())
    }
}

/// One particle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Particle<const D: usize> {
    /// Current position `p_i`.
    pub position: Vector<D>,
    /// Current velocity `v_i`.
    pub velocity: Vector<D>,
    /// Personal best `b_i`.
    pub best: Vector<D>,
    /// Score at `b_i`.
    pub best_score: f64,
}

/// Seed particles of a fresh swarm ([`Swarm::anchored`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor<const D: usize> {
    /// The values anchored axes take.
    pub at: Vector<D>,
    /// Which axes are anchored (the others are drawn as usual).
    pub axes: [bool; D],
    /// How many particles, from the first, are anchored.
    pub particles: usize,
}

/// A persistent swarm over a search box.
#[derive(Debug, Clone)]
pub struct Swarm<const D: usize> {
    params: PsoParams,
    lo: Vector<D>,
    hi: Vector<D>,
    particles: Vec<Particle<D>>,
    /// The score at each particle's position, where known: computed with
    /// the objective in use since the last [`Swarm::rescore`] or
    /// [`Swarm::forget_scores`]. A particle that cannot move (its next
    /// position is infeasible) stands where it was scored, and is not
    /// scored again.
    known: Vec<Option<f64>>,
    /// Whether the objective changed since the remembered bests were
    /// scored ([`Swarm::forget_scores`]): a rescore then scores them all.
    stale_bests: bool,
    global: (Vector<D>, f64),
    rng: Rng,
    evaluations: usize,
    score_calls: usize,
}

impl<const D: usize> Swarm<D> {
    /// Scatters the particles uniformly over the feasible part of `[lo, hi]`
    /// and scores them. An axis with `lo == hi` is fixed (the swarm never
    /// moves along it).
    pub fn new(
        params: PsoParams,
        lo: Vector<D>,
        hi: Vector<D>,
        seed: u64,
        feasible: &(dyn Fn(&Vector<D>) -> bool + Sync),
        score: &(dyn Fn(&Vector<D>) -> f64 + Sync),
    ) -> Result<Self, CoreError> {
        Self::anchored(params, lo, hi, seed, None, feasible, score)
    }

    /// As [`Swarm::new`], but the first `anchor.particles` particles take
    /// `anchor.at`'s value on every axis `anchor.axes` marks (seed
    /// particles: for example the paper's look-at orientation, with the
    /// position drawn at random).
    pub fn anchored(
        params: PsoParams,
        lo: Vector<D>,
        hi: Vector<D>,
        seed: u64,
        anchor: Option<Anchor<D>>,
        feasible: &(dyn Fn(&Vector<D>) -> bool + Sync),
        score: &(dyn Fn(&Vector<D>) -> f64 + Sync),
    ) -> Result<Self, CoreError> {
        params.validate()?;
        check_finite("pso.bounds.min", &lo)?;
        check_finite("pso.bounds.max", &hi)?;
        if (0..D).any(|a| hi[a] < lo[a]) || (0..D).all(|a| hi[a] == lo[a]) {
            return Err(CoreError::invalid(
                "pso.bounds",
                "max must not be below min on any axis, and must exceed it on one",
            ));
        }
        let mut rng = Rng::new(seed);
        let mut positions = Vec::with_capacity(params.particles);
        for i in 0..params.particles {
            let mut found = None;
            for _ in 0..10_000 {
                // A fixed axis (equal bounds) draws nothing; an anchored one
                // of an anchored particle takes the anchor's value.
                let p = Vector::<D>::from_fn(|a, _| match &anchor {
                    Some(an) if i < an.particles && an.axes[a] => an.at[a].clamp(lo[a], hi[a]),
                    _ if hi[a] == lo[a] => lo[a],
                    _ => lo[a] + (hi[a] - lo[a]) * rng.next_f64(),
                });
                if feasible(&p) {
                    found = Some(p);
                    break;
                }
            }
            positions.push(
                found.ok_or_else(|| CoreError::invalid("pso.bounds", "no feasible point found in the search box"))?,
            );
        }
        let scores: Vec<f64> = positions.par_iter().map(|p| sanitize(score(p))).collect();
        let particles: Vec<Particle<D>> = positions
            .iter()
            .zip(&scores)
            .map(|(p, s)| Particle { position: *p, velocity: Vector::<D>::zeros(), best: *p, best_score: *s })
            .collect();
        let known = scores.iter().map(|&s| Some(s)).collect();
        let mut swarm = Swarm {
            params,
            lo,
            hi,
            particles,
            known,
            stale_bests: false,
            global: (positions[0], f64::NEG_INFINITY),
            rng,
            evaluations: scores.len(),
            score_calls: scores.len(),
        };
        swarm.refresh_global();
        Ok(swarm)
    }

    /// Redraws the `k` particles with the lowest personal bests at random
    /// feasible points of the box, at rest ("random immigrants"). A swarm
    /// that persists across ticks converges on one basin; a few fresh
    /// particles per tick keep it looking while the robot flies, and the
    /// global best is never lost.
    pub fn renew(
        &mut self,
        k: usize,
        feasible: &(dyn Fn(&Vector<D>) -> bool + Sync),
        score: &(dyn Fn(&Vector<D>) -> f64 + Sync),
    ) {
        let mut order: Vec<usize> = (0..self.particles.len()).collect();
        order.sort_by(|&a, &b| self.particles[a].best_score.total_cmp(&self.particles[b].best_score));
        let (lo, hi) = (self.lo, self.hi);
        let mut fresh = Vec::new();
        for &i in order.iter().take(k.min(self.particles.len().saturating_sub(1))) {
            for _ in 0..100 {
                let x = Vector::<D>::from_fn(|a, _| {
                    if hi[a] == lo[a] {
                        lo[a]
                    } else {
                        lo[a] + (hi[a] - lo[a]) * self.rng.next_f64()
                    }
                });
                if feasible(&x) {
                    fresh.push((i, x));
                    break;
                }
            }
        }
        let scores: Vec<f64> = fresh.par_iter().map(|(_, x)| sanitize(score(x))).collect();
        self.evaluations += scores.len();
        self.score_calls += scores.len();
        for ((i, x), s) in fresh.into_iter().zip(scores) {
            self.particles[i] = Particle { position: x, velocity: Vector::<D>::zeros(), best: x, best_score: s };
            self.known[i] = Some(s);
        }
        self.refresh_global();
    }

    fn refresh_global(&mut self) {
        for p in &self.particles {
            if p.best_score > self.global.1 {
                self.global = (p.best, p.best_score);
            }
        }
    }

    /// One PSO step (the paper's update) for every particle, with inertia
    /// `params.w`.
    pub fn step(&mut self, feasible: &(dyn Fn(&Vector<D>) -> bool + Sync), score: &(dyn Fn(&Vector<D>) -> f64 + Sync)) {
        self.step_with(self.params.w, feasible, score);
    }

    fn step_with(
        &mut self,
        w: f64,
        feasible: &(dyn Fn(&Vector<D>) -> bool + Sync),
        score: &(dyn Fn(&Vector<D>) -> f64 + Sync),
    ) {
        let PsoParams { c1, c2, max_velocity, .. } = self.params;
        let g = self.global.0;
        let span = self.hi - self.lo;
        for (p, known) in self.particles.iter_mut().zip(&mut self.known) {
            let (r1, r2) = (self.rng.next_f64(), self.rng.next_f64());
            let mut v = p.velocity * w + (p.best - p.position) * (r1 * c1) + (g - p.position) * (r2 * c2);
            for a in 0..D {
                let limit = max_velocity * span[a];
                v[a] = v[a].clamp(-limit, limit);
            }
            let mut next = p.position + v;
            for a in 0..D {
                next[a] = next[a].clamp(self.lo[a], self.hi[a]);
            }
            if feasible(&next) {
                p.velocity = next - p.position;
                p.position = next;
                *known = None;
            } else {
                p.velocity = Vector::<D>::zeros();
            }
        }
        // Scored where they moved (or are not known); the same objective
        // at the same point gives the same score.
        let computed: Vec<Option<f64>> = self
            .particles
            .par_iter()
            .zip(&self.known)
            .map(|(p, known)| if known.is_some() { None } else { Some(sanitize(score(&p.position))) })
            .collect();
        self.evaluations += self.particles.len();
        self.score_calls += computed.iter().flatten().count();
        let scores: Vec<f64> = computed
            .iter()
            .zip(&mut self.known)
            .map(|(c, k)| *k.insert(c.or(*k).unwrap_or(f64::NEG_INFINITY)))
            .collect();
        for (p, s) in self.particles.iter_mut().zip(scores) {
            if s > p.best_score {
                p.best = p.position;
                p.best_score = s;
            }
        }
        self.refresh_global();
    }

    /// Runs `params.iterations` steps with inertia `params.solve_w`.
    pub fn solve(
        &mut self,
        feasible: &(dyn Fn(&Vector<D>) -> bool + Sync),
        score: &(dyn Fn(&Vector<D>) -> f64 + Sync),
    ) {
        self.run_steps(self.params.iterations, self.params.solve_w, feasible, score);
    }

    /// Runs `n` steps (as `n` calls of [`Self::step`] would).
    pub fn steps(
        &mut self,
        n: usize,
        feasible: &(dyn Fn(&Vector<D>) -> bool + Sync),
        score: &(dyn Fn(&Vector<D>) -> f64 + Sync),
    ) {
        self.run_steps(n, self.params.w, feasible, score);
    }

    /// `n` steps with inertia `w`, run on a thread of rayon's pool: a
    /// caller outside it (a bench's, an agent's planning thread) would
    /// otherwise hand every step's evaluations to the pool and wait for
    /// them, a wake-up there and back per step. From inside, a step's
    /// evaluations are split with the pool's other threads as they are
    /// free (the paper-3d solve after a photo, both cores: 18.1 to 18.8
    /// -> 17.3 to 17.8 ms; BENCHMARKS.md, session 39). Same scores, same
    /// order: the same swarm.
    fn run_steps(
        &mut self,
        n: usize,
        w: f64,
        feasible: &(dyn Fn(&Vector<D>) -> bool + Sync),
        score: &(dyn Fn(&Vector<D>) -> f64 + Sync),
    ) {
        rayon::scope(|_| {
            for _ in 0..n {
                self.step_with(w, feasible, score);
            }
        });
    }

    /// Re-evaluates every remembered best after the map (or the coverage)
    /// changed; bests that became infeasible are forgotten (their particle
    /// restarts its memory from where it stands).
    pub fn rescore(
        &mut self,
        feasible: &(dyn Fn(&Vector<D>) -> bool + Sync),
        score: &(dyn Fn(&Vector<D>) -> f64 + Sync),
    ) {
        self.rescore_where(&|_| true, feasible, score);
    }

    /// [`Swarm::rescore`] after a change that `touched` says which points
    /// it may have changed the score of (for example, the map's changed
    /// cells within a camera's range of them): the others keep the scores
    /// known for them, with the same result as a full rescore. Feasibility
    /// is checked everywhere.
    pub fn rescore_where(
        &mut self,
        touched: &(dyn Fn(&Vector<D>) -> bool + Sync),
        feasible: &(dyn Fn(&Vector<D>) -> bool + Sync),
        score: &(dyn Fn(&Vector<D>) -> f64 + Sync),
    ) {
        let stale = std::mem::take(&mut self.stale_bests);
        // Per particle: its best's score, its position's (`None` if
        // infeasible: not scored, as before), and the calls made.
        let rescored: Vec<(f64, Option<f64>, usize)> = self
            .particles
            .par_iter()
            .zip(&self.known)
            .map(|(p, known)| {
                let mut calls = 0;
                let best = if !feasible(&p.best) {
                    None
                } else if !stale && p.best_score.is_finite() && !touched(&p.best) {
                    Some(p.best_score)
                } else {
                    calls += 1;
                    Some(sanitize(score(&p.best)))
                };
                // A particle at its best is scored once.
                let here = if p.position == p.best {
                    best.filter(|_| feasible(&p.position))
                } else if !feasible(&p.position) {
                    None
                } else if let Some(k) = known.filter(|_| !touched(&p.position)) {
                    Some(k)
                } else {
                    calls += 1;
                    Some(sanitize(score(&p.position)))
                };
                (best.unwrap_or(f64::NEG_INFINITY), here, calls)
            })
            .collect();
        self.evaluations += 2 * rescored.len();
        self.score_calls += rescored.iter().map(|r| r.2).sum::<usize>();
        for ((p, (best, here, _)), k) in self.particles.iter_mut().zip(rescored).zip(&mut self.known) {
            *k = here;
            let here = here.unwrap_or(f64::NEG_INFINITY);
            if here > best {
                p.best = p.position;
                p.best_score = here;
            } else {
                p.best_score = best;
            }
        }
        self.global.1 = f64::NEG_INFINITY;
        self.refresh_global();
    }

    /// The global best `g` and its score.
    pub fn best(&self) -> (Vector<D>, f64) {
        self.global
    }

    /// The particles.
    pub fn particles(&self) -> &[Particle<D>] {
        &self.particles
    }

    /// How many candidate evaluations the swarm has made: one per
    /// particle per step (its budget), whether its score was computed or,
    /// standing where it was scored, known.
    pub fn evaluations(&self) -> usize {
        self.evaluations
    }

    /// How many times the swarm called its objective.
    pub fn score_calls(&self) -> usize {
        self.score_calls
    }

    /// The objective changed (for example, the point the camera looks at):
    /// no score at a particle's position is known any more. Remembered
    /// bests keep their scores until [`Swarm::rescore`].
    pub fn forget_scores(&mut self) {
        self.known.iter_mut().for_each(|k| *k = None);
        self.stale_bests = true;
    }
}

/// A NaN score (should a caller produce one) ranks below everything.
fn sanitize(s: f64) -> f64 {
    if s.is_nan() {
        f64::NEG_INFINITY
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    fn bowl(p: &Vector2<f64>) -> f64 {
        -((p.x - 3.0).powi(2) + (p.y + 1.0).powi(2))
    }

    #[test]
    fn finds_the_peak_of_a_smooth_function() {
        let mut s =
            Swarm::new(PsoParams::default(), Vector2::new(-10.0, -10.0), Vector2::new(10.0, 10.0), 7, &|_| true, &bowl)
                .unwrap();
        s.solve(&|_| true, &bowl);
        let (g, score) = s.best();
        assert!((g - Vector2::new(3.0, -1.0)).norm() < 0.05, "{g:?} {score}");
        assert_eq!(s.evaluations(), 20 * 31);
    }

    #[test]
    fn same_seed_same_swarm_and_particles_stay_feasible() {
        let feasible = |p: &Vector2<f64>| !(p.x > 0.0 && p.x < 4.0 && p.y > -3.0 && p.y < 1.0);
        let run = |seed| {
            let mut s = Swarm::new(
                PsoParams::default(),
                Vector2::new(-10.0, -10.0),
                Vector2::new(10.0, 10.0),
                seed,
                &feasible,
                &bowl,
            )
            .unwrap();
            for _ in 0..30 {
                s.step(&feasible, &bowl);
                for p in s.particles() {
                    assert!(feasible(&p.position), "{p:?}");
                    assert!(p.position.x.abs() <= 10.0 && p.position.y.abs() <= 10.0);
                }
            }
            s.best()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3).0, run(4).0);
        // The peak (3, -1) is infeasible: the best feasible points hug the box.
        let (g, _) = run(3);
        assert!(!feasible(&Vector2::new(3.0, -1.0)) && feasible(&g));
    }

    /// Positions, velocities, bests and best scores, bit for bit.
    fn state(s: &Swarm<2>) -> Vec<[f64; 7]> {
        s.particles()
            .iter()
            .map(|p| [p.position.x, p.position.y, p.velocity.x, p.velocity.y, p.best.x, p.best.y, p.best_score])
            .collect()
    }

    #[test]
    fn a_particle_that_cannot_move_keeps_its_score_with_the_same_result() {
        // A wall across the bowl: particles bump into it and stand still.
        let feasible = |p: &Vector2<f64>| !(p.x > 1.0 && p.x < 2.0);
        let box_ = (Vector2::new(-10.0, -10.0), Vector2::new(10.0, 10.0));
        let mut kept = Swarm::new(PsoParams::default(), box_.0, box_.1, 5, &feasible, &bowl).unwrap();
        let mut scored = kept.clone();
        for _ in 0..30 {
            kept.step(&feasible, &bowl);
            // Told the objective changed (it did not): everything is scored.
            scored.forget_scores();
            scored.step(&feasible, &bowl);
            assert_eq!(state(&kept), state(&scored));
        }
        assert_eq!(kept.evaluations(), scored.evaluations());
        assert_eq!(scored.score_calls(), scored.evaluations());
        assert!(kept.score_calls() < kept.evaluations(), "{} of {}", kept.score_calls(), kept.evaluations());
    }

    #[test]
    fn a_rescore_where_the_change_reaches_gives_the_full_rescore() {
        let feasible = |p: &Vector2<f64>| !(p.x > 1.0 && p.x < 2.0);
        let box_ = (Vector2::new(-10.0, -10.0), Vector2::new(10.0, 10.0));
        let mut local = Swarm::new(PsoParams::default(), box_.0, box_.1, 9, &feasible, &bowl).unwrap();
        for _ in 0..5 {
            local.step(&feasible, &bowl);
        }
        let mut full = local.clone();
        // The objective changes within 2 of (3, -1) only (a pit there).
        let near = |p: &Vector2<f64>| (p - Vector2::new(3.0, -1.0)).norm() < 2.0;
        let pitted = |p: &Vector2<f64>| bowl(p) - if near(p) { 10.0 } else { 0.0 };
        let calls = local.score_calls();
        local.rescore_where(&near, &feasible, &pitted);
        full.rescore(&feasible, &pitted);
        assert_eq!(state(&local), state(&full));
        assert_eq!(local.best(), full.best());
        assert!(local.score_calls() - calls < 20, "{} calls", local.score_calls() - calls);
        for _ in 0..20 {
            local.step(&feasible, &pitted);
            full.step(&feasible, &pitted);
        }
        assert_eq!(state(&local), state(&full));
        // A rescore that is told too little keeps stale scores: the test
        // above can fail.
        let mut blind = full.clone();
        let shifted = |p: &Vector2<f64>| bowl(p) - 1.0;
        blind.rescore_where(&|_| false, &feasible, &shifted);
        full.rescore(&feasible, &shifted);
        assert_ne!(state(&blind), state(&full));
        // After `forget_scores` every best is scored again.
        let mut told = blind.clone();
        let back = |p: &Vector2<f64>| bowl(p) - 2.0;
        told.forget_scores();
        told.rescore_where(&|_| false, &feasible, &back);
        full.rescore(&feasible, &back);
        assert_eq!(state(&told), state(&full));
    }

    #[test]
    fn rescoring_follows_a_changed_objective() {
        let mut s =
            Swarm::new(PsoParams::default(), Vector2::new(-10.0, -10.0), Vector2::new(10.0, 10.0), 1, &|_| true, &bowl)
                .unwrap();
        s.solve(&|_| true, &bowl);
        let moved = |p: &Vector2<f64>| -((p.x + 5.0).powi(2) + (p.y - 5.0).powi(2));
        s.rescore(&|_| true, &moved);
        s.solve(&|_| true, &moved);
        assert!((s.best().0 - Vector2::new(-5.0, 5.0)).norm() < 0.1, "{:?}", s.best());
    }

    #[test]
    fn a_fixed_axis_stays_put_and_draws_nothing_and_the_anchor_seeds_one_particle() {
        let bowl3 = |p: &nalgebra::Vector3<f64>| bowl(&Vector2::new(p.x, p.y)) - p.z * p.z;
        let lo = nalgebra::Vector3::new(-10.0, -10.0, 0.5);
        let hi = nalgebra::Vector3::new(10.0, 10.0, 0.5);
        let mut s3 = Swarm::new(PsoParams::default(), lo, hi, 7, &|_| true, &bowl3).unwrap();
        s3.solve(&|_| true, &bowl3);
        assert!(s3.particles().iter().all(|p| p.position.z == 0.5 && p.best.z == 0.5));
        // The same random stream as the 2D swarm: the same search.
        let mut s2 =
            Swarm::new(PsoParams::default(), Vector2::new(-10.0, -10.0), Vector2::new(10.0, 10.0), 7, &|_| true, &bowl)
                .unwrap();
        s2.solve(&|_| true, &bowl);
        assert_eq!(s3.best().0.xy(), s2.best().0);
        let free = nalgebra::Vector3::new(10.0, 10.0, 3.0);
        let at = nalgebra::Vector3::new(0.0, 0.0, 2.5);
        let anchor = Anchor { at, axes: [false, false, true], particles: 2 };
        let s = Swarm::anchored(PsoParams::default(), lo, free, 7, Some(anchor), &|_| true, &bowl3).unwrap();
        assert!(s.particles()[..2].iter().all(|p| p.position.z == 2.5));
        assert!(s.particles()[0].position.x != s.particles()[1].position.x);
        assert!(s.particles()[2..].iter().all(|p| p.position.z != 2.5));
        assert!(Swarm::new(PsoParams::default(), lo, lo, 7, &|_| true, &bowl3).is_err());
    }

    /// A broad low hill and a narrow high peak far from it: a converged
    /// swarm stays on the hill; fresh particles each tick find the peak,
    /// and the global best never gets worse.
    #[test]
    fn renewed_particles_find_a_second_basin_and_never_lose_the_best() {
        let hill = |p: &Vector2<f64>| {
            let far = (p - Vector2::new(8.0, 8.0)).norm_squared();
            (-(p - Vector2::new(-5.0, -5.0)).norm_squared() / 50.0).exp() + 2.0 * (-far / 2.0).exp()
        };
        let (lo, hi) = (Vector2::new(-10.0, -10.0), Vector2::new(10.0, 10.0));
        let params = PsoParams::default();
        let mut found = [0, 0];
        for seed in 0..20 {
            for (k, renew) in [0, 2].into_iter().enumerate() {
                let mut s = Swarm::new(params, lo, hi, seed, &|_| true, &hill).unwrap();
                s.solve(&|_| true, &hill);
                // 50 ticks of 3 steps, as the agent runs while it flies.
                for _ in 0..50 {
                    let before = s.best().1;
                    for _ in 0..3 {
                        s.step(&|_| true, &hill);
                    }
                    s.renew(renew, &|_| true, &hill);
                    assert!(s.best().1 >= before);
                    assert!(s
                        .particles()
                        .iter()
                        .all(|p| (0..2).all(|a| p.position[a] >= lo[a] && p.position[a] <= hi[a])));
                }
                found[k] += ((s.best().0 - Vector2::new(8.0, 8.0)).norm() < 1.0) as usize;
            }
        }
        // Without renewal the swarm finds the peak only when its first draw
        // lands near it. (10 and 15 of 20; with the first solve at `solve_w`
        // 0.6, 9 and 14.)
        assert!(found[1] > found[0] && found[1] >= 15, "peak found {found:?} of 20 (without, with renewal)");
    }

    /// A full solve runs its steps with `solve_w`, single steps with `w`:
    /// a solve is the same search as `iterations` steps of a swarm whose `w`
    /// is that `solve_w`, and not the same as steps with the other inertia.
    #[test]
    fn a_solve_steps_with_solve_w_and_a_step_with_w() {
        let (lo, hi) = (Vector2::new(-10.0, -10.0), Vector2::new(10.0, 10.0));
        let params = PsoParams { solve_w: 0.6, ..PsoParams::default() };
        assert_ne!(params.w, params.solve_w);
        let mut solved = Swarm::new(params, lo, hi, 5, &|_| true, &bowl).unwrap();
        solved.solve(&|_| true, &bowl);
        let stepped = |w| {
            let mut s = Swarm::new(PsoParams { w, ..params }, lo, hi, 5, &|_| true, &bowl).unwrap();
            for _ in 0..params.iterations {
                s.step(&|_| true, &bowl);
            }
            s.particles().to_vec()
        };
        assert_eq!(solved.particles(), &stepped(params.solve_w)[..]);
        assert_ne!(solved.particles(), &stepped(params.w)[..]);
    }

    /// `steps(n)` (run on rayon's pool) is `n` calls of `step`.
    #[test]
    fn steps_are_as_many_single_steps() {
        let (lo, hi) = (Vector2::new(-10.0, -10.0), Vector2::new(10.0, 10.0));
        let params = PsoParams::default();
        let mut together = Swarm::new(params, lo, hi, 9, &|_| true, &bowl).unwrap();
        together.steps(7, &|_| true, &bowl);
        let mut one_by_one = Swarm::new(params, lo, hi, 9, &|_| true, &bowl).unwrap();
        for _ in 0..7 {
            one_by_one.step(&|_| true, &bowl);
        }
        assert_eq!(together.particles(), one_by_one.particles());
        assert_eq!(together.best(), one_by_one.best());
        assert_eq!(together.evaluations(), one_by_one.evaluations());
        let untouched = Swarm::new(params, lo, hi, 9, &|_| true, &bowl).unwrap();
        assert_ne!(together.particles(), untouched.particles());
    }

    #[test]
    fn bad_parameters_are_rejected() {
        let bad = PsoParams { w: 1.0, ..PsoParams::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("pso.w"));
        let bad = PsoParams { solve_w: -0.1, ..PsoParams::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("pso.solve_w"));
        let none = Swarm::new(PsoParams::default(), Vector2::zeros(), Vector2::new(1.0, 1.0), 0, &|_| false, &bowl);
        assert!(none.is_err());
    }
}
