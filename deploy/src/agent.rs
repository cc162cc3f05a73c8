//! `bestshot agent --config FILE`: one robot's agent as its own process.
//!
//! It joins the fleet over Zenoh ([`bestshot_agent::fleet::FleetLink`]),
//! fuses what its peers publish (map deltas, photos' coverage), and for
//! every depth frame of its robot, which arrives over iceoryx2 shared
//! memory ([`bestshot_agent::shm`]: from the sensor driver, or from the
//! world of `bestshot sim`), integrates it, decides, and answers with a
//! command; it publishes its own map changes, its photos' coverage samples
//! and records, and its state. The agent reads the scenario for the target
//! model, camera, metric, GP, mission and planner parameters only; it never
//! looks at the scenario's obstacles (invariant 2).
//!
//! Heavy compute (map update, PSO, GP, planning) runs on tokio's blocking
//! pool, never on the async executor; the async side only moves messages.

use std::path::{Path, PathBuf};

use anyhow::Context;
use bestshot_agent::fleet::{FleetEvent, FleetLink, Role, ZenohParams};
use bestshot_agent::mission::{Agent, Decision};
use bestshot_agent::shm::{FrameReceiver, SensorConfig, SensorFrame, SensorKind};
use bestshot_core::bayes::Beam;
use bestshot_core::math::Vector;
use bestshot_core::occupancy::OccupancyQuery;
use bestshot_proto::keys::Name;
use bestshot_proto::{
    AgentState, Cell, CoverageSample, CoverageSamples, MapDelta, Message, Mode, PhotoRecord, SimAction, SimCommand,
};
use bestshot_sim::{AnyWorld, World};
use serde::Deserialize;
use tracing::{info, warn};

use crate::run::to3;

/// `bestshot agent`'s configuration file (TOML).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    /// The fleet's name (the root of its key space).
    pub fleet: String,
    /// This agent's id.
    pub id: String,
    /// The scenario whose target, camera and parameters the fleet shares
    /// (relative paths are relative to this file).
    pub scenario: PathBuf,
    /// PSO and planner seed.
    #[serde(default = "one")]
    pub seed: u64,
    /// How to join the fleet's network.
    #[serde(default)]
    pub zenoh: ZenohParams,
    /// The depth sensor's shared-memory service limits.
    #[serde(default)]
    pub sensor: SensorConfig,
}

fn one() -> u64 {
    1
}

impl AgentConfig {
    /// Reads and validates a configuration file; errors name the file and key.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
        let mut c: AgentConfig = toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e))?;
        Name::new("fleet", &c.fleet).map_err(|e| anyhow::anyhow!("{}: fleet: {e}", path.display()))?;
        Name::new("id", &c.id).map_err(|e| anyhow::anyhow!("{}: id: {e}", path.display()))?;
        c.zenoh.to_config().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        c.sensor.validate().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        if c.scenario.is_relative() {
            c.scenario = path.parent().unwrap_or(Path::new(".")).join(&c.scenario);
        }
        Ok(c)
    }

    /// [`Self::load`] for an agent: its id may not be one of
    /// [`bestshot_proto::keys::RESERVED_IDS`].
    pub fn load_agent(path: &Path) -> anyhow::Result<Self> {
        let c = Self::load(path)?;
        let reserved = bestshot_proto::keys::RESERVED_IDS;
        anyhow::ensure!(
            !reserved.contains(&c.id.as_str()),
            "{}: id: {:?} is reserved for the fleet's services ({reserved:?}), not an agent",
            path.display(),
            c.id
        );
        Ok(c)
    }
}

/// Runs the agent until `shutdown` resolves or its link closes.
pub async fn run(config: AgentConfig, shutdown: impl std::future::Future<Output = ()>) -> anyhow::Result<()> {
    match AnyWorld::load(&config.scenario)? {
        AnyWorld::D2(w) => {
            let planner = Box::new(crate::run::hybrid_astar_for(&w)?);
            serve(config, w, planner, shutdown).await
        }
        AnyWorld::D3(w) => {
            let planner = Box::new(crate::run::rrt_star_for(&w)?);
            serve(config, w, planner, shutdown).await
        }
    }
}

/// The agent's state between frames (moved to the blocking pool and back).
struct Robot<const D: usize> {
    agent: Agent<D>,
    id: Name,
    dimension: u8,
    map_seq: u64,
    published_at: u64,
    photos: u32,
    state_seq: u64,
    path_length: f64,
    last_position: Option<Vector<D>>,
    done: bool,
    assignment_epoch: u64,
    /// The coordinator said no region is left for this agent.
    no_region_left: bool,
}

