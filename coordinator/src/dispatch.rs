//! The coordinator's state machine, without I/O: what it knows of each
//! agent, which regions are done, and the assignments to publish after each
//! fleet event ([`Dispatcher`]). `bestshot coordinator` feeds it the events
//! and publishes what it returns, in order.
//!
//! - An agent's state brings its position, its photos and the regions it
//!   finished (a grow-only set, so a restarted coordinator learns what is
//!   done from the agents).
//! - Whenever an agent has no region (it joined, finished one, its region
//!   closed, or a peer was lost), the open regions are matched jointly
//!   ([`crate::assign_weighted`]) to it and to every agent that has not yet taken a
//!   photo in the region it holds, so a late joiner can take over a region
//!   a peer is still driving to from afar.
//! - A holder's own region costs it [`KEEP`] times its travel cost in
//!   every matching, so a region changes hands only for a clearly nearer
//!   agent (two agents about as near do not swap it back and forth as they
//!   move: they did, eight times in 1.5 s in one campus run).
//! - A lost agent's region is open again.
//! - An agent that holds a region and neither moves [`STALL_MOVE_M`] nor
//!   takes a photo for [`STALL_S`] of its mission time has stalled: it is
//!   told to stand by (released first), and its region goes back into the
//!   matching. It may get a region again once it moves.
//! - A coordinator that starts in a running fleet (it was restarted) must
//!   not give out a region before it knows who holds it. So every
//!   coordinator first listens for [`LISTEN_S`] ([`Dispatcher::listen`]):
//!   every agent whose liveliness token it sees meanwhile
//!   ([`Dispatcher::on_alive`]) is waited for until it has reported its
//!   state or was lost (a hung agent's token goes with its lease; at most
//!   [`AWAIT_MAX_S`]). It adopts what each agent reports it holds, and
//!   continues above the highest epoch. One that later hears an epoch
//!   above its own from an agent it did not know listens for [`SETTLE_S`].
//! - Assignments carry an increasing epoch, and they are returned in an
//!   order that never lets two agents hold one region, if each agent
//!   applies them in order: a region is given only after its holder was
//!   moved off it (a cycle of swaps is broken by releasing one agent
//!   first).

use std::collections::{BTreeMap, BTreeSet};

use bestshot_core::math::Vector;
use bestshot_proto::keys::Name;
use bestshot_proto::{AgentState, Assignment};
use tracing::info;

use crate::{assign_weighted, Region};

/// See the module documentation.
pub const STALL_S: f64 = 20.0;
/// See [`STALL_S`].
pub const STALL_MOVE_M: f64 = 1.0;
/// A holder's cost for the region it holds is scaled by this in every
/// matching: another agent takes the region over only if it is at least
/// 1 / KEEP - 1 = 25 % cheaper, so two agents about as near do not swap it
/// back and forth as they move.
pub const KEEP: f64 = 0.8;
/// How long a starting coordinator listens for the fleet's tokens and
/// states before it assigns anything, s (the tokens of a running fleet
/// arrive within milliseconds on one host).
pub const LISTEN_S: f64 = 1.0;
/// How long a coordinator that hears an unexpected epoch listens to the
/// agents' states before it assigns anything (agents publish their state at
/// every step), s.
pub const SETTLE_S: f64 = 1.5;
/// The longest a restarted coordinator waits for the agents it was told of
/// (see [`Dispatcher::on_alive`]), s: longer than the liveliness lease, so an
/// agent that hangs is lost before this ends.
pub const AWAIT_MAX_S: f64 = 10.0;

/// What the coordinator knows of one agent.
#[derive(Debug, Clone, Default)]
struct Known<const D: usize> {
    /// Its last position; `None` while it is lost.
    position: Option<Vector<D>>,
    /// The region it was last given (or reported, after a restart).
    holds: Option<u32>,
    /// It was told to stand by with nothing to do (not to be told again).
    told_none: bool,
    /// Photos the agent had taken in all when it was given `holds`.
    photos_at_assign: u32,
    photos: u32,
    /// `holds` was learnt from the agent's state (after a restart): its
    /// photos in the region are unknown, so it is not moved.
    restored: bool,
    /// Where and when (its mission time) the agent last made progress:
    /// moved [`STALL_MOVE_M`] or took a photo.
    progress: Option<(Vector<D>, u32, f64)>,
    /// Stalled: gets no region until it moves again.
    stalled: bool,
}

