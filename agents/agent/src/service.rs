//! `bestshot agent --config FILE`: one robot's agent as its own process.
//!
//! It joins the fleet over Zenoh ([`bestshot_link::fleet::FleetLink`]),
//! fuses what its peers publish (map deltas, photos' coverage), and for
//! every depth frame of its robot, which arrives over iceoryx2 shared
//! memory ([`bestshot_link::shm`]: from the sensor driver, or from the
//! world of `bestshot sim`), integrates it, decides, and answers with a
//! command; it publishes its own map changes, its photos' coverage samples
//! and records, and its state. It loads a mission file only: the target
//! model, camera, metric, GP, mission and planner parameters (invariant 2).
//!
//! The service is one loop over [`Event`]: every input (a sensor frame, a
//! fleet event, the shutdown) becomes an event, and [`Service::handle`] is
//! the one place that decides what each does. Heavy compute (map update,
//! PSO, GP, planning) runs on tokio's blocking pool, never on the async
//! executor; the async side only moves messages.

use bestshot_core::bayes::Beam;
use bestshot_core::math::Vector;
use bestshot_core::occupancy::OccupancyQuery;
use bestshot_link::config::AgentConfig;
use bestshot_link::fleet::{FleetEvent, FleetEvents, FleetLink, Role};
use bestshot_link::shm::{FrameReceiver, SensorFrame};
use bestshot_link::wire::to3;
use bestshot_mission::{AnyMission, Mission};
use bestshot_proto::keys::Name;
use bestshot_proto::sensor::{self, SensorKind};
use bestshot_proto::{
    AgentState, Cell, CoverageSample, CoverageSamples, MapDelta, Message, Mode, PhotoRecord, SimAction, SimCommand,
};
use tokio::sync::mpsc;
use tracing::{info, warn};

use crate::planning::{Agent, Decision};
use crate::strategy::{BuildAgent, Strategy};

/// Runs the agent until `shutdown` resolves or its link closes.
pub async fn run(config: AgentConfig, shutdown: impl std::future::Future<Output = ()>) -> anyhow::Result<()> {
    match AnyMission::load(&config.mission)? {
        AnyMission::D2(m) => serve(config, m, shutdown).await,
        AnyMission::D3(m) => serve(config, m, shutdown).await,
    }
}