async fn serve<const D: usize>(
    config: AgentConfig,
    world: World<D>,
    planner: Box<dyn bestshot_agent::mission::PathPlanner<D>>,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let fleet = Name::new("fleet", &config.fleet)?;
    let id = Name::new("id", &config.id)?;
    let agent = crate::run::build_agent(&world, planner, crate::run::Policy::Bestshot, config.seed)?;
    // Ground truth is not the agent's: drop the world now that the shared
    // model (target, camera, parameters) lives in the agent.
    drop(world);
    let (mut link, mut events) = FleetLink::open(&config.zenoh, fleet.clone(), id.clone(), Role::Agent).await?;
    // Depth frames: iceoryx2 shared memory, on a thread of their own.
    let node = format!("bestshot-agent-{fleet}-{id}");
    let service = config.sensor.kind.service_name(fleet.as_str(), id.as_str());
    let (receiver, mut frames) = match config.sensor.kind {
        SensorKind::Depth => FrameReceiver::spawn::<D>(&node, &service, &config.sensor)?,
        SensorKind::Points => FrameReceiver::spawn_points::<D>(&node, &service, &config.sensor)?,
    };
    link.announce().await?;
    info!("agent {id} joined fleet {fleet} at {:?}", link.locators().await);
    let mut robot = Some(Robot {
        agent,
        id: id.clone(),
        dimension: D as u8,
        map_seq: 0,
        published_at: 0,
        photos: 0,
        state_seq: 0,
        path_length: 0.0,
        last_position: None,
        done: false,
        assignment_epoch: 0,
        no_region_left: false,
    });
    let mut pending: Vec<Message> = Vec::new();
    // The last frame answered, and the answer (re-sent if the world asks again).
    let mut answered: Option<(u64, Message)> = None;
    let mut busy = std::time::Duration::ZERO;
    tokio::pin!(shutdown);
    loop {
        let event = tokio::select! {
            _ = &mut shutdown => break,
            f = frames.recv() => match f {
                Some(frame) => {
                    // The world re-sends a frame it got no answer to: answer
                    // it again, never step twice on one tick.
                    let tick = frame.tick;
                    match &answered {
                        Some((t, command)) if *t == tick => {
                            link.publish(command).await?;
                            continue;
                        }
                        Some((t, _)) if *t > tick => continue,
                        _ => {}
                    }
                    let mut r = robot.take().expect("the robot is back between frames");
                    let peers = std::mem::take(&mut pending);
                    let (r, outgoing, took) = tokio::task::spawn_blocking(move || {
                        let started = std::time::Instant::now();
                        let out = step(&mut r, peers, &frame);
                        (r, out, started.elapsed())
                    })
                    .await?;
                    busy += took;
                    robot = Some(r);
                    for m in outgoing? {
                        link.publish(&m).await?;
                        if let Message::SimCommand(c) = &m {
                            answered = Some((c.tick, m.clone()));
                        }
                    }
                    continue;
                }
                None => anyhow::bail!("{service}: the frame receiver stopped"),
            },
            e = events.recv() => match e {
                Some(e) => e,
                None => break,
            },
        };
        match event {
            FleetEvent::Message(m @ (Message::Map(_) | Message::Coverage(_) | Message::Assignment(_))) => {
                pending.push(m)
            }
            FleetEvent::Message(_) => {}
            FleetEvent::Alive(who) => info!("{who} is up"),
            FleetEvent::Lost(who) if who.as_str() == "world" => {
                // A simulated robot does not outlive its world.
                info!("the simulated world is gone: stopping");
                break;
            }
            FleetEvent::Lost(who) if who.as_str() == "coordinator" => {
                // Without a coordinator, work on alone: the current region,
                // then whatever the shared belief says is still uncovered.
                info!("the coordinator is gone: working on alone");
                if let Some(r) = robot.as_mut() {
                    r.no_region_left = true;
                }
            }
            FleetEvent::Lost(who) => info!("{who} is gone"),
        }
    }
    let (accepted, rejected) = link.counters().snapshot();
    let overflowed = link.counters().overflowed();
    info!("agent {id} leaving: {accepted} messages accepted, {rejected} dropped as invalid, {overflowed} lost to a full queue");
    let (received, bad, missed, receiving) = receiver.stats().snapshot();
    let share = 100.0 * receiving.as_secs_f64() / (receiving + busy).as_secs_f64().max(1e-12);
    info!(
        "agent {id}: {received} frames received over iceoryx2 service {} ({missed} missed, {bad} rejected); \
         receiving took {:.1} ms, {share:.2} % of the agent's busy time ({:.1} ms)",
        receiver.service(),
        receiving.as_secs_f64() * 1e3,
        (receiving + busy).as_secs_f64() * 1e3
    );
    drop(receiver);
    link.close().await?;
    Ok(())
}

