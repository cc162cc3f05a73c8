//! `bestshot coordinator --config FILE`: splits the target into regions and
//! assigns them to the agents (`bestshot-coordinator` holds the method).
//!
//! A loop over fleet events: an agent's state brings its position and the
//! regions it finished (a grow-only set, so a restarted coordinator learns
//! what is done from the agents). Whenever an agent has no region (it
//! joined, finished one, or its region closed), the open regions are
//! matched jointly ([`bestshot_coordinator::assign`]) to it and to every
//! agent that has not yet taken a photo in the region it holds, so a late
//! joiner can take over a region a peer is still driving to from afar. A
//! lost agent's region is open again. No region is held by two agents at
//! once. Assignments carry an increasing epoch; agents apply only newer
//! ones.

use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};

use bestshot_agent::fleet::{FleetEvent, FleetLink, Role};
use bestshot_agent::fusion::PeerMaps;
use bestshot_coordinator::{assign, split, Region};
use bestshot_core::math::Vector;
use bestshot_proto::dashboard::{self, AgentStatus, CoverageReply, FleetStatus, MapSummary, PhotoList};
use bestshot_proto::keys::{self, Key, Name, StatusTopic};
use bestshot_proto::{Assignment, Message, PhotoRecord, PROTOCOL_VERSION};
use bestshot_sim::{AnyWorld, World};
use tracing::info;
use zenoh::Wait;

use crate::agent::AgentConfig;

/// An agent that holds a region and neither moves [`STALL_MOVE_M`] nor takes
/// a photo for this long (its own mission clock) has stalled: its region is
/// given to others and it is told to stand by until it moves again.
const STALL_S: f64 = 20.0;
/// See [`STALL_S`].
const STALL_MOVE_M: f64 = 1.0;

/// How long a restarted coordinator listens to the agents' states before it
/// assigns anything (agents publish their state at every step).
const SETTLE: std::time::Duration = std::time::Duration::from_millis(1500);

/// Runs the coordinator until `shutdown` resolves. Its configuration file
/// has the agent's schema, with `id = "coordinator"`.
pub async fn run(config: AgentConfig, shutdown: impl std::future::Future<Output = ()>) -> anyhow::Result<()> {
    match AnyWorld::load(&config.scenario)? {
        AnyWorld::D2(w) => serve(config, w, shutdown).await,
        AnyWorld::D3(w) => serve(config, w, shutdown).await,
    }
}

/// What the dashboards read: rebuilt from what the agents publish.
#[derive(Debug)]
struct Dashboard {
    fleet: String,
    target_points: usize,
    dimension: u8,
    resolution: f64,
    agents: BTreeMap<Name, AgentStatus>,
    /// Target points some photo's ray hit (a sample on the point's site).
    hit: Vec<bool>,
    photos: BTreeMap<(Name, u32), PhotoRecord>,
    maps: PeerMaps,
}

impl Dashboard {
    fn absorb(&mut self, event: &FleetEvent) {
        match event {
            FleetEvent::Message(Message::State(s)) => {
                let alive = self.agents.get(&s.agent).is_none_or(|a| a.alive);
                self.agents.insert(
                    s.agent.clone(),
                    AgentStatus {
                        id: s.agent.to_string(),
                        alive,
                        mode: s.mode,
                        position: s.position.clone(),
                        region: s.region,
                        photos: s.photos,
                        path_length_m: s.path_length_m,
                    },
                );
            }
            FleetEvent::Message(Message::Coverage(c)) => {
                for site in c.samples.iter().filter(|s| s.value > 0.5).filter_map(|s| s.site) {
                    if let Some(h) = self.hit.get_mut(site as usize) {
                        *h = true;
                    }
                }
            }
            FleetEvent::Message(Message::Photo(p)) => {
                self.photos.insert((p.source.clone(), p.photo), p.clone());
            }
            FleetEvent::Message(Message::Map(d)) => {
                self.maps.apply(d);
            }
            FleetEvent::Alive(who) | FleetEvent::Lost(who) => {
                if let Some(a) = self.agents.get_mut(who) {
                    a.alive = matches!(event, FleetEvent::Alive(_));
                }
            }
            FleetEvent::Message(_) => {}
        }
    }

