//! `bestshot coordinator --config FILE`: splits the target into regions and
//! assigns them to the agents (the method is [`crate::split`],
//! [`crate::assign`] and the rules [`crate::dispatch::Dispatcher`]).
//!
//! A loop over fleet events, fed to the [`Dispatcher`]; the assignments it
//! returns are published in order. It also answers the dashboards'
//! `status/**` queries ([`Dashboard`]). At start-up the coordinator
//! listens (the fleet's liveliness tokens and states): after a restart it
//! assigns nothing until each agent up has told it what it holds. It loads
//! a mission file only (invariant 2).

use std::sync::{Arc, Mutex};

use bestshot_link::config::CoordinatorConfig;
use bestshot_link::fleet::{FleetEvent, FleetLink, Role};
use bestshot_mission::{AnyMission, Mission};
use bestshot_proto::dashboard::{RegionInfo, TargetReply};
use bestshot_proto::keys::{self, Key, Name, StatusTopic};
use bestshot_proto::{Message, PhotoAck, PROTOCOL_VERSION};
use tracing::info;
use zenoh::Wait;

use crate::balance::Workload;
use crate::dashboard::Dashboard;
use crate::dispatch::{Dispatcher, LISTEN_S};

/// Lockstep: the longest the coordinator waits for the states a barrier
/// lists before it decides on what it has.
pub const BARRIER_WAIT: std::time::Duration = std::time::Duration::from_secs(2);
use crate::{split, Region};

/// What `status/target` answers: the mission's target, world and camera,
/// and the regions it was split into.
fn target_reply<const D: usize>(mission: &Mission<D>, regions: &[&Region<D>]) -> TargetReply {
    let mut region_of = vec![0; mission.target.len()];
    for r in regions {
        for &p in &r.points {
            region_of[p as usize] = r.id;
        }
    }
    TargetReply {
        protocol_version: PROTOCOL_VERSION,
        dimension: D as u8,
        world_min: mission.lo.iter().copied().collect(),
        world_max: mission.hi.iter().copied().collect(),
        map_resolution: mission.spec.world.map_resolution,
        points: mission.target.points.iter().map(bestshot_link::wire::to3).collect(),
        region_of,
        regions: regions
            .iter()
            .map(|r| RegionInfo { id: r.id, centroid: r.centroid.iter().copied().collect(), points: r.points.len() })
            .collect(),
        fov_deg: mission.spec.camera.fov_deg.clone(),
        range_m: mission.spec.camera.range,
    }
}

/// Runs the coordinator until `shutdown` resolves.
pub async fn run(config: CoordinatorConfig, shutdown: impl std::future::Future<Output = ()>) -> anyhow::Result<()> {
    match AnyMission::load(&config.mission)? {
        AnyMission::D2(m) => serve(config, m, shutdown).await,
        AnyMission::D3(m) => serve(config, m, shutdown).await,
    }
}

