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
//! - With splits on ([`Dispatcher::with_splits`], the mission's
//!   `[regions] split`), an agent left with no region while others still
//!   work helps the holder of the largest region it can reach about as
//!   soon as that holder (at most `split_margin_m` farther from the half it
//!   would take: farther, the holder gets there first, and a helper would
//!   cross the site for a remnant): the region is halved
//!   ([`crate::halve`]), the holder keeps the half nearer to it (and its
//!   standing in the matching: it has photos in it), the helper gets the
//!   other. A half holds at least `split_min_points` points. So the
//!   regions become smaller as the work runs out, and only where a second
//!   robot can join. Split regions are named by their place under the region they
//!   came from ([`crate::child_id`]): a restarted coordinator rebuilds the
//!   partition from the ids the agents hold and finished.
//! - With balancing on ([`Dispatcher::with_balance`], the mission's
//!   `[regions] balance`), the first matching of a fresh fleet (no epoch,
//!   nothing held or done) first halves regions while that shortens the
//!   fleet's estimated mission, travel plus capture time, by at least
//!   [`crate::balance::BALANCE_GAIN`] ([`crate::balance::balance`]). The
//!   halves are named as a helper's split's are, so a restarted
//!   coordinator rebuilds them the same way.
//! - Assignments carry an increasing epoch, and they are returned in an
//!   order that never lets two agents hold one region, or a region and a
//!   part of it, if each agent applies them in order: a region is given
//!   only after its holder was moved off it (a cycle of swaps is broken by
//!   releasing one agent first).

use std::collections::{BTreeMap, BTreeSet};

use bestshot_core::math::Vector;
use bestshot_proto::keys::Name;
use bestshot_proto::{AgentState, Assignment};
use tracing::info;

use bestshot_core::target::Target;

use crate::balance::{balance, Workload};
use crate::{assign_weighted, halve, overlaps, parent_id, Region, MAX_BASE_REGIONS};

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
    /// The region it last reported, and the points its belief leaves
    /// uncovered there.
    left: Option<(u32, Vec<u32>)>,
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
        self.left = s.region.map(|r| (r, s.region_left.clone()));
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

/// What the coordinator needs to halve regions.
#[derive(Debug)]
struct Splitter<const D: usize> {
    target: Target<D>,
    standoff: f64,
    min_points: usize,
    /// Helpers split held regions (`[regions] split`), with this margin.
    helpers: Option<f64>,
    /// The first matching balances the partition (`[regions] balance`),
    /// up to this many regions.
    balance: Option<(Workload, usize)>,
}

/// The coordinator's state: see the module documentation.
#[derive(Debug)]
pub struct Dispatcher<const D: usize> {
    /// Every region known: those of the split, and the halves made since.
    regions: BTreeMap<u32, Region<D>>,
    /// The current partition of the target: the regions not split (yet).
    leaves: BTreeSet<u32>,
    /// Changes whenever `leaves` does.
    partition_version: u64,
    splitter: Option<Splitter<D>>,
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
    /// The partition was balanced, or can no longer be (see
    /// [`Self::with_balance`]).
    balanced: bool,
}

impl<const D: usize> Dispatcher<D> {
    /// A coordinator for `regions` (their ids are their indices).
    pub fn new(regions: Vec<Region<D>>) -> Self {
        Dispatcher {
            leaves: regions.iter().map(|r| r.id).collect(),
            regions: regions.into_iter().map(|r| (r.id, r)).collect(),
            partition_version: 0,
            splitter: None,
            agents: BTreeMap::new(),
            done: BTreeSet::new(),
            epoch: 0,
            settle_until: None,
            awaiting: BTreeSet::new(),
            await_until: 0.0,
            waited: false,
            batch: None,
            balanced: false,
        }
    }

    /// Lets helpers split regions (see the module documentation): halves of
    /// at least `min_points` points, with viewpoint guesses `standoff`
    /// metres out, of `target` (the one the regions were split from), for a
    /// helper at most `margin_m` farther from its half than the holder.
    /// Off for more than [`MAX_BASE_REGIONS`] regions.
    pub fn with_splits(self, target: Target<D>, standoff: f64, min_points: usize, margin_m: f64) -> Self {
        self.splitting(target, standoff, min_points, |s| s.helpers = Some(margin_m))
    }