    fn reply(&self, what: StatusTopic) -> Vec<u8> {
        match what {
            StatusTopic::Fleet => {
                let covered = self.hit.iter().filter(|h| **h).count();
                dashboard::to_json(&FleetStatus {
                    protocol_version: PROTOCOL_VERSION,
                    fleet: self.fleet.clone(),
                    target_points: self.target_points,
                    covered_points: covered,
                    coverage: covered as f64 / self.target_points.max(1) as f64,
                    photos: self.photos.len(),
                    agents: self.agents.values().cloned().collect(),
                })
            }
            StatusTopic::Coverage => dashboard::to_json(&CoverageReply {
                protocol_version: PROTOCOL_VERSION,
                coverage: self.hit.iter().map(|&h| if h { 1.0 } else { 0.0 }).collect(),
            }),
            StatusTopic::Map => {
                let cells = self.maps.cells();
                dashboard::to_json(&MapSummary {
                    protocol_version: PROTOCOL_VERSION,
                    dimension: self.dimension,
                    resolution: self.resolution,
                    known_cells: cells.len(),
                    occupied_cells: cells.iter().filter(|k| self.maps.sum(k) > 0.0).count(),
                    sources: self.maps.last_sequences().iter().map(|(n, s)| (n.to_string(), *s)).collect(),
                })
            }
            StatusTopic::Photos => dashboard::to_json(&PhotoList {
                protocol_version: PROTOCOL_VERSION,
                photos: self.photos.values().cloned().collect(),
            }),
        }
    }
}

#[derive(Debug, Default)]
struct Known<const D: usize> {
    position: Option<Vector<D>>,
    holds: Option<u32>,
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
}