impl<const D: usize> Known<D> {
    /// May the next matching give this agent another region (or take its
    /// region away)? Yes while it has invested no photo in the one it holds.
    fn movable(&self) -> bool {
        self.position.is_some()
            && !self.stalled
            && (self.holds.is_none() || (!self.restored && self.photos == self.photos_at_assign))
    }

    /// Records the agent's state; returns the region it held, and for how
    /// long it made no progress, if it stalled with this state.
    fn observe(&mut self, s: &AgentState) -> Option<(u32, f64)> {
        let here = Vector::<D>::from_fn(|a, _| s.position.get(a).copied().unwrap_or(0.0));
        self.position = Some(here);
        self.photos = s.photos;
        let moved = self.progress.is_none_or(|(p, n, _)| (here - p).norm() >= STALL_MOVE_M || s.photos != n);
        if moved {
            self.progress = Some((here, s.photos, s.time_s));
            if self.stalled {
                info!("{} moves again: it may get a region", s.agent);
                self.stalled = false;
            }
        }
        let stuck_for = self.progress.map_or(0.0, |(_, _, t)| s.time_s - t);
        if !self.stalled && self.holds.is_some() && stuck_for >= STALL_S {
            self.stalled = true;
            return self.holds.map(|r| (r, stuck_for));
        }
        None
    }
}

/// The coordinator's state: see the module documentation.
#[derive(Debug)]
pub struct Dispatcher<const D: usize> {
    regions: Vec<Region<D>>,
    agents: BTreeMap<Name, Known<D>>,
    done: BTreeSet<u32>,
    epoch: u64,
    /// Until when (the caller's clock, s) a coordinator that heard an
    /// unexpected epoch listens.
    settle_until: Option<f64>,
    /// Agents alive at the start that have neither reported nor been lost,
    /// and until when they are waited for.
    awaiting: BTreeSet<Name>,
    await_until: f64,
    /// It waited (or waits) for the fleet's state, and has not yet matched
    /// after that.
    waited: bool,
    /// Within [`Dispatcher::on_states`]: matchings are held back, and
    /// whether one was asked for is noted here, for one at the end.
    batch: Option<bool>,
}

impl<const D: usize> Dispatcher<D> {
    /// A coordinator for `regions` (their ids are their indices).
    pub fn new(regions: Vec<Region<D>>) -> Self {
        Dispatcher {
            regions,
            agents: BTreeMap::new(),
            done: BTreeSet::new(),
            epoch: 0,
            settle_until: None,
            awaiting: BTreeSet::new(),
            await_until: 0.0,
            waited: false,
            batch: None,
        }
    }

    /// Listen from `now_s` on (a coordinator's start): nothing is assigned
    /// for [`LISTEN_S`], nor until every agent seen alive meanwhile has
    /// reported its state or was lost (at most [`AWAIT_MAX_S`]).
    pub fn listen(&mut self, now_s: f64) {
        self.settle_until = Some(now_s + LISTEN_S);
        self.await_until = now_s + AWAIT_MAX_S;
        self.waited = true;
    }

    /// An agent's liveliness token appeared at `now_s`. While the
    /// coordinator listens, an agent it has not heard from is waited for.
    pub fn on_alive(&mut self, who: &Name, now_s: f64) {
        let heard = self.agents.get(who).is_some_and(|k| k.position.is_some());
        if self.settling(now_s) && !heard && self.awaiting.insert(who.clone()) {
            info!("{who} is up: waiting for its state");
        }
    }

    /// The regions.
    pub fn regions(&self) -> &[Region<D>] {
        &self.regions
    }

    /// Who holds which region, as far as the coordinator knows.
    pub fn holdings(&self) -> BTreeMap<Name, Option<u32>> {
        self.agents.iter().map(|(n, k)| (n.clone(), k.holds)).collect()
    }

    /// Whether a restarted coordinator is still listening at `now_s`.
    pub fn settling(&self, now_s: f64) -> bool {
        self.settle_until.is_some_and(|t| now_s < t) || (!self.awaiting.is_empty() && now_s < self.await_until)
    }

    /// The matching to run after an event: if `trigger`, or once when the
    /// settling has just ended.
    fn after(&mut self, trigger: bool, now_s: f64) -> Vec<Assignment> {
        if let Some(asked) = self.batch.as_mut() {
            *asked |= trigger;
            return Vec::new();
        }
        let ended = self.waited && !self.settling(now_s);
        if ended {
            self.waited = false;
            info!("done listening: {} agents known", self.agents.len());
        }
        if trigger || ended {
            self.rematch(now_s)
        } else {
            Vec::new()
        }
    }