    /// Balances the partition at the first matching of a fresh fleet (see
    /// the module documentation): halves of at least `min_points` points
    /// with viewpoint guesses `standoff` out, of `target`, by `workload`'s
    /// estimate, up to `max_regions` regions. Off for more than
    /// [`MAX_BASE_REGIONS`] regions.
    pub fn with_balance(
        self,
        target: Target<D>,
        standoff: f64,
        min_points: usize,
        workload: Workload,
        max_regions: usize,
    ) -> Self {
        self.splitting(target, standoff, min_points, |s| s.balance = Some((workload, max_regions)))
    }

    fn splitting(
        mut self,
        target: Target<D>,
        standoff: f64,
        min_points: usize,
        set: impl FnOnce(&mut Splitter<D>),
    ) -> Self {
        if self.regions.len() <= MAX_BASE_REGIONS && self.regions.keys().all(|&id| parent_id(id).is_none()) {
            let sp = self.splitter.get_or_insert(Splitter {
                target,
                standoff,
                min_points: min_points.max(1),
                helpers: None,
                balance: None,
            });
            set(sp);
        } else {
            tracing::warn!("{} regions: more than {MAX_BASE_REGIONS}, so none is split", self.regions.len());
        }
        self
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

    /// The current partition: the regions not split, by id.
    pub fn regions(&self) -> Vec<&Region<D>> {
        self.leaves.iter().map(|id| &self.regions[id]).collect()
    }

    /// Changes whenever [`Self::regions`] does (a region was split).
    pub fn partition_version(&self) -> u64 {
        self.partition_version
    }

    /// Whether region `id` is done: it, or a region it was split from, was
    /// finished.
    fn is_done(&self, id: u32) -> bool {
        let mut at = Some(id);
        while let Some(r) = at {
            if self.done.contains(&r) {
                return true;
            }
            at = self.parent(r);
        }
        false
    }

    /// The region `id` was split from. Without splits every region is a
    /// base region (more than [`MAX_BASE_REGIONS`] of them use the bits of
    /// the split's names).
    fn parent(&self, id: u32) -> Option<u32> {
        self.splitter.as_ref().and(parent_id(id))
    }

    /// Whether regions `a` and `b` share points (see [`Self::parent`]).
    fn overlap(&self, a: u32, b: u32) -> bool {
        if self.splitter.is_some() {
            overlaps(a, b)
        } else {
            a == b
        }
    }

    /// Makes region `id` part of the partition if it is one the splits can
    /// make (an id an agent holds or finished, after a restart): splits its
    /// ancestors as needed. Whether it now is one.
    fn learn(&mut self, id: u32) -> bool {
        if self.leaves.contains(&id) {
            return true;
        }
        if self.regions.contains_key(&id) {
            // Split already: the claim is older than the split.
            return false;
        }
        let Some(parent) = self.parent(id) else { return false };
        if !self.learn(parent) {
            return false;
        }
        // Whoever split it checked the halves' size: any split is valid.
        self.split_leaf(parent, 1).is_some() && self.leaves.contains(&id)
    }

    /// Replaces leaf `id` by its halves (each of at least `min_points`);
    /// their ids, or `None` if it cannot be halved.
    fn split_leaf(&mut self, id: u32, min_points: usize) -> Option<[u32; 2]> {
        let sp = self.splitter.as_ref()?;
        let halves = halve(&sp.target, self.regions.get(&id)?, sp.standoff, min_points)?;
        let ids = [halves[0].id, halves[1].id];
        self.leaves.remove(&id);
        for h in halves {
            self.leaves.insert(h.id);
            self.regions.insert(h.id, h);
        }
        self.partition_version += 1;
        Some(ids)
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
        for &f in &s.finished {
            // A finished half tells a restarted coordinator of the split
            // (its sibling may still be open).
            self.learn(f);
            self.done.insert(f);
        }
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
        // Learn what the agent holds from it (a restarted coordinator):
        // kept, never moved, unless another holds it or a part of it.
        let restore = (first && s.assignment_epoch > 0)
            .then_some(s.region)
            .flatten()
            .filter(|&r| self.learn(r) && !held_by_others.iter().any(|&o| self.overlap(o, r)));
        let current = restore.or_else(|| self.agents.get(&s.agent).and_then(|k| k.holds));
        let holds_done = current.is_some_and(|h| self.is_done(h));
        let k = self.agents.entry(s.agent.clone()).or_default();
        let stalled = k.observe(s);
        if let Some(r) = restore {
            info!("{} holds region {r} (from its state)", s.agent);
            k.holds = Some(r);
            k.restored = true;
        }
        if holds_done {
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
        let pool: Vec<(Name, Vector<D>, Option<u32>)> = self
            .agents
            .iter()
            .filter(|(_, k)| k.movable())
            .filter_map(|(n, k)| k.position.map(|p| (n.clone(), p, k.holds)))
            .collect();
        self.balance_once(&pool);
        let fixed: BTreeSet<u32> = self.agents.values().filter(|k| !k.movable()).filter_map(|k| k.holds).collect();
        let open: Vec<&Region<D>> = self
            .leaves
            .iter()
            .filter(|&&id| !self.is_done(id) && !fixed.contains(&id))
            .map(|id| &self.regions[id])
            .collect();
        // The joint matching, with the holders' discount.
        let positions: Vec<(usize, Vector<D>)> = pool.iter().enumerate().map(|(i, (_, p, _))| (i, *p)).collect();
        let matched = assign_weighted(&positions, &open, |i, r| if pool[i].2 == Some(r) { KEEP } else { 1.0 });
        // What each agent with a position will hold: the pool as matched,
        // the others as they are.
        let mut plan: BTreeMap<Name, Option<u32>> = self
            .agents
            .iter()
            .filter(|(_, k)| k.position.is_some() && !k.movable())
            .map(|(n, k)| (n.clone(), k.holds))
            .collect();
        for (i, (name, _, _)) in pool.iter().enumerate() {
            plan.insert(name.clone(), matched.iter().find(|m| m.0 == i).map(|m| m.1));
        }
        // Agents left without a region help: split a held one.
        let kept = self.split_for_helpers(&pool, &mut plan);
        let mut changes: Vec<(Name, Option<u32>)> = Vec::new();
        for (name, choice) in &plan {
            let k = &self.agents[name];
            let in_pool = pool.iter().any(|(n, _, _)| n == name);
            if *choice != k.holds || (in_pool && choice.is_none() && !k.told_none) {
                changes.push((name.clone(), *choice));
            }
        }
        let mut out = Vec::new();
        while !changes.is_empty() {
            let held_by_another = |r: u32, me: &Name| {
                self.agents.iter().any(|(n, k)| n != me && k.holds.is_some_and(|h| self.overlap(h, r)))
            };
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
                let region = &self.regions[&r];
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
            if !kept.contains(&name) || release {
                // A holder moved to the half of its region it is in keeps
                // its photos there: it stays where it is in the matching.
                k.photos_at_assign = k.photos;
            }
            out.push(Assignment { agent: name, epoch, region });
        }
        out
    }

    /// At the first matching of a fresh fleet (no epoch, nothing held or
    /// done) of two agents or more, with balancing on: halves the regions
    /// [`balance`] picks for the agents of `pool`. Once only, and never
    /// after a restart.
    fn balance_once(&mut self, pool: &[(Name, Vector<D>, Option<u32>)]) {
        if self.balanced || pool.is_empty() {
            return;
        }
        if pool.len() < 2 {
            // A lone robot has no one to share with: a split would only
            // reorder its own tour, which its swarm decides anyway.
            self.balanced = true;
            return;
        }
        self.balanced = true;
        let Some((sp, (workload, max_regions))) = self.splitter.as_ref().and_then(|s| Some((s, s.balance?))) else {
            return;
        };
        let fresh = self.epoch == 0 && self.done.is_empty() && self.agents.values().all(|k| k.holds.is_none());
        if !fresh || self.leaves.iter().any(|&id| parent_id(id).is_some()) {
            return;
        }
        let agents: Vec<Vector<D>> = pool.iter().map(|(_, p, _)| *p).collect();
        let leaves: Vec<Region<D>> = self.leaves.iter().map(|id| self.regions[id].clone()).collect();
        let (splits, before, after) =
            balance(&sp.target, &leaves, &agents, &workload, sp.standoff, sp.min_points, max_regions);
        let min_points = sp.min_points;
        for id in &splits {
            if self.split_leaf(*id, min_points).is_none() {
                tracing::warn!("balancing: region {id} could not be halved");
                return;
            }
        }
        let sizes: Vec<usize> = self.leaves.iter().map(|id| self.regions[id].points.len()).collect();
        info!(
            "balanced for {} agents: halved {splits:?}, estimated mission {before:.1} -> {after:.1} s; {} regions: {sizes:?}",
            agents.len(),
            sizes.len()
        );
    }

    /// For each agent `plan` leaves without a region (in name order): the
    /// region another agent will hold with the most points left (by the
    /// holder's belief, each half keeping `min_points` of them), where
    /// the helper is at most `split_margin_m` farther from the half it
    /// would take than the holder is; the holder gets the half nearer to
    /// it, the helper the other. Returns the holders so moved.
    fn split_for_helpers(
        &mut self,
        pool: &[(Name, Vector<D>, Option<u32>)],
        plan: &mut BTreeMap<Name, Option<u32>>,
    ) -> BTreeSet<Name> {
        let mut kept = BTreeSet::new();
        let Some((min_points, margin)) = self.splitter.as_ref().and_then(|s| Some((s.min_points, s.helpers?))) else {
            return kept;
        };
        let helpers: Vec<(Name, Vector<D>)> = pool
            .iter()
            .filter(|(n, _, _)| plan.get(n).is_some_and(|c| c.is_none()))
            .map(|(n, p, _)| (n.clone(), *p))
            .collect();
        for (helper, at) in helpers {
            let mut best: Option<(usize, u32, Name, [Region<D>; 2])> = None;
            for (holder, choice) in plan.iter() {
                let (Some(leaf), Some(pos)) = (*choice, self.agents[holder].position) else { continue };
                if *holder == helper || self.is_done(leaf) {
                    continue;
                }
                let sp = self.splitter.as_ref().expect("checked");
                let Some(mut halves) = halve(&sp.target, &self.regions[&leaf], sp.standoff, min_points) else {
                    continue;
                };
                // What the holder's belief leaves of the region (all of it
                // if it has not reported on this region): each half must
                // keep at least `min_points` of it.
                let left: BTreeSet<u32> = match &self.agents[holder].left {
                    Some((r, left)) if *r == leaf => left.iter().copied().collect(),
                    _ => self.regions[&leaf].points.iter().copied().collect(),
                };
                let left_in = |h: &Region<D>| h.points.iter().filter(|p| left.contains(p)).count();
                if left_in(&halves[0]) < min_points || left_in(&halves[1]) < min_points {
                    continue;
                }
                if (halves[1].viewpoint - pos).norm() < (halves[0].viewpoint - pos).norm() {
                    halves.swap(0, 1);
                }
                let far = &halves[1].viewpoint;
                let reach = (far - at).norm() <= (far - pos).norm() + margin;
                let size = left.len();
                if reach && best.as_ref().is_none_or(|b| size > b.0 || (size == b.0 && leaf < b.1)) {
                    best = Some((size, leaf, holder.clone(), halves));
                }
            }
            let Some((_, leaf, holder, [near, far])) = best else { continue };
            info!(
                "{helper} helps {holder}: region {leaf} ({} points) split into {} ({} points, {holder}) and {} ({} points, {helper})",
                self.regions[&leaf].points.len(),
                near.id,
                near.points.len(),
                far.id,
                far.points.len()
            );
            if self.split_leaf(leaf, min_points).is_none() {
                continue;
            }
            plan.insert(holder.clone(), Some(near.id));
            plan.insert(helper, Some(far.id));
            kept.insert(holder);
        }
        kept
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::split;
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
        /// The points of `region`, as assigned.
        points: Vec<u32>,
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
                points: (0..n as u32).map(|p| 100 * i as u32 + p).collect(),
                centroid: Vector2::new(x, y),
                viewpoint: Vector2::new(x, y - 5.0),
            })
            .collect()
    }