async fn serve<const D: usize>(
    config: CoordinatorConfig,
    mission: Mission<D>,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let fleet = config.fleet.clone();
    let id = Name::new("id", "coordinator")?;
    let regions = mission.spec.regions;
    let standoff = regions.standoff * mission.spec.camera.range;
    let mut dispatcher = Dispatcher::new(split(&mission.target, regions.min_regions, standoff));
    if regions.split {
        dispatcher =
            dispatcher.with_splits(mission.target.clone(), standoff, regions.split_min_points, regions.split_margin_m);
    }
    if regions.balance {
        let work =
            Workload::new(regions.balance_speed_mps, regions.balance_photo_s, &mission.spec.camera.fov_deg, standoff);
        dispatcher = dispatcher.with_balance(
            mission.target.clone(),
            standoff,
            regions.split_min_points,
            work,
            regions.balance_max_regions,
        );
    }
    // The queryables run on Zenoh's threads; a std Mutex is fine: every
    // section is short and none is held across an await.
    let board =
        Arc::new(Mutex::new(Dashboard::new(&fleet, mission.target.len(), D as u8, mission.spec.world.map_resolution)));
    board.lock().expect("dashboard lock").set_target(&target_reply(&mission, &dispatcher.regions()));
    let mut partition = dispatcher.partition_version();
    let sizes: Vec<usize> = dispatcher.regions().iter().map(|r| r.points.len()).collect();
    info!("{} regions: {sizes:?}", sizes.len());
    let (mut link, mut events) = FleetLink::open(&config.zenoh, fleet.clone(), id, Role::Observer).await?;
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
    // Listen first (a restarted coordinator must learn who holds what),
    // then declare the token: the simulated world starts a fleet once it
    // sees it, so a fresh fleet loses no mission time to the listening (in
    // lockstep the listening is on the mission clock, and the token goes
    // out at once).
    if config.lockstep {
        link.subscribe(keys::world_tick(&fleet)).await?;
    }
    let started = tokio::time::Instant::now();
    dispatcher.listen(0.0);
    let mut clock = tokio::time::interval(std::time::Duration::from_millis(100));
    // Lockstep: the states held until the world's barrier lists them, the
    // mission clock of the last barrier (LISTEN_S on: the listening at the
    // start is over when the first tick ends), and the newest epoch given
    // to each agent (what the answer to a barrier lists).
    let mut held: Vec<bestshot_proto::AgentState> = Vec::new();
    let mut seen: std::collections::BTreeMap<Name, u64> = Default::default();
    let mut barrier: Option<(bestshot_proto::TickBarrier, tokio::time::Instant)> = None;
    let mut lockstep_now = 0.0;
    let mut epochs: std::collections::BTreeMap<Name, u64> = Default::default();
    tokio::pin!(shutdown);
    loop {
        let event = tokio::select! {
            _ = &mut shutdown => break,
            _ = clock.tick() => None,
            e = events.recv() => match e { Some(e) => Some(e), None => break },
        };
        let wall = started.elapsed().as_secs_f64();
        let now = if config.lockstep { lockstep_now } else { wall };
        let mut decided = None;
        let mut out = match &event {
            Some(e) => {
                let received = {
                    let mut board = board.lock().expect("dashboard lock");
                    board.link = link.counters().stats();
                    board.copies = link.counters().copies.load(std::sync::atomic::Ordering::Relaxed);
                    board.absorb(e);
                    match e {
                        FleetEvent::Message(m @ (Message::Photo(_) | Message::Snapshot(_))) => {
                            bestshot_link::fleet::source_of(m).map(|a| (a.clone(), board.records(a)))
                        }
                        _ => None,
                    }
                };
                if let Some((agent, received)) = received {
                    // A photo record (or records caught up): say how many of
                    // the agent's records are on record, so it stops sending
                    // them again.
                    link.publish(&Message::Ack(PhotoAck { agent, received })).await?;
                }
                match e {
                    FleetEvent::Message(Message::State(s)) if config.lockstep => {
                        let newest = seen.entry(s.agent.clone()).or_default();
                        *newest = (*newest).max(s.seq);
                        held.push(s.clone());
                        Vec::new()
                    }
                    FleetEvent::Message(Message::Tick(b)) if config.lockstep => {
                        barrier = Some((b.clone(), tokio::time::Instant::now()));
                        Vec::new()
                    }
                    FleetEvent::Message(Message::State(s)) => dispatcher.on_state(s, now),
                    FleetEvent::Lost(who) => dispatcher.on_lost(who, now),
                    FleetEvent::Alive(who) if !keys::is_reserved(who) => {
                        dispatcher.on_alive(who, now);
                        Vec::new()
                    }
                    _ => Vec::new(),
                }
            }
            // Lockstep: matchings only at the barriers.
            None if config.lockstep => Vec::new(),
            None => dispatcher.tick(now),
        };
        // Lockstep: a barrier is decided on once every state it lists is
        // here (states and the barrier come from different processes, in
        // any order), exactly those, by time, agent and sequence.
        if let Some((b, since)) = barrier.as_ref() {
            let missing: Vec<&Name> = b
                .agents
                .iter()
                .filter(|a| seen.get(&a.agent).is_none_or(|&q| q < a.state_seq))
                .map(|a| &a.agent)
                .collect();
            let waited = since.elapsed() >= BARRIER_WAIT;
            if missing.is_empty() || waited {
                if !missing.is_empty() {
                    tracing::warn!(
                        "tick {}: no state of {missing:?} the barrier lists within {BARRIER_WAIT:?}: deciding on \
                         what is here (this tick is not canonical)",
                        b.tick
                    );
                }
                let (mut now_in, later): (Vec<_>, Vec<_>) = std::mem::take(&mut held)
                    .into_iter()
                    .partition(|s| b.agent(&s.agent).is_none_or(|a| s.seq <= a.state_seq));
                held = later;
                now_in.sort_by(|x, y| {
                    x.time_s.total_cmp(&y.time_s).then_with(|| x.agent.cmp(&y.agent)).then(x.seq.cmp(&y.seq))
                });
                lockstep_now = LISTEN_S + b.time_s;
                decided = Some(b.tick);
                out.extend(dispatcher.on_states(&now_in, lockstep_now));
                barrier = None;
            }
        }
        // In lockstep the listening runs on the mission clock (it ends with
        // the first barrier, `lockstep_now` above), so the token can go out
        // at once: the world waited a wall-clock second for it before its
        // first tick.
        if wall >= LISTEN_S || config.lockstep {
            link.announce().await?;
        }
        if dispatcher.partition_version() != partition {
            // A region was split: the dashboards' map of regions follows.
            partition = dispatcher.partition_version();
            board.lock().expect("dashboard lock").set_target(&target_reply(&mission, &dispatcher.regions()));
        }
        for a in out {
            epochs.insert(a.agent.clone(), a.epoch);
            link.publish(&Message::Assignment(a)).await?;
        }
        if let Some(tick) = decided {
            let epochs = epochs
                .iter()
                .map(|(agent, &epoch)| bestshot_proto::AssignmentEpoch { agent: agent.clone(), epoch })
                .collect();
            link.publish(&Message::Decided(bestshot_proto::TickDecided { tick, epochs })).await?;
        }
    }
    link.close().await?;
    Ok(())
}