async fn serve<const D: usize>(
    config: AgentConfig,
    world: World<D>,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let fleet = Name::new("fleet", &config.fleet)?;
    let id = Name::new("id", &config.id)?;
    let standoff = 0.4 * world.scenario.camera.range;
    let regions: Vec<Region<D>> = split(&world.target, 1, standoff);
    // The queryables run on Zenoh's threads; a std Mutex is fine: every
    // section is short and none is held across an await.
    let board = Arc::new(Mutex::new(Dashboard {
        fleet: config.fleet.clone(),
        target_points: world.target.len(),
        dimension: D as u8,
        resolution: world.scenario.world.map_resolution,
        agents: BTreeMap::new(),
        hit: vec![false; world.target.len()],
        photos: BTreeMap::new(),
        maps: PeerMaps::default(),
    }));
    drop(world);
    info!("{} regions: {:?}", regions.len(), regions.iter().map(|r| r.points.len()).collect::<Vec<_>>());
    let (mut link, mut events) = FleetLink::open(&config.zenoh, fleet.clone(), id, Role::Coordinator).await?;
    {
        let (board, fleet) = (board.clone(), fleet.clone());
        link.session()
            .declare_queryable(keys::all_status(&fleet))
            .callback(move |query| {
                let asked = query.key_expr().as_str().to_string();
                let topics: Vec<StatusTopic> = match keys::parse(&fleet, &asked) {
                    Some(Key::Status(what)) => vec![what],
                    // A wildcard query: answer every topic.
                    _ => StatusTopic::ALL.to_vec(),
                };
                for what in topics {
                    let payload = board.lock().expect("dashboard lock").reply(what);
                    if let Err(e) = query.reply(keys::status(&fleet, what), payload).wait() {
                        tracing::warn!("could not answer {asked}: {e}");
                    }
                }
            })
            .background()
            .await
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    }
    link.announce().await?;
    let mut agents: BTreeMap<Name, Known<D>> = BTreeMap::new();
    let mut done: BTreeSet<u32> = BTreeSet::new();
    let mut epoch = 0u64;
    let mut settle_until: Option<tokio::time::Instant> = None;
    tokio::pin!(shutdown);
    loop {
        let event = tokio::select! {
            _ = &mut shutdown => break,
            e = events.recv() => match e { Some(e) => e, None => break },
        };
        board.lock().expect("dashboard lock").absorb(&event);
        let trigger = match event {
            FleetEvent::Message(Message::State(s)) => {
                done.extend(s.finished.iter().copied());
                if s.assignment_epoch > epoch {
                    // Assignments from before a restart: continue above them,
                    // and let every agent report what it holds first.
                    if epoch == 0 && settle_until.is_none() {
                        info!(
                            "agents report assignments up to epoch {}: rebuilding the fleet's state",
                            s.assignment_epoch
                        );
                        settle_until = Some(tokio::time::Instant::now() + SETTLE);
                    }
                    epoch = s.assignment_epoch;
                }
                let first = !agents.contains_key(&s.agent);
                let held_by_others: BTreeSet<u32> =
                    agents.iter().filter(|(n, _)| **n != s.agent).filter_map(|(_, k)| k.holds).collect();
                let k = agents.entry(s.agent.clone()).or_default();
                let here = Vector::<D>::from_fn(|a, _| s.position.get(a).copied().unwrap_or(0.0));
                k.position = Some(here);
                k.photos = s.photos;
                let moved = k.progress.is_none_or(|(p, n, _)| (here - p).norm() >= STALL_MOVE_M || s.photos != n);
                if moved {
                    k.progress = Some((here, s.photos, s.time_s));
                    if k.stalled {
                        info!("{} moves again: it may get a region", s.agent);
                        k.stalled = false;
                    }
                }
                let stuck_for = k.progress.map_or(0.0, |(_, _, t)| s.time_s - t);
                let mut stalled_now = None;
                if !k.stalled && k.holds.is_some() && stuck_for >= STALL_S {
                    k.stalled = true;
                    stalled_now = k.holds;
                }
                if first && s.assignment_epoch > 0 {
                    // Learn what the agent holds from it (a restarted
                    // coordinator): kept, never moved, unless another holds it.
                    if let Some(r) = s.region.filter(|r| (*r as usize) < regions.len() && !held_by_others.contains(r)) {
                        info!("{} holds region {r} (from its state)", s.agent);
                        k.holds = Some(r);
                        k.restored = true;
                    }
                }
                if k.holds.is_some_and(|h| done.contains(&h)) {
                    k.holds = None;
                    k.restored = false;
                }
                if let Some(r) = stalled_now {
                    // Take the region back first (so no two agents ever hold
                    // it), then let the matching give it to someone else.
                    info!("{} stalled (no progress for {stuck_for:.0} s): region {r} is open again", s.agent);
                    epoch += 1;
                    k.holds = None;
                    k.told_none = true;
                    k.restored = false;
                    let release = Assignment { agent: s.agent.clone(), epoch, region: None };
                    link.publish(&Message::Assignment(release)).await?;
                    true
                } else {
                    k.position.is_some() && k.holds.is_none()
                }
            }
            FleetEvent::Lost(who) => match agents.get_mut(&who) {
                Some(k) => {
                    k.position = None;
                    k.restored = false;
                    k.holds.take().inspect(|r| info!("{who} lost: region {r} is open again")).is_some()
                }
                None => false,
            },
            _ => false,
        };
        if !trigger || settle_until.is_some_and(|t| tokio::time::Instant::now() < t) {
            continue;
        }
        // Match the open regions, and those held by agents free to move, to
        // the agents free to move.
        let pool: Vec<(usize, Name, Vector<D>)> = agents
            .iter()
            .filter(|(_, k)| k.movable())
            .enumerate()
            .filter_map(|(i, (n, k))| k.position.map(|p| (i, n.clone(), p)))
            .collect();
        let fixed: BTreeSet<u32> = agents.values().filter(|k| !k.movable()).filter_map(|k| k.holds).collect();
        let open: Vec<&Region<D>> =
            regions.iter().filter(|r| !done.contains(&r.id) && !fixed.contains(&r.id)).collect();
        let positions: Vec<(usize, Vector<D>)> = pool.iter().map(|(i, _, p)| (*i, *p)).collect();
        let matched = assign(&positions, &open);
        let mut changes: Vec<(Name, Option<u32>)> = Vec::new();
        for (i, name, _) in &pool {
            let choice = matched.iter().find(|m| m.0 == *i).map(|m| m.1);
            let k = &agents[name];
            if choice != k.holds || (choice.is_none() && !k.told_none) {
                changes.push((name.clone(), choice));
            }
        }
        // Publish in an order that never lets two agents hold one region: a
        // region is given only after its holder was moved off it (a cycle of
        // swaps is broken by releasing one agent first).
        while !changes.is_empty() {
            let holder = |r: u32, agents: &BTreeMap<Name, Known<D>>, me: &Name| {
                agents.iter().any(|(n, k)| n != me && k.holds == Some(r))
            };
            let next = changes.iter().position(|(n, c)| c.is_none_or(|r| !holder(r, &agents, n)));
            let (name, choice, release) = match next {
                Some(at) => {
                    let (n, c) = changes.remove(at);
                    (n, c, false)
                }
                None => (changes[0].0.clone(), None, true),
            };
            let k = agents.get_mut(&name).expect("in the pool");
            epoch += 1;
            let region = choice.map(|r| {
                let region = &regions[r as usize];
                bestshot_proto::Region {
                    id: region.id,
                    target_indices: region.points.clone(),
                    centroid: region.centroid.iter().copied().collect(),
                }
            });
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
            link.publish(&Message::Assignment(Assignment { agent: name, epoch, region })).await?;
        }
    }
    link.close().await?;
    Ok(())
}