    fn name(k: usize) -> Name {
        Name::new("agent", &format!("r{k}")).unwrap()
    }

    /// The agents apply `out` in order; checks each assignment against
    /// what its agent applied, and the holdings after each one: no two
    /// live agents hold a point (a region, or a region and a part of it).
    /// `points_of` gives a region's points from its id alone.
    fn apply(
        out: &[Assignment],
        agents: &mut [Agent],
        points_of: &dyn Fn(u32) -> Option<Vec<u32>>,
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
            agent.points = a.region.as_ref().map(|r| r.target_indices.clone()).unwrap_or_default();
            if let Some(r) = &a.region {
                prop_assert_eq!(Some(r.target_indices.clone()), points_of(r.id), "region {}", r.id);
            }
            let mut held = BTreeMap::new();
            for (j, b) in agents.iter().enumerate().filter(|(_, b)| b.alive) {
                for &p in &b.points {
                    if let Some(other) = held.insert(p, j) {
                        prop_assert!(false, "point {p} held by r{other} and r{j} after {a:?}");
                    }
                }
            }
        }
        Ok(())
    }

    /// Runs `events` against coordinators made by `fresh` (one at the start
    /// and after each restart), checking the properties of the tests below.
    fn run_fleet(
        n: usize,
        events: Vec<Event>,
        fresh: &dyn Fn() -> Dispatcher<2>,
        points_of: &dyn Fn(u32) -> Option<Vec<u32>>,
    ) -> Result<(), TestCaseError> {
        let events: Vec<Event> = events
            .into_iter()
            .filter(|e| match e {
                Event::State { who, .. } | Event::Lost { who } => *who < n,
                _ => true,
            })
            .collect();
        let mut coordinator = fresh();
        coordinator.listen(0.0);
        let mut agents: Vec<Agent> =
            (0..n).map(|k| Agent { alive: true, position: [10.0 * k as f64, 0.0], ..Agent::default() }).collect();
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
                        // Its photos leave the far half of its region.
                        region_left: a.points[a.points.len().min(a.photos as usize)..].to_vec(),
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
                    coordinator = fresh();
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
                    apply(&out, &mut agents, points_of, &mut last_epoch)?;
                    for k in 0..n {
                        if agents[k].alive && now - agents[k].heard_at > LEASE_S {
                            agents[k].alive = false;
                            agents[k].region = None;
                            let out = coordinator.on_lost(&name(k), now);
                            apply(&out, &mut agents, points_of, &mut last_epoch)?;
                        }
                    }
                    (Vec::new(), None)
                }
            };
            apply(&out, &mut agents, points_of, &mut last_epoch)?;
            if let Some(who) = reporter {
                let k = &coordinator.agents[&name(who)];
                if !coordinator.settling(now) && !k.stalled && k.holds.is_none() {
                    let held: Vec<u32> = coordinator.agents.values().filter_map(|k| k.holds).collect();
                    let idle_beside = coordinator
                        .regions()
                        .into_iter()
                        .find(|r| !coordinator.is_done(r.id) && !held.iter().any(|&h| coordinator.overlap(h, r.id)));
                    prop_assert!(
                        idle_beside.is_none(),
                        "r{who} idle while region {:?} is open",
                        idle_beside.map(|r| r.id)
                    );
                }
                // What the coordinator thinks the agent holds, it holds.
                prop_assert!(
                    k.holds.is_none() || k.holds == agents[who].region,
                    "r{who}: {:?} vs {:?}",
                    k.holds,
                    agents[who].region
                );
            }
        }
        Ok(())
    }

    /// Buildings (squares of side 4 to 20 m, 1 m apart points) at `spots`.
    fn buildings(spots: &[(f64, f64, usize)]) -> Target<2> {
        let polys: Vec<Vec<Vector2<f64>>> = spots
            .iter()
            .enumerate()
            .map(|(i, &(x, y, n))| {
                let (x, y, side) = (x + 100.0 * i as f64, y, 4.0 + (n % 17) as f64);
                vec![
                    Vector2::new(x, y),
                    Vector2::new(x + side, y),
                    Vector2::new(x + side, y + side),
                    Vector2::new(x, y + side),
                ]
            })
            .collect();
        Target::from_polygons(&polys, 1.0).unwrap()
    }

    /// A region's points from its id alone: its base region halved down
    /// the path its id names.
    fn points_by_id(target: &Target<2>, base: &[Region<2>], id: u32) -> Option<Vec<u32>> {
        let mut path = vec![id];
        while let Some(p) = parent_id(*path.last().unwrap()) {
            path.push(p);
        }
        let root = path.pop()?;
        let mut region = base.iter().find(|r| r.id == root)?.clone();
        while let Some(next) = path.pop() {
            region = halve(target, &region, 10.0, 1)?.into_iter().find(|h| h.id == next)?;
        }
        Some(region.points)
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
            let regions = regions(&spots);
            let points_of = |id: u32| regions.get(id as usize).map(|r| r.points.clone());
            run_fleet(n, events, &|| Dispatcher::new(regions.clone()), &points_of)?;
        }

        /// The same with helpers splitting regions (into halves of 3 points
        /// or more): no point is ever held by two live agents, a split
        /// region's points follow from its id (so a restarted coordinator
        /// gives out the same halves), and nobody idles beside open work.
        #[test]
        fn splits_keep_every_point_held_once(
            n in 2usize..5,
            spots in prop::collection::vec((0.0f64..60.0, 0.0f64..60.0, 1usize..40), 1..3),
            events in (2usize..5).prop_flat_map(|n| prop::collection::vec(event(n), 1..80)),
        ) {
            let target = buildings(&spots);
            let base = split(&target, 1, 10.0);
            let fresh = || Dispatcher::new(base.clone()).with_splits(target.clone(), 10.0, 3, 10.0);
            run_fleet(n, events, &fresh, &|id| points_by_id(&target, &base, id))?;
        }

        /// The same with the first partition balanced (and helpers'
        /// splits after it): balancing only ever halves regions before the
        /// first assignment, so the same holds.
        #[test]
        fn balanced_partitions_keep_every_point_held_once(
            n in 2usize..5,
            spots in prop::collection::vec((0.0f64..60.0, 0.0f64..60.0, 1usize..40), 1..3),
            events in (2usize..5).prop_flat_map(|n| prop::collection::vec(event(n), 1..80)),
            helpers in any::<bool>(),
        ) {
            let target = buildings(&spots);
            let base = split(&target, 1, 10.0);
            let work = Workload::new(2.0, 1.0, &[90.0], 10.0);
            let fresh = || {
                let d = Dispatcher::new(base.clone()).with_balance(target.clone(), 10.0, 3, work, 12);
                if helpers { d.with_splits(target.clone(), 10.0, 3, 10.0) } else { d }
            };
            run_fleet(n, events, &fresh, &|id| points_by_id(&target, &base, id))?;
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
            region_left: Vec::new(),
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

    /// A wall from (0, 0) to (40, 0), points 1 m apart: one region (its
    /// south side) and its halves, the west one and the east one.
    fn wall() -> (Target<2>, Vec<Region<2>>) {
        crate::balance::tests::wall(40.0)
    }

    /// Every point of the dispatcher's only region.
    fn base_points(d: &Dispatcher<2>) -> Vec<u32> {
        d.regions()[0].points.clone()
    }

    fn with_photos(mut s: AgentState, photos: u32) -> AgentState {
        s.photos = photos;
        s
    }

    #[test]
    fn a_fresh_fleet_at_both_ends_of_a_long_wall_gets_a_half_each() {
        let (t, base) = wall();
        let work = crate::balance::Workload::new(2.0, 1.0, &[90.0], 10.0);
        let held = |balance: bool| {
            let mut d = Dispatcher::new(base.clone());
            if balance {
                d = d.with_balance(t.clone(), 10.0, 5, work, 8);
            }
            d.listen(0.0);
            let states = [state("r0", 0.0, 2.0, None, 0), state("r1", 0.0, 38.0, None, 0)];
            assert!(d.on_states(&states, 0.5).is_empty(), "still listening");
            let out = d.on_states(&states, LISTEN_S);
            let mut got: Vec<(String, Option<u32>)> =
                out.iter().map(|a| (a.agent.as_str().to_string(), a.region.as_ref().map(|r| r.id))).collect();
            got.sort();
            (got, d.regions().len())
        };
        // Unbalanced, one robot drives to the whole wall (two photos) and
        // the other stands by.
        let (plain, regions) = held(false);
        assert_eq!(regions, 1);
        assert_eq!(plain.iter().filter(|(_, r)| r.is_some()).count(), 1, "{plain:?}");
        // Balanced, each takes the half at its end.
        let (west, east) = (crate::child_id(0, 0).unwrap(), crate::child_id(0, 1).unwrap());
        let (balanced, regions) = held(true);
        assert_eq!(balanced, [("r0".to_string(), Some(west)), ("r1".to_string(), Some(east))]);
        assert_eq!(regions, 2);
    }

    #[test]
    fn a_restarted_coordinator_does_not_balance_a_running_fleet_again() {
        let (t, base) = wall();
        let work = crate::balance::Workload::new(2.0, 1.0, &[90.0], 10.0);
        let mut d = Dispatcher::new(base.clone()).with_balance(t.clone(), 10.0, 5, work, 8);
        d.listen(0.0);
        // r0 holds the whole wall (a coordinator without balancing gave it).
        let states = [state("r0", 0.0, 2.0, Some(0), 1), state("r1", 0.0, 38.0, None, 1)];
        d.on_states(&states, 0.1);
        let out = d.on_states(&states, SETTLE_S + 1.0);
        assert!(out.iter().all(|a| a.agent.as_str() != "r0"), "r0 keeps the wall: {out:?}");
        assert_eq!(d.regions().len(), 1, "not halved under its holder");
    }

    #[test]
    fn a_robot_with_nothing_left_helps_by_splitting_a_held_region() {
        let (t, base) = wall();
        let mut d = Dispatcher::new(base.clone()).with_splits(t.clone(), 10.0, 5, 10.0);
        let r0 = Name::new("a", "r0").unwrap();
        // r0 takes the wall and photographs its west end.
        let given = d.on_state(&state("r0", 0.0, 5.0, None, 0), 0.0);
        assert_eq!(given[0].region.as_ref().map(|r| r.id), Some(0));
        // Its belief leaves the wall east of x = 10.
        let mut working = with_photos(state("r0", 5.0, 5.0, Some(0), 1), 1);
        working.region_left = base[0].points.iter().copied().filter(|&i| t.points[i as usize][0] > 10.0).collect();
        assert!(d.on_state(&working, 5.0).is_empty());
        // r1 turns up near the east end with nothing to do: the wall is
        // halved, r0 keeps the west half it works in, r1 takes the east.
        let out = d.on_state(&state("r1", 5.0, 38.0, None, 0), 5.0);
        let ids: Vec<(String, Option<u32>)> =
            out.iter().map(|a| (a.agent.as_str().to_string(), a.region.as_ref().map(|r| r.id))).collect();
        let (west, east) = (crate::child_id(0, 0).unwrap(), crate::child_id(0, 1).unwrap());
        assert_eq!(ids, [("r0".to_string(), Some(west)), ("r1".to_string(), Some(east))], "{out:?}");
        let points = |k: usize| out[k].region.as_ref().unwrap().target_indices.clone();
        let x = |i: &u32| t.points[*i as usize][0];
        assert!(points(0).iter().all(|i| x(i) <= 20.0) && points(1).iter().all(|i| x(i) >= 20.0));
        assert_eq!(points(0).len() + points(1).len(), base[0].points.len());
        assert_eq!(d.regions().len(), 2);
        // r0 stays invested in its half: a nearer newcomer does not take it.
        assert!(!d.agents[&r0].movable());
        // A restarted coordinator learns the split from the ids alone.
        let mut again = Dispatcher::new(base.clone()).with_splits(t.clone(), 10.0, 5, 10.0);
        again.on_state(&with_photos(state("r1", 6.0, 38.0, Some(east), 3), 0), 6.0);
        let east_again = again.regions().into_iter().find(|r| r.id == east).map(|r| r.points.clone());
        assert_eq!(east_again, Some(points(1)));
        // The other half is open there: a third robot gets it.
        // (It listens first: r1 reported an epoch it did not give.)
        let out = again.on_state(&state("r2", 6.0, 0.0, None, 0), 6.0 + SETTLE_S);
        assert_eq!(
            out.iter().find(|a| a.agent.as_str() == "r2").and_then(|a| a.region.as_ref()).map(|r| r.id),
            Some(west)
        );
    }

    #[test]
    fn a_region_its_holder_believes_nearly_done_is_not_split() {
        let (t, base) = wall();
        let mut d = Dispatcher::new(base.clone()).with_splits(t.clone(), 10.0, 5, 10.0);
        d.on_state(&state("r0", 0.0, 5.0, None, 0), 0.0);
        // Left: 2 points at the east end, fewer than a half's 5.
        let mut working = with_photos(state("r0", 5.0, 5.0, Some(0), 1), 1);
        working.region_left = base[0].points.iter().copied().filter(|&i| t.points[i as usize][0] > 37.5).collect();
        assert_eq!(working.region_left.len(), 2);
        d.on_state(&working, 5.0);
        let out = d.on_state(&state("r1", 5.0, 38.0, None, 0), 5.0);
        assert!(out.iter().all(|a| a.agent.as_str() == "r1" && a.region.is_none()), "{out:?}");
        assert_eq!(d.regions().len(), 1);
    }

    #[test]
    fn a_helper_farther_than_the_holder_from_the_half_does_not_split() {
        let (t, base) = wall();
        let mut d = Dispatcher::new(base).with_splits(t, 10.0, 5, 10.0);
        d.on_state(&state("r0", 0.0, 20.0, None, 0), 0.0);
        let mut working = with_photos(state("r0", 5.0, 20.0, Some(0), 1), 1);
        working.region_left = base_points(&d);
        d.on_state(&working, 5.0);
        // r1 is 100 m west of the wall: r0 reaches either half first.
        let out = d.on_state(&state("r1", 5.0, -100.0, None, 0), 5.0);
        assert!(out.iter().all(|a| a.agent.as_str() == "r1" && a.region.is_none()), "{out:?}");
        assert_eq!(d.regions().len(), 1);
    }

    #[test]
    fn without_splits_more_than_256_regions_are_all_their_own() {
        // Ids above 255 name base regions here, not halves of region id & 255.
        let regions: Vec<Region<2>> = (0..301u32)
            .map(|id| {
                let at = match id {
                    44 => Vector2::new(0.0, 0.0),
                    300 => Vector2::new(50.0, 0.0),
                    _ => Vector2::new(1000.0, 1000.0),
                };
                Region { id, points: vec![id], centroid: at, viewpoint: at }
            })
            .collect();
        let mut d = Dispatcher::new(regions);
        let out = d.on_states(&[state("r0", 0.0, 0.0, None, 0), state("r1", 0.0, 50.0, None, 0)], 0.0);
        let given: Vec<(&str, Option<u32>)> =
            out.iter().map(|a| (a.agent.as_str(), a.region.as_ref().map(|r| r.id))).collect();
        assert_eq!(given, [("r0", Some(44)), ("r1", Some(300))]);
        // r0 finishes 44: 300 is not done with it.
        let mut done = state("r0", 1.0, 0.0, Some(44), 1);
        done.finished = vec![44];
        d.on_state(&done, 1.0);
        assert_eq!(d.holdings()[&Name::new("a", "r1").unwrap()], Some(300));
        assert!(!d.is_done(300));
    }
}