    /// An agent's state at `now_s` (the caller's clock, s); returns the
    /// assignments to publish, in order.
    pub fn on_state(&mut self, s: &AgentState, now_s: f64) -> Vec<Assignment> {
        self.done.extend(s.finished.iter().copied());
        self.awaiting.remove(&s.agent);
        if s.assignment_epoch > self.epoch {
            // Assignments from before a restart: continue above them, and
            // let every agent report what it holds first.
            if self.epoch == 0 && !self.waited && !self.settling(now_s) {
                info!("agents report assignments up to epoch {}: rebuilding the fleet's state", s.assignment_epoch);
                self.settle_until = Some(now_s + SETTLE_S);
                self.waited = true;
            }
            self.epoch = s.assignment_epoch;
        }
        let first = !self.agents.contains_key(&s.agent);
        let held_by_others: BTreeSet<u32> =
            self.agents.iter().filter(|(n, _)| **n != s.agent).filter_map(|(_, k)| k.holds).collect();
        let n_regions = self.regions.len();
        let k = self.agents.entry(s.agent.clone()).or_default();
        let stalled = k.observe(s);
        if first && s.assignment_epoch > 0 {
            // Learn what the agent holds from it (a restarted coordinator):
            // kept, never moved, unless another holds it.
            if let Some(r) = s.region.filter(|r| (*r as usize) < n_regions && !held_by_others.contains(r)) {
                info!("{} holds region {r} (from its state)", s.agent);
                k.holds = Some(r);
                k.restored = true;
            }
        }
        if k.holds.is_some_and(|h| self.done.contains(&h)) {
            k.holds = None;
            k.restored = false;
        }
        let mut out = Vec::new();
        if let Some((r, stuck_for)) = stalled {
            // Take the region back first (so no two agents ever hold it),
            // then let the matching give it to someone else.
            self.epoch += 1;
            info!(
                "epoch {}: {} stalled (no progress for {stuck_for:.0} s): released region {r}, which is open again",
                self.epoch, s.agent
            );
            k.holds = None;
            k.told_none = true;
            k.restored = false;
            out.push(Assignment { agent: s.agent.clone(), epoch: self.epoch, region: None });
        }
        let trigger = stalled.is_some() || (k.position.is_some() && k.holds.is_none());
        out.extend(self.after(trigger, now_s));
        out
    }

    /// The states of one lockstep tick, in the order given (the caller's
    /// canonical one), at `now_s`: each is taken in as by
    /// [`Self::on_state`] (a stalled agent's release included), then one
    /// matching runs, as it would after the last of them. So the outcome
    /// depends on the set of states, not on when each one arrived.
    pub fn on_states(&mut self, states: &[AgentState], now_s: f64) -> Vec<Assignment> {
        self.batch = Some(false);
        let mut out: Vec<Assignment> = states.iter().flat_map(|s| self.on_state(s, now_s)).collect();
        let asked = self.batch.take().unwrap_or(false);
        out.extend(self.after(asked, now_s));
        out
    }

    /// An agent's liveliness token went away at `now_s`; returns the
    /// assignments to publish, in order.
    pub fn on_lost(&mut self, who: &Name, now_s: f64) -> Vec<Assignment> {
        self.awaiting.remove(who);
        let mut trigger = false;
        let mut out = Vec::new();
        if let Some(k) = self.agents.get_mut(who) {
            k.position = None;
            k.restored = false;
            // Whatever it is told next (when it comes back) is news to it.
            k.told_none = false;
            if let Some(r) = k.holds.take() {
                // Its lease on the region expired with its token: released
                // on record (the agent, cut off, may not hear it; when it
                // comes back its old epoch is fenced by the next one).
                self.epoch += 1;
                info!("epoch {}: {who} lost: released region {r}, which is open again", self.epoch);
                out.push(Assignment { agent: who.clone(), epoch: self.epoch, region: None });
                trigger = true;
            }
        }
        out.extend(self.after(trigger, now_s));
        out
    }

    /// Time passes without an event (call it now and then): the matching
    /// that follows the end of a wait for the fleet's state.
    pub fn tick(&mut self, now_s: f64) -> Vec<Assignment> {
        self.after(false, now_s)
    }