/// One frame: merge the peers' messages, integrate the depth frame, decide,
/// and return what to publish (map delta, photo, state, then the command).
fn step<const D: usize>(r: &mut Robot<D>, peers: Vec<Message>, frame: &SensorFrame<D>) -> anyhow::Result<Vec<Message>> {
    let (tick, time_s, heading, moving) = (frame.tick, frame.time_s, frame.heading, frame.moving);
    for m in &peers {
        let merged = match m {
            Message::Map(d) => r.agent.merge_peer_map(d).map(|_| ()),
            Message::Coverage(c) => r.agent.merge_peer_coverage(c).map(|new| {
                if new {
                    info!("{} merged {}'s photo {} into its coverage", r.id, c.source, c.photo);
                }
            }),
            Message::Assignment(a) if a.epoch > r.assignment_epoch => {
                r.assignment_epoch = a.epoch;
                r.no_region_left = a.region.is_none();
                let region = a.region.as_ref().map(|g| (g.id, g.target_indices.clone()));
                match &region {
                    Some((id, points)) if r.agent.finished_regions().contains(id) => {
                        info!("{} was assigned region {id} ({} points), already finished", r.id, points.len());
                    }
                    Some((id, points)) => info!("{} works on region {id} ({} points)", r.id, points.len()),
                    None => info!("{} has no region: works on the whole target", r.id),
                }
                r.agent.set_focus(region)
            }
            _ => Ok(()),
        };
        if let Err(e) = merged {
            warn!("ignored a peer's {} message: {e}", m.kind());
        }
    }
    let pose = frame.position;
    if let Some(last) = r.last_position {
        r.path_length += (pose - last).norm();
    }
    r.last_position = Some(pose);
    let beams: &[Beam<D>] = &frame.beams;
    r.agent.observe(&pose, beams)?;
    let mut out = Vec::new();
    let changes = r.agent.own_map().changes_since(r.published_at);
    r.published_at = r.agent.own_map().map_version();
    if !changes.is_empty() {
        r.map_seq += 1;
        out.push(Message::Map(MapDelta {
            source: r.id.clone(),
            seq: r.map_seq,
            dimension: r.dimension,
            resolution: r.agent.map().resolution(),
            cells: changes
                .into_iter()
                .map(|(k, v)| Cell { key: std::array::from_fn(|a| if a < D { k[a] } else { 0 }), log_odds: v })
                .collect(),
        }));
    }
    let (action, look, mode) = if r.done {
        (SimAction::Done { reason: "finished".into() }, r.agent.look_at(), Mode::Done)
    } else {
        match r.agent.decide(&pose, heading)? {
            Decision::Move(path) => (
                SimAction::Move { path: path.iter().map(|p| p.iter().copied().collect()).collect() },
                r.agent.look_at(),
                Mode::Moving,
            ),
            Decision::Capture { look_at, .. } if moving => (SimAction::Turn, look_at, Mode::Capturing),
            Decision::Capture { look_at, predicted } => {
                let (score, samples) = r.agent.capture(&pose, &look_at)?;
                let photo = r.photos;
                r.photos += 1;
                out.push(Message::Coverage(CoverageSamples {
                    source: r.id.clone(),
                    photo,
                    dimension: r.dimension,
                    samples: samples
                        .iter()
                        .map(|s| CoverageSample { point: to3(&s.x), value: s.y as f32, site: s.site })
                        .collect(),
                }));
                out.push(Message::Photo(PhotoRecord {
                    source: r.id.clone(),
                    photo,
                    time_s,
                    position: pose.iter().copied().collect(),
                    look_at: look_at.iter().copied().collect(),
                    gamma_d: score.gamma_d.clamp(0.0, 1.0),
                    gamma_s: score.gamma_s.clamp(0.0, 1.0),
                    predicted_gain: predicted.gain,
                    region: r.agent.focus(),
                    image: format!("photos/{}_{photo:03}.png", r.id),
                }));
                info!("{} photo {photo}: G {:.2}, predicted gain {:.1}", r.id, score.g, predicted.gain);
                (SimAction::Capture { photo }, look_at, Mode::Capturing)
            }
            Decision::Done(reason) if r.assignment_epoch > 0 && !r.no_region_left => {
                // A coordinator is splitting the work and has not said that
                // nothing is left: wait (idle) for its next assignment.
                tracing::debug!("{} idle: {reason}", r.id);
                (SimAction::Move { path: vec![pose.iter().copied().collect()] }, r.agent.look_at(), Mode::Idle)
            }
            Decision::Done(reason) => {
                info!("{} done: {reason}", r.id);
                r.done = true;
                (SimAction::Done { reason }, r.agent.look_at(), Mode::Done)
            }
        }
    };
    r.state_seq += 1;
    out.push(Message::State(AgentState {
        agent: r.id.clone(),
        seq: r.state_seq,
        time_s,
        position: pose.iter().copied().collect(),
        heading,
        mode,
        region: r.agent.focus(),
        photos: r.photos,
        path_length_m: r.path_length,
        finished: r.agent.finished_regions().to_vec(),
        assignment_epoch: r.assignment_epoch,
    }));
    out.push(Message::SimCommand(SimCommand {
        robot: r.id.clone(),
        tick,
        look_at: look.iter().copied().collect(),
        action,
    }));
    Ok(out)
}