/// Every input of the agent process.
#[derive(Debug)]
pub enum Event<const D: usize> {
    /// A frame of the robot's sensor (its header carries the simulation's
    /// tick in lockstep, 0 on a real robot).
    Frame(SensorFrame<D>),
    /// A valid message or liveliness change from the fleet.
    Fleet(FleetEvent),
    /// Asked to stop (a signal), or the fleet link closed.
    Shutdown,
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

impl<const D: usize> Robot<D> {
    fn new(agent: Agent<D>, id: Name) -> Self {
        Robot {
            agent,
            id,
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
        }
    }
}

/// The agent process's state: its planning state (moved to the blocking
/// pool and back for each frame), its link, and what it queued.
struct Service<const D: usize> {
    robot: Option<Robot<D>>,
    link: FleetLink,
    /// Peers' messages since the last frame, merged before the next.
    pending: Vec<Message>,
    /// The last frame answered, and the answer (re-sent if the world asks again).
    answered: Option<(u64, Message)>,
    busy: std::time::Duration,
}

/// What [`Service::handle`] says next.
enum Next {
    Continue,
    Stop,
}

async fn serve<const D: usize>(
    config: AgentConfig,
    mission: Mission<D>,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()>
where
    Mission<D>: BuildAgent<D>,
{
    let (fleet, id) = (config.fleet.clone(), config.id.clone());
    let agent = mission.build_agent(Strategy::Bestshot, config.seed)?;
    let (link, mut events) = FleetLink::open(&config.zenoh, fleet.clone(), id.clone(), Role::Agent).await?;
    // Depth frames: iceoryx2 shared memory, on a thread of their own.
    let node = sensor::agent_node_name(&fleet, &id);
    let service = sensor::service_name(&fleet, &id, config.sensor.kind);
    let (receiver, mut frames) = match config.sensor.kind {
        SensorKind::Depth => FrameReceiver::spawn::<D>(&node, &service, &config.sensor)?,
        SensorKind::Points => FrameReceiver::spawn_points::<D>(&node, &service, &config.sensor)?,
    };
    let mut me = Service {
        robot: Some(Robot::new(agent, id.clone())),
        link,
        pending: Vec::new(),
        answered: None,
        busy: std::time::Duration::ZERO,
    };
    me.link.announce().await?;
    info!("agent {id} joined fleet {fleet} at {:?}", me.link.locators().await);
    tokio::pin!(shutdown);
    loop {
        let event = next_event(&mut shutdown, &mut frames, &mut events).await;
        let event = match event {
            Some(e) => e,
            None => anyhow::bail!("{service}: the frame receiver stopped"),
        };
        if let Next::Stop = me.handle(event).await? {
            break;
        }
    }
    let (accepted, rejected) = me.link.counters().snapshot();
    let overflowed = me.link.counters().overflowed();
    info!("agent {id} leaving: {accepted} messages accepted, {rejected} dropped as invalid, {overflowed} lost to a full queue");
    let (received, bad, missed, receiving) = receiver.stats().snapshot();
    let busy = me.busy;
    let share = 100.0 * receiving.as_secs_f64() / (receiving + busy).as_secs_f64().max(1e-12);
    info!(
        "agent {id}: {received} frames received over iceoryx2 service {} ({missed} missed, {bad} rejected); \
         receiving took {:.1} ms, {share:.2} % of the agent's busy time ({:.1} ms)",
        receiver.service(),
        receiving.as_secs_f64() * 1e3,
        (receiving + busy).as_secs_f64() * 1e3
    );
    drop(receiver);
    me.link.close().await?;
    Ok(())
}

/// The next input as an [`Event`]; `None` when the frame receiver stopped.
async fn next_event<const D: usize>(
    shutdown: &mut std::pin::Pin<&mut impl std::future::Future<Output = ()>>,
    frames: &mut mpsc::Receiver<SensorFrame<D>>,
    events: &mut FleetEvents,
) -> Option<Event<D>> {
    tokio::select! {
        _ = shutdown => Some(Event::Shutdown),
        f = frames.recv() => f.map(Event::Frame),
        e = events.recv() => Some(e.map_or(Event::Shutdown, Event::Fleet)),
    }
}

impl<const D: usize> Service<D> {
    /// The one place that decides what an input does.
    async fn handle(&mut self, event: Event<D>) -> anyhow::Result<Next> {
        match event {
            Event::Shutdown => return Ok(Next::Stop),
            Event::Frame(frame) => self.on_frame(frame).await?,
            Event::Fleet(FleetEvent::Message(
                m @ (Message::Map(_) | Message::Coverage(_) | Message::Assignment(_)),
            )) => self.pending.push(m),
            Event::Fleet(FleetEvent::Message(_)) => {}
            Event::Fleet(FleetEvent::Alive(who)) => info!("{who} is up"),
            Event::Fleet(FleetEvent::Lost(who)) if who.as_str() == "world" => {
                // A simulated robot does not outlive its world.
                info!("the simulated world is gone: stopping");
                return Ok(Next::Stop);
            }
            Event::Fleet(FleetEvent::Lost(who)) if who.as_str() == "coordinator" => {
                // Without a coordinator, work on alone: the current region,
                // then whatever the shared belief says is still uncovered.
                info!("the coordinator is gone: working on alone");
                if let Some(r) = self.robot.as_mut() {
                    r.no_region_left = true;
                }
            }
            Event::Fleet(FleetEvent::Lost(who)) => info!("{who} is gone"),
        }
        Ok(Next::Continue)
    }

    /// Integrates a frame, decides, and publishes the outcome.
    async fn on_frame(&mut self, frame: SensorFrame<D>) -> anyhow::Result<()> {
        // The world re-sends a frame it got no answer to: answer it again,
        // never step twice on one tick.
        let tick = frame.tick;
        match &self.answered {
            Some((t, command)) if *t == tick => return Ok(self.link.publish(command).await?),
            Some((t, _)) if *t > tick => return Ok(()),
            _ => {}
        }
        let mut r = self.robot.take().expect("the robot is back between frames");
        let peers = std::mem::take(&mut self.pending);
        let (r, outgoing, took) = tokio::task::spawn_blocking(move || {
            let started = std::time::Instant::now();
            let out = step(&mut r, peers, &frame);
            (r, out, started.elapsed())
        })
        .await?;
        self.busy += took;
        self.robot = Some(r);
        for m in outgoing? {
            self.link.publish(&m).await?;
            if let Message::SimCommand(c) = &m {
                self.answered = Some((c.tick, m.clone()));
            }
        }
        Ok(())
    }
}

/// One frame: merge the peers' messages, integrate the depth frame, decide,
/// and return what to publish (map delta, photo, state, then the command).
fn step<const D: usize>(r: &mut Robot<D>, peers: Vec<Message>, frame: &SensorFrame<D>) -> anyhow::Result<Vec<Message>> {
    merge_peers(r, &peers);
    let pose = frame.position;
    if let Some(last) = r.last_position {
        r.path_length += (pose - last).norm();
    }
    r.last_position = Some(pose);
    let beams: &[Beam<D>] = &frame.beams;
    r.agent.observe(&pose, beams)?;
    let mut out = Vec::new();
    out.extend(own_map_delta(r));
    let (action, look, mode) = act(r, frame, &mut out)?;
    r.state_seq += 1;
    out.push(Message::State(AgentState {
        agent: r.id.clone(),
        seq: r.state_seq,
        time_s: frame.time_s,
        position: pose.iter().copied().collect(),
        heading: frame.heading,
        mode,
        region: r.agent.focus(),
        photos: r.photos,
        path_length_m: r.path_length,
        finished: r.agent.finished_regions().to_vec(),
        assignment_epoch: r.assignment_epoch,
    }));
    out.push(Message::SimCommand(SimCommand {
        robot: r.id.clone(),
        tick: frame.tick,
        look_at: look.iter().copied().collect(),
        action,
    }));
    Ok(out)
}

/// Merges what the peers and the coordinator sent since the last frame.
fn merge_peers<const D: usize>(r: &mut Robot<D>, peers: &[Message]) {
    for m in peers {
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
}

/// The agent's own map changes since it last published, as a delta.
fn own_map_delta<const D: usize>(r: &mut Robot<D>) -> Option<Message> {
    let changes = r.agent.own_map().changes_since(r.published_at);
    r.published_at = r.agent.own_map().map_version();
    if changes.is_empty() {
        return None;
    }
    r.map_seq += 1;
    Some(Message::Map(MapDelta {
        source: r.id.clone(),
        seq: r.map_seq,
        dimension: r.dimension,
        resolution: r.agent.map().resolution(),
        cells: changes
            .into_iter()
            .map(|(k, v)| Cell { key: std::array::from_fn(|a| if a < D { k[a] } else { 0 }), log_odds: v })
            .collect(),
    }))
}

/// Decides this frame's action; a photo's coverage and record go to `out`.
fn act<const D: usize>(
    r: &mut Robot<D>,
    frame: &SensorFrame<D>,
    out: &mut Vec<Message>,
) -> anyhow::Result<(SimAction, Vector<D>, Mode)> {
    let pose = frame.position;
    if r.done {
        return Ok((SimAction::Done { reason: "finished".into() }, r.agent.look_at(), Mode::Done));
    }
    Ok(match r.agent.decide(&pose, frame.heading)? {
        Decision::Move(path) => (
            SimAction::Move { path: path.iter().map(|p| p.iter().copied().collect()).collect() },
            r.agent.look_at(),
            Mode::Moving,
        ),
        Decision::Capture { look_at, .. } if frame.moving => (SimAction::Turn, look_at, Mode::Capturing),
        Decision::Capture { look_at, predicted } => {
            let photo = capture(r, &pose, &look_at, predicted.gain, frame.time_s, out)?;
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
    })
}

/// Takes the photo: its samples enter the belief, its coverage and record
/// go to `out`. Returns its number.
fn capture<const D: usize>(
    r: &mut Robot<D>,
    pose: &Vector<D>,
    look_at: &Vector<D>,
    predicted_gain: f64,
    time_s: f64,
    out: &mut Vec<Message>,
) -> anyhow::Result<u32> {
    let (score, samples) = r.agent.capture(pose, look_at)?;
    let photo = r.photos;
    r.photos += 1;
    out.push(Message::Coverage(CoverageSamples {
        source: r.id.clone(),
        photo,
        dimension: r.dimension,
        samples: samples.iter().map(|s| CoverageSample { point: to3(&s.x), value: s.y as f32, site: s.site }).collect(),
    }));
    out.push(Message::Photo(PhotoRecord {
        source: r.id.clone(),
        photo,
        time_s,
        position: pose.iter().copied().collect(),
        look_at: look_at.iter().copied().collect(),
        gamma_d: score.gamma_d.clamp(0.0, 1.0),
        gamma_s: score.gamma_s.clamp(0.0, 1.0),
        predicted_gain,
        region: r.agent.focus(),
        image: format!("photos/{}_{photo:03}.png", r.id),
    }));
    info!("{} photo {photo}: G {:.2}, predicted gain {:.1}", r.id, score.g, predicted_gain);
    Ok(photo)
}
