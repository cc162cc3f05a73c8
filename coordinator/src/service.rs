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

use crate::dashboard::Dashboard;
use crate::dispatch::{Dispatcher, LISTEN_S};
use crate::{split, Region};

/// What `status/target` answers: the mission's target, world and camera,
/// and the regions it was split into.
fn target_reply<const D: usize>(mission: &Mission<D>, regions: &[Region<D>]) -> TargetReply {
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
    // The queryables run on Zenoh's threads; a std Mutex is fine: every
    // section is short and none is held across an await.
    let board =
        Arc::new(Mutex::new(Dashboard::new(&fleet, mission.target.len(), D as u8, mission.spec.world.map_resolution)));
    board.lock().expect("dashboard lock").set_target(&target_reply(&mission, dispatcher.regions()));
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
    // sees it, so a fresh fleet loses no mission time to the listening.
    let started = tokio::time::Instant::now();
    dispatcher.listen(0.0);
    let mut clock = tokio::time::interval(std::time::Duration::from_millis(100));
    tokio::pin!(shutdown);
    loop {
        let event = tokio::select! {
            _ = &mut shutdown => break,
            _ = clock.tick() => None,
            e = events.recv() => match e { Some(e) => Some(e), None => break },
        };
        let now = started.elapsed().as_secs_f64();
        let out = match &event {
            Some(e) => {
                let received = {
                    let mut board = board.lock().expect("dashboard lock");
                    board.link = link.counters().stats();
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
                    FleetEvent::Message(Message::State(s)) => dispatcher.on_state(s, now),
                    FleetEvent::Lost(who) => dispatcher.on_lost(who, now),
                    FleetEvent::Alive(who) if !keys::is_reserved(who) => {
                        dispatcher.on_alive(who, now);
                        Vec::new()
                    }
                    _ => Vec::new(),
                }
            }
            None => dispatcher.tick(now),
        };
        if now >= LISTEN_S {
            link.announce().await?;
        }
        for a in out {
            link.publish(&Message::Assignment(a)).await?;
        }
    }
    link.close().await?;
    Ok(())
}
