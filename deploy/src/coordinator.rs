//! `bestshot coordinator --config FILE`: splits the target into regions and
//! assigns them to the agents (`bestshot-coordinator` holds the method).
//!
//! A loop over fleet events, fed to [`Dispatcher`] (the coordinator's state
//! machine, with its rules); the assignments it returns are published in
//! order. At start-up the coordinator asks who is up (the fleet's
//! liveliness tokens): after a restart it assigns nothing until each of
//! those agents has told it what it holds.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use bestshot_agent::fleet::{FleetEvent, FleetLink, Role};
use bestshot_agent::fusion::PeerMaps;
use bestshot_coordinator::dispatch::{Dispatcher, LISTEN_S};
use bestshot_coordinator::split;
use bestshot_proto::dashboard::{self, AgentStatus, CoverageReply, FleetStatus, MapSummary, PhotoList};
use bestshot_proto::keys::{self, Key, Name, StatusTopic};
use bestshot_proto::{Message, PhotoRecord, PROTOCOL_VERSION};
use bestshot_sim::{AnyWorld, World};
use tracing::info;
use zenoh::Wait;

use crate::agent::AgentConfig;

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

async fn serve<const D: usize>(
    config: AgentConfig,
    world: World<D>,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let fleet = Name::new("fleet", &config.fleet)?;
    let id = Name::new("id", &config.id)?;
    let standoff = 0.4 * world.scenario.camera.range;
    let mut dispatcher = Dispatcher::new(split(&world.target, 1, standoff));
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
    let sizes: Vec<usize> = dispatcher.regions().iter().map(|r| r.points.len()).collect();
    info!("{} regions: {sizes:?}", sizes.len());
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
                board.lock().expect("dashboard lock").absorb(e);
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