    /// Matches the open regions, and those held by agents free to move, to
    /// the agents free to move; returns the changes in a safe order.
    fn rematch(&mut self, now_s: f64) -> Vec<Assignment> {
        if self.settling(now_s) {
            return Vec::new();
        }
        let pool: Vec<(&Name, Vector<D>, Option<u32>)> = self
            .agents
            .iter()
            .filter(|(_, k)| k.movable())
            .filter_map(|(n, k)| k.position.map(|p| (n, p, k.holds)))
            .collect();
        let fixed: BTreeSet<u32> = self.agents.values().filter(|k| !k.movable()).filter_map(|k| k.holds).collect();
        let open: Vec<&Region<D>> =
            self.regions.iter().filter(|r| !self.done.contains(&r.id) && !fixed.contains(&r.id)).collect();
        // The joint matching, with the holders' discount.
        let positions: Vec<(usize, Vector<D>)> = pool.iter().enumerate().map(|(i, (_, p, _))| (i, *p)).collect();
        let matched = assign_weighted(&positions, &open, |i, r| if pool[i].2 == Some(r) { KEEP } else { 1.0 });
        let mut changes: Vec<(Name, Option<u32>)> = Vec::new();
        for (i, (name, _, holds)) in pool.iter().enumerate() {
            let choice = matched.iter().find(|m| m.0 == i).map(|m| m.1);
            if choice != *holds || (choice.is_none() && !self.agents[*name].told_none) {
                changes.push(((*name).clone(), choice));
            }
        }
        let mut out = Vec::new();
        while !changes.is_empty() {
            let held_by_another = |r: u32, me: &Name| self.agents.iter().any(|(n, k)| n != me && k.holds == Some(r));
            let next = changes.iter().position(|(n, c)| c.is_none_or(|r| !held_by_another(r, n)));
            let (name, choice, release) = match next {
                Some(at) => {
                    let (n, c) = changes.remove(at);
                    (n, c, false)
                }
                None => (changes[0].0.clone(), None, true),
            };
            self.epoch += 1;
            let epoch = self.epoch;
            let region = choice.map(|r| {
                let region = &self.regions[r as usize];
                bestshot_proto::Region {
                    id: region.id,
                    target_indices: region.points.clone(),
                    centroid: region.centroid.iter().copied().collect(),
                }
            });
            let k = self.agents.get_mut(&name).expect("in the pool");
            match (choice, k.holds) {
                (Some(r), None) => info!("epoch {epoch}: region {r} to {name}"),
                (Some(r), Some(old)) => info!("epoch {epoch}: region {r} to {name} (instead of {old})"),
                (None, Some(old)) if release => info!("epoch {epoch}: {name} released region {old}"),
                (None, _) => info!("epoch {epoch}: no open region for {name}"),
            }
            k.holds = choice;
            k.restored = false;
            k.told_none = choice.is_none() && !release;
            k.photos_at_assign = k.photos;
            out.push(Assignment { agent: name, epoch, region });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bestshot_proto::Mode;
    use nalgebra::Vector2;
    use proptest::prelude::*;

    /// What happens next in a run of the fleet.
    #[derive(Debug, Clone)]
    enum Event {
        /// Agent `who` reports its state after moving by (dx, dy) for `dt`
        /// seconds, maybe taking a photo, maybe finishing its region.
        State { who: usize, dx: f64, dy: f64, dt: f64, photo: bool, finish: bool },
        /// Agent `who`'s token goes away (it comes back, as a new process,
        /// with its next state).
        Lost { who: usize },
        /// The coordinator restarts (a new one, same regions).
        Restart,
        /// `dt` seconds pass on the coordinator's clock; an agent silent for
        /// longer than the lease is lost (as Zenoh drops a hung process's
        /// token).
        Wait { dt: f64 },
    }

    fn event(n: usize) -> impl Strategy<Value = Event> {
        prop_oneof![
            8 => (0..n, -3.0f64..3.0, -3.0f64..3.0, 0.0f64..12.0, any::<bool>(), prop::bool::weighted(0.15)).prop_map(
                |(who, dx, dy, dt, photo, finish)| Event::State { who, dx, dy, dt, photo, finish }
            ),
            1 => (0..n).prop_map(|who| Event::Lost { who }),
            1 => Just(Event::Restart),
            1 => (0.0f64..2.0).prop_map(|dt| Event::Wait { dt }),
        ]
    }

    /// One agent process as the coordinator sees it through its messages.
    #[derive(Debug, Clone, Default)]
    struct Agent {
        alive: bool,
        position: [f64; 2],
        time_s: f64,
        photos: u32,
        finished: Vec<u32>,
        epoch: u64,
        region: Option<u32>,
        /// When (the coordinator's clock) it last published its state.
        heard_at: f64,
    }

    /// The liveliness lease, s (the fleet's Zenoh configuration).
    const LEASE_S: f64 = 3.0;

    fn regions(spots: &[(f64, f64, usize)]) -> Vec<Region<2>> {
        spots
            .iter()
            .enumerate()
            .map(|(i, &(x, y, n))| Region {
                id: i as u32,
                points: (0..n as u32).collect(),
                centroid: Vector2::new(x, y),
                viewpoint: Vector2::new(x, y - 5.0),
            })
            .collect()
    }

    fn name(k: usize) -> Name {
        Name::new("agent", &format!("r{k}")).unwrap()
    }

    /// The agents apply `out` in order; checks each assignment against
    /// what its agent applied, and the holdings after each one.
    fn apply(
        out: &[Assignment],
        agents: &mut [Agent],
        regions: &[Region<2>],
        last_epoch: &mut u64,
    ) -> Result<(), TestCaseError> {
        for a in out {
            prop_assert!(a.epoch > *last_epoch, "epochs go back: {out:?}");
            *last_epoch = a.epoch;
            let k: usize = a.agent.as_str()[1..].parse().unwrap();
            let agent = &mut agents[k];
            if !agent.alive {
                // The release of a lost agent's region, on record only.
                prop_assert!(a.region.is_none(), "a region for lost {}", a.agent);
                continue;
            }
            prop_assert!(a.epoch > agent.epoch, "{} would ignore epoch {} (has {})", a.agent, a.epoch, agent.epoch);
            agent.epoch = a.epoch;
            agent.region = a.region.as_ref().map(|r| r.id);
            if let Some(r) = &a.region {
                prop_assert_eq!(&r.target_indices, &regions[r.id as usize].points);
            }
            let mut held = BTreeSet::new();
            for (j, b) in agents.iter().enumerate() {
                if let Some(r) = b.region.filter(|_| b.alive) {
                    prop_assert!(held.insert(r), "region {r} held twice (r{j} too) after {a:?}");
                }
            }
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]
        /// Whatever the agents do (move, stall, finish, vanish and return)
        /// and however often the coordinator restarts: every assignment is
        /// newer than what its agent applied, no region is ever held by two
        /// live agents, and an agent left idle right after its own state
        /// means every region is done or held.
        #[test]
        fn assignments_stay_one_to_one_and_nobody_idles_beside_open_work(
            n in 1usize..5,
            spots in prop::collection::vec((0.0f64..60.0, 0.0f64..60.0, 1usize..40), 1..6),
            events in (1usize..5).prop_flat_map(|n| prop::collection::vec(event(n), 1..80)),
        ) {
            let events: Vec<Event> = events.into_iter().filter(|e| match e {
                Event::State { who, .. } | Event::Lost { who } => *who < n,
                _ => true,
            }).collect();
            let regions = regions(&spots);
            let mut coordinator = Dispatcher::new(regions.clone());
            coordinator.listen(0.0);
            let mut agents: Vec<Agent> = (0..n).map(|k| Agent {
                alive: true,
                position: [10.0 * k as f64, 0.0],
                ..Agent::default()
            }).collect();
            for k in 0..n {
                coordinator.on_alive(&name(k), 0.0);
            }
            let mut now = 0.0;
            let mut last_epoch = 0u64;
            for e in events {
                let (out, reporter) = match e {
                    Event::State { who, dx, dy, dt, photo, finish } => {
                        let a = &mut agents[who];
                        if !a.alive {
                            // A new process: nothing held, nothing applied.
                            *a = Agent { alive: true, position: a.position, time_s: a.time_s, ..Agent::default() };
                        }
                        a.heard_at = now;
                        a.position[0] += dx;
                        a.position[1] += dy;
                        a.time_s += dt;
                        if let Some(r) = a.region {
                            if photo {
                                a.photos += 1;
                            }
                            if finish && !a.finished.contains(&r) {
                                a.finished.push(r);
                            }
                        }
                        let s = AgentState {
                            agent: name(who),
                            seq: 0,
                            time_s: a.time_s,
                            position: a.position.to_vec(),
                            heading: 0.0,
                            mode: Mode::Moving,
                            region: a.region,
                            photos: a.photos,
                            path_length_m: 0.0,
                            finished: a.finished.clone(),
                            assignment_epoch: a.epoch,
                            frame: 0,
                            note: String::new(),
                            map_seq: 0,
                            heard: Vec::new(),
                            link: Default::default(),
                        };
                        (coordinator.on_state(&s, now), Some(who))
                    }
                    Event::Lost { who } => {
                        agents[who].alive = false;
                        agents[who].region = None;
                        (coordinator.on_lost(&name(who), now), None)
                    }
                    Event::Restart => {
                        // The new one learns who is up from their tokens.
                        coordinator = Dispatcher::new(regions.clone());
                        coordinator.listen(now);
                        for k in (0..n).filter(|&k| agents[k].alive) {
                            coordinator.on_alive(&name(k), now);
                        }
                        last_epoch = 0;
                        (Vec::new(), None)
                    }
                    Event::Wait { dt } => {
                        now += dt;
                        let out = coordinator.tick(now);
                        apply(&out, &mut agents, &regions, &mut last_epoch)?;
                        for k in 0..n {
                            if agents[k].alive && now - agents[k].heard_at > LEASE_S {
                                agents[k].alive = false;
                                agents[k].region = None;
                                let out = coordinator.on_lost(&name(k), now);
                                apply(&out, &mut agents, &regions, &mut last_epoch)?;
                            }
                        }
                        (Vec::new(), None)
                    }
                };
                apply(&out, &mut agents, &regions, &mut last_epoch)?;
                if let Some(who) = reporter {
                    let k = &coordinator.agents[&name(who)];
                    if !coordinator.settling(now) && !k.stalled && k.holds.is_none() {
                        let held: BTreeSet<u32> = coordinator.agents.values().filter_map(|k| k.holds).collect();
                        let idle_beside = regions.iter().find(|r| !coordinator.done.contains(&r.id) && !held.contains(&r.id));
                        prop_assert!(idle_beside.is_none(), "r{who} idle while region {:?} is open", idle_beside.map(|r| r.id));
                    }
                    // What the coordinator thinks the agent holds, it holds.
                    prop_assert!(k.holds.is_none() || k.holds == agents[who].region, "r{who}: {:?} vs {:?}", k.holds, agents[who].region);
                }
            }
        }
    }
}

#[cfg(test)]
mod cases {
    use super::*;
    use bestshot_proto::Mode;
    use nalgebra::Vector2;

    fn state(agent: &str, t: f64, x: f64, region: Option<u32>, epoch: u64) -> AgentState {
        AgentState {
            agent: Name::new("agent", agent).unwrap(),
            seq: 0,
            time_s: t,
            position: vec![x, 0.0],
            heading: 0.0,
            mode: Mode::Moving,
            region,
            photos: 0,
            path_length_m: 0.0,
            finished: Vec::new(),
            assignment_epoch: epoch,
            frame: 0,
            note: String::new(),
            map_seq: 0,
            heard: Vec::new(),
            link: Default::default(),
        }
    }

    fn one_region() -> Vec<Region<2>> {
        let c = Vector2::new(0.0, 10.0);
        vec![Region { id: 0, points: vec![0, 1, 2], centroid: c, viewpoint: c }]
    }

    #[test]
    fn a_lockstep_tick_of_states_gives_one_matching_whatever_their_order() {
        // r0 is near the one region, r1 far; r1's state may arrive first.
        let (near, far) = (state("r0", 0.0, 0.0, None, 0), state("r1", 0.0, 30.0, None, 0));
        let one = Dispatcher::new(one_region()).on_states(&[near.clone(), far.clone()], 0.0);
        let other = Dispatcher::new(one_region()).on_states(&[far.clone(), near.clone()], 0.0);
        assert_eq!(one, other);
        let given: Vec<_> = one.iter().filter(|a| a.region.is_some()).map(|a| a.agent.as_str()).collect();
        assert_eq!(given, ["r0"], "{one:?}");
        // One at a time, the first to speak is given the region, and it
        // moves when the nearer one speaks: the arrival order shows.
        let mut d = Dispatcher::new(one_region());
        let first = d.on_state(&far, 0.0);
        assert_eq!(first.iter().find(|a| a.region.is_some()).map(|a| a.agent.as_str()), Some("r1"));
    }

    #[test]
    fn a_restarted_coordinator_waits_for_the_holder_before_giving_its_region() {
        let mut first = Dispatcher::new(one_region());
        let given = first.on_state(&state("r1", 0.0, 0.0, None, 0), 0.0);
        assert_eq!(given.len(), 1);
        assert_eq!(given[0].region.as_ref().map(|r| r.id), Some(0));
        // Restarted; r0 and r1 are up; r0 (holding nothing) speaks first.
        let mut again = Dispatcher::new(one_region());
        again.listen(10.0);
        for who in ["r0", "r1"] {
            again.on_alive(&Name::new("a", who).unwrap(), 10.0);
        }
        assert!(again.on_state(&state("r0", 1.0, 0.0, None, 0), 10.1).is_empty());
        // Past the listening time, still waiting for r1.
        assert!(again.on_state(&state("r0", 2.0, 0.0, None, 0), 10.0 + LISTEN_S + 0.5).is_empty());
        // r1 reports its holding: it keeps it, r0 is told there is nothing.
        let out = again.on_state(&state("r1", 1.0, 0.0, Some(0), 1), 10.2);
        assert_eq!(again.holdings()[&Name::new("a", "r1").unwrap()], Some(0));
        assert!(out.iter().all(|a| a.agent.as_str() == "r0" && a.region.is_none() && a.epoch > 1), "{out:?}");
    }

    #[test]
    fn a_holder_keeps_its_region_unless_another_is_much_nearer() {
        let mut d = Dispatcher::new(one_region());
        assert_eq!(d.on_state(&state("r0", 0.0, 10.0, None, 0), 0.0).len(), 1);
        // r1 joins a little nearer to the region (9.5 m against 10): r0
        // keeps it, r1 is told there is nothing, and it stays so as both
        // move about.
        let out = d.on_state(&state("r1", 0.0, 9.5, None, 0), 0.1);
        assert!(out.iter().all(|a| a.agent.as_str() == "r1" && a.region.is_none()), "{out:?}");
        for step in 1..10 {
            let t = f64::from(step);
            let wobble = if step % 2 == 0 { 0.3 } else { -0.3 };
            assert!(d.on_state(&state("r0", t, 10.0 + wobble, Some(0), 1), t).is_empty());
            assert!(d.on_state(&state("r1", t, 9.5 - wobble, None, 2), t).is_empty());
        }
        // Much nearer (2 m against 10): the region goes over, r0 released
        // first.
        let out = d.on_state(&state("r1", 10.0, 2.0, None, 2), 10.0);
        let got: Vec<(&str, Option<u32>)> =
            out.iter().map(|a| (a.agent.as_str(), a.region.as_ref().map(|r| r.id))).collect();
        assert_eq!(got, [("r0", None), ("r1", Some(0))]);
    }

    #[test]
    fn a_holder_that_makes_no_progress_is_released_and_its_region_goes_on() {
        let mut d = Dispatcher::new(one_region());
        assert_eq!(d.on_state(&state("r0", 0.0, 0.0, None, 0), 0.0).len(), 1, "no listening unless asked");
        assert_eq!(d.on_state(&state("r1", 0.0, 50.0, None, 0), 0.0).len(), 1); // nothing for r1
        assert!(d.on_state(&state("r0", STALL_S - 1.0, 0.5, Some(0), 1), 1.0).is_empty());
        let out = d.on_state(&state("r0", STALL_S + 0.5, 0.5, Some(0), 1), 2.0);
        let got: Vec<(&str, Option<u32>)> =
            out.iter().map(|a| (a.agent.as_str(), a.region.as_ref().map(|r| r.id))).collect();
        assert_eq!(got, [("r0", None), ("r1", Some(0))]);
        // It moves again and may be given work: the region is nearer to it
        // than to r1, which has taken no photo there yet, so it goes back
        // (r1 is moved off it first).
        let out = d.on_state(&state("r0", STALL_S + 2.0, 5.0, None, 3), 3.0);
        let got: Vec<(&str, Option<u32>)> =
            out.iter().map(|a| (a.agent.as_str(), a.region.as_ref().map(|r| r.id))).collect();
        assert_eq!(got, [("r1", None), ("r0", Some(0))]);
    }
}
