//! `bestshot agent --config FILE`: one robot's agent as its own process.
//!
//! It joins the fleet over Zenoh ([`bestshot_link::fleet::FleetLink`]),
//! fuses what its peers publish (map deltas, photos' coverage), and for
//! the depth frames of its robot, which arrive over iceoryx2 shared memory
//! ([`bestshot_link::shm`]: from the sensor driver, or from the simulator),
//! integrates them, decides, and tells its robot what to do through the
//! robot-side contract ([`bestshot_proto::robot`]: motion goals and camera
//! triggers out; poses, motion status and photos in). It publishes its own
//! map changes, its photos' coverage samples and records, and its state.
//! It loads a mission file only: the target model, camera, metric, GP,
//! mission and planner parameters (invariant 2).
//!
//! # Frames come when they come
//!
//! A robot's sensor runs on its own clock. The agent integrates every
//! frame that arrived since it last decided into its map, then decides
//! once, on the newest: a slow agent keeps up with a fast sensor by
//! deciding less often, never by falling behind. A frame whose `tick`
//! repeats the last one decided on (not 0) is the lockstep simulator asking
//! again: the agent answers it again without stepping. Any other frame,
//! of any tick or sequence (a robot's tick 0, a restarted driver), is new.
//!
//! # Photos
//!
//! At a viewpoint, standing, the agent sends a camera trigger and holds.
//! The photo enters its coverage belief, and the fleet's, when the camera
//! answers that it was taken, with the pose the camera reports. A failure,
//! or no answer within [`PHOTO_TIMEOUT_S`] of the robot's time, is logged
//! and the agent decides afresh.
//!
//! The service is one loop over [`Event`]: every input (a sensor frame, a
//! fleet event, the shutdown) becomes an event, and [`Service::handle`] is
//! the one place that decides what each does.
//!
//! # One wake-up per frame
//!
//! The loop runs on a thread of its own, in a one-thread tokio runtime that
//! polls epoll itself, and awaits the frames as a
//! [`bestshot_link::shm::FrameStream`] (the iceoryx2 listener's file
//! descriptor): a frame wakes that thread, which takes it from shared
//! memory, integrates it and decides (map update, PSO, GP, planning) where
//! it woke. No second thread is woken on the way (frames bench,
//! `BENCHMARKS.md`). Zenoh runs on the process's multi-thread runtime (it
//! refuses a one-thread one, eclipse-zenoh/zenoh#835): the session is
//! opened, announced and closed there, its events reach the loop through
//! the link's channel, and the loop's puts are synchronous calls that need
//! no runtime. A frame the agent was too slow to take waits in the
//! subscriber's buffer (`[sensor] buffer` frames); older ones are
//! overwritten there and counted as superseded.
//!
//! # Lockstep
//!
//! In `bestshot sim`'s lockstep (`lockstep = true` in its configuration)
//! the agent decides on tick `k` only once the world's barrier of tick
//! `k - 1` and the coordinator's answer are in, and merges exactly what
//! they list, in a canonical order ([`crate::lockstep`]): one seed, one
//! mission.

use bestshot_core::bayes::Beam;
use bestshot_core::math::Vector;
use bestshot_core::occupancy::OccupancyQuery;
use bestshot_link::config::AgentConfig;
use bestshot_link::fleet::{FleetEvent, FleetEvents, FleetLink, Role};
use bestshot_link::shm::{FrameCounts, FrameStream, SensorConfig, SensorFrame};
use bestshot_link::wire::{to3, to_vector};
use bestshot_mission::{AnyMission, Mission};
use bestshot_proto::keys::Name;
use bestshot_proto::robot::{
    Goal, MotionState, PhotoRequest, PhotoStatus, PhotoTaken, RobotMessage, CONTRACT_VERSION, MISSION_FRAME,
};
use bestshot_proto::sensor::{self, SensorKind};
use bestshot_proto::{
    AgentState, Cell, CoverageSample, CoverageSamples, LinkStats, MapDelta, Message, Mode, PeerDigest, PhotoRecord,
    Snapshot,
};
use tracing::{info, warn};

use crate::lockstep::Lockstep;
use crate::planning::{Agent, Decision};
use crate::resume::{Identity, StateFile};
use crate::strategy::{BuildAgent, Strategy};

/// How long the agent waits for the camera's answer, s of the robot's clock.
pub const PHOTO_TIMEOUT_S: f64 = 10.0;

/// Runs the agent until `shutdown` resolves or its link closes.
pub async fn run(config: AgentConfig, shutdown: impl std::future::Future<Output = ()>) -> anyhow::Result<()> {
    match AnyMission::load(&config.mission)? {
        AnyMission::D2(m) => serve(config, m, shutdown).await,
        AnyMission::D3(m) => serve(config, m, shutdown).await,
    }
}

/// Every input of the agent process.
// A fleet message is held inline: an event lives on the stack from its
// arrival to its match, once, and boxing it would add an allocation to
// every message for nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum Event<const D: usize> {
    /// The frames of the robot's sensor that arrived since the last
    /// decision, oldest first (never empty).
    Frames(Vec<SensorFrame<D>>),
    /// A valid message or liveliness change from the fleet, or a message
    /// from its robot (pose, motion status, photo).
    Fleet(FleetEvent),
    /// Asked to stop (a signal), or the fleet link closed.
    Shutdown,
    /// Lockstep: the frames waiting for their tick's barrier waited
    /// [`crate::lockstep::BARRIER_WAIT`].
    BarrierTimeout,
}

/// A photo asked for and not answered yet.
#[derive(Debug, Clone)]
struct Awaited {
    request: u64,
    predicted_gain: f64,
    asked_at_s: f64,
}

/// The agent's state between frames.
struct Robot<const D: usize> {
    agent: Agent<D>,
    id: Name,
    dimension: u8,
    map_seq: u64,
    /// Where `map_seq` started (no delta published while equal).
    map_base: u64,
    published_at: u64,
    photos: u32,
    state_seq: u64,
    path_length: f64,
    last_position: Option<Vector<D>>,
    /// Why it is done, once it is.
    done: Option<String>,
    assignment_epoch: u64,
    /// The coordinator said no region is left for this agent.
    no_region_left: bool,
    /// The last goal sent.
    goal: Option<SentGoal>,
    /// Where this process's goal numbers start.
    goal_base: u64,
    /// The last camera trigger's number.
    requests: u64,
    awaited: Option<Awaited>,
    /// The last camera request whose answer was taken in, and the state
    /// that counted it: the same answer again (a camera or a simulator
    /// that repeats it, not knowing whether the first arrived) is
    /// answered with that state again (its sequence unchanged: a receiver
    /// that has it drops the copy), not taken twice.
    answered_request: Option<(u64, Message)>,
    /// The newest pose the vehicle reported: stamp, position, heading, moving.
    pose: Option<(u64, Vector<D>, f64, bool)>,
    /// The newest frame decided on: sequence, stamp, time.
    frame: (u64, u64, f64),
    mode: Mode,
    /// What its link has delivered of each peer, and counted (for its state).
    heard: Vec<PeerDigest>,
    link: LinkStats,
}

/// Where this process's sequences start: microseconds since the Unix
/// epoch, so a restarted agent's messages sort after its previous
/// incarnation's (a peer keeps, per source, the highest sequence), and its
/// goals and camera triggers are numbered after the ones its vehicle and
/// camera last saw (under 2^53: exact in a JSON number).
fn sequence_base() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64)
}

impl<const D: usize> Robot<D> {
    fn new(agent: Agent<D>, id: Name) -> Self {
        let base = sequence_base();
        Robot {
            agent,
            id,
            dimension: D as u8,
            map_seq: base,
            map_base: base,
            published_at: 0,
            photos: 0,
            state_seq: base,
            path_length: 0.0,
            last_position: None,
            done: None,
            assignment_epoch: 0,
            no_region_left: false,
            goal: None,
            goal_base: base,
            requests: base,
            awaited: None,
            answered_request: None,
            pose: None,
            frame: (0, 0, 0.0),
            mode: Mode::Starting,
            heard: Vec::new(),
            link: LinkStats::default(),
        }
    }
}

/// A goal sent to the vehicle: its number, path and face.
type SentGoal = (u64, Vec<[f64; 3]>, Option<[f64; 3]>);

/// What the agent sends, in order: fleet messages and its robot's.
#[derive(Debug, Clone)]
enum Out {
    Fleet(Message),
    Robot(RobotMessage),
}

/// What the agent counted about its frames and its robot.
#[derive(Debug, Default, Clone, Copy)]
struct Tally {
    /// Frames integrated into the map.
    integrated: u64,
    /// Decisions taken (one per batch of frames).
    decisions: u64,
    /// Frames that repeated the tick last decided on (lockstep re-sends).
    repeated: u64,
    /// Photos the camera reported failed, or never answered.
    photos_failed: u64,
}

/// The agent process's state: its planning state (stepped on the loop's
/// thread, where the frames woke it), its link, and what it queued.
struct Service<const D: usize> {
    robot: Robot<D>,
    link: FleetLink,
    /// Peers' messages since the last frame, merged before the next.
    pending: Vec<Message>,
    /// The last tick decided on (in lockstep, or a tick other than 0), and
    /// the goal, trigger and state that answered it (sent again if the
    /// simulator asks again).
    answered: Option<(u64, Vec<Out>)>,
    busy: std::time::Duration,
    tally: Tally,
    /// In lockstep: the barriers, and the frames that wait for theirs
    /// (since when).
    lockstep: Option<Lockstep>,
    waiting: Option<(Vec<SensorFrame<D>>, tokio::time::Instant)>,
    /// Its state file on the robot, and when it was last written.
    state: Option<(StateFile, std::time::Instant)>,
}

/// How often the state file is written while the agent only maps (after
/// every photo, at once).
pub const SAVE_EVERY: std::time::Duration = std::time::Duration::from_secs(5);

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
    let identity = Identity {
        fleet: fleet.clone(),
        agent: id.clone(),
        mission: mission.spec.name.clone(),
        dimension: D as u8,
        target_points: mission.target.len(),
    };
    let state = match &config.state_dir {
        Some(dir) => {
            let file = StateFile::new(dir, identity)?;
            let saved = file.load()?;
            Some((file, saved))
        }
        None => {
            warn!(
                "{id}: no state_dir in its configuration: if this agent restarts, it starts its mission afresh \
                 (its photo numbers from 0 again, which its peers hold already)"
            );
            None
        }
    };
    let agent = mission.build_agent(Strategy::Bestshot, config.seed)?;
    let (link, events) = FleetLink::open(&config.zenoh, fleet.clone(), id.clone(), Role::Agent).await?;
    let mut me = Service {
        robot: Robot::new(agent, id.clone()),
        link,
        pending: Vec::new(),
        answered: None,
        busy: std::time::Duration::ZERO,
        tally: Tally::default(),
        lockstep: config.lockstep.then(Lockstep::default),
        waiting: None,
        state: None,
    };
    if let Some((file, saved)) = state {
        if let Some(s) = saved {
            me.resume(&s).map_err(|e| anyhow::anyhow!("{}: cannot resume from it: {e}", file.path().display()))?;
        }
        me.state = Some((file, std::time::Instant::now()));
    }
    if config.lockstep {
        // The world's barriers and the coordinator's answers.
        me.link.subscribe(bestshot_proto::keys::world_tick(&fleet)).await?;
        me.link.subscribe(bestshot_proto::keys::coordinator_tick(&fleet)).await?;
    }
    // The loop's thread subscribes to the robot's frames (iceoryx2 shared
    // memory) before the agent announces itself, so none is missed.
    let frames = Frames {
        node: sensor::agent_node_name(&fleet, &id),
        service: sensor::service_name(&fleet, &id, config.sensor.kind),
        kind: config.sensor.kind,
        limits: config.sensor,
    };
    let service = frames.service.clone();
    let (ready_tx, ready_rx) = tokio::sync::oneshot::channel();
    let (start_tx, start_rx) = tokio::sync::oneshot::channel();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel();
    let (done_tx, mut done_rx) = tokio::sync::oneshot::channel();
    let thread = std::thread::Builder::new()
        .name(format!("agent {id}"))
        .spawn(move || {
            let _ = done_tx.send(run_loop(frames, ready_tx, start_rx, events, stop_rx));
        })
        .map_err(|e| anyhow::anyhow!("cannot start the agent's loop thread: {e}"))?;
    let ready = ready_rx.await.map_err(|_| anyhow::anyhow!("the agent's loop thread ended before it subscribed"));
    if let Err(e) = ready.and_then(|r| r) {
        let _ = thread.join();
        return Err(e);
    }
    me.link.announce().await?;
    info!("agent {id} joined fleet {fleet} at {:?}", me.link.locators().await);
    if start_tx.send(me).is_err() {
        let _ = thread.join();
        anyhow::bail!("{service}: the agent's loop thread ended before it started");
    }
    tokio::pin!(shutdown);
    let done = tokio::select! {
        done = &mut done_rx => done,
        () = &mut shutdown => {
            let _ = stop_tx.send(());
            done_rx.await
        }
    };
    // It has sent its result: it ends now.
    let _ = thread.join();
    let (me, stats) = done.map_err(|_| anyhow::anyhow!("the agent's loop thread panicked"))??;
    if let (Some((file, _)), Some(snapshot)) = (&me.state, me.link.own_snapshot()) {
        if let Err(e) = file.save(&snapshot) {
            warn!("{id}: {e}");
        }
    }
    let (accepted, rejected) = me.link.counters().snapshot();
    let overflowed = me.link.counters().overflowed();
    info!("agent {id} leaving: {accepted} messages accepted, {rejected} dropped as invalid, {overflowed} lost to a full queue");
    {
        use std::sync::atomic::Ordering::Relaxed;
        let c = me.link.counters();
        let l = c.stats();
        info!(
            "agent {id} catch-up: published {} B of map deltas, coverage and records (a late joiner's replay of \
             the history); its snapshot is {} B now, served {} times; {} gaps, {} snapshots fetched ({} failed), \
             {} stale copies dropped, {} copies of the newest ignored, {} records sent again, {} reconnections",
            c.published_bytes.load(Relaxed),
            me.link.snapshot_bytes(),
            c.served.load(Relaxed),
            l.gaps,
            l.snapshots,
            c.snapshot_failures.load(Relaxed),
            c.stale.load(Relaxed),
            c.copies.load(Relaxed),
            c.resent.load(Relaxed),
            l.reconnects
        );
    }
    let busy = me.busy;
    let share = 100.0 * stats.receiving.as_secs_f64() / (stats.receiving + busy).as_secs_f64().max(1e-12);
    let t = me.tally;
    info!(
        "agent {id}: {} frames received over iceoryx2 service {} ({} missed, {} rejected, {} superseded by newer \
         frames in its buffer before the agent took them); {} integrated, {} decisions, {} candidate evaluations ({} scored, \
         the others known), {} paths planned ({} answered by the same inputs' last failure), {} repeated ticks \
         answered again, {} photos failed, {} lockstep ticks decided on without their whole barrier; receiving took {:.1} ms, {share:.2} % of the agent's busy time ({:.1} ms)",
        stats.received,
        service,
        stats.missed,
        stats.rejected,
        stats.superseded,
        t.integrated,
        t.decisions,
        me.robot.agent.swarm_work().0,
        me.robot.agent.swarm_work().1,
        me.robot.agent.replans(),
        me.robot.agent.repeated_failures(),
        t.repeated,
        t.photos_failed,
        me.lockstep.as_ref().map_or(0, |l| l.timeouts),
        stats.receiving.as_secs_f64() * 1e3,
        (stats.receiving + busy).as_secs_f64() * 1e3
    );
    me.link.close().await?;
    Ok(())
}

/// Where the agent's frames come from.
struct Frames {
    node: String,
    service: String,
    kind: SensorKind,
    limits: SensorConfig,
}

/// What the loop's thread hands back when it ends: the service (to close
/// its link on the runtime it was opened on) and the frames it counted.
type LoopEnd<const D: usize> = anyhow::Result<(Service<D>, FrameCounts)>;

/// The agent's loop, on the calling thread in a one-thread runtime: opens
/// the frame stream (says so on `ready`), takes the service from `start`,
/// and handles every event until it stops, `stop` resolves (or is
/// dropped), or its link closes.
fn run_loop<const D: usize>(
    frames: Frames,
    ready: tokio::sync::oneshot::Sender<anyhow::Result<()>>,
    start: tokio::sync::oneshot::Receiver<Service<D>>,
    mut events: FleetEvents,
    mut stop: tokio::sync::oneshot::Receiver<()>,
) -> LoopEnd<D> {
    let runtime = match tokio::runtime::Builder::new_current_thread().enable_all().build() {
        Ok(r) => r,
        Err(e) => {
            let e = anyhow::anyhow!("cannot build the agent loop's runtime: {e}");
            let _ = ready.send(Err(anyhow::anyhow!("{e}")));
            return Err(e);
        }
    };
    runtime.block_on(async move {
        let opened = match frames.kind {
            SensorKind::Depth => FrameStream::<SensorFrame<D>>::open(&frames.node, &frames.service, &frames.limits),
            SensorKind::Points => {
                FrameStream::<SensorFrame<D>>::open_points(&frames.node, &frames.service, &frames.limits)
            }
        };
        let mut stream = match opened {
            Ok(s) => {
                let _ = ready.send(Ok(()));
                s
            }
            Err(e) => {
                let _ = ready.send(Err(anyhow::anyhow!("{e}")));
                return Err(e.into());
            }
        };
        let mut me = start.await.map_err(|_| anyhow::anyhow!("the agent's service never started"))?;
        loop {
            let deadline = me.waiting.as_ref().map(|(_, since)| *since + crate::lockstep::BARRIER_WAIT);
            let event = next_event(&mut stop, &mut stream, &mut events, deadline).await?;
            if let Next::Stop = me.handle(event).await? {
                break;
            }
        }
        Ok((me, stream.stats().snapshot()))
    })
}

/// The next input as an [`Event`]; an error when the frame stream failed.
/// Fleet events come first when both are ready (a photo's answer before
/// the next frame).
async fn next_event<const D: usize>(
    stop: &mut tokio::sync::oneshot::Receiver<()>,
    frames: &mut FrameStream<SensorFrame<D>>,
    events: &mut FleetEvents,
    deadline: Option<tokio::time::Instant>,
) -> anyhow::Result<Event<D>> {
    let timeout = async {
        match deadline {
            Some(d) => tokio::time::sleep_until(d).await,
            None => std::future::pending().await,
        }
    };
    Ok(tokio::select! {
        biased;
        _ = stop => Event::Shutdown,
        e = events.recv() => e.map_or(Event::Shutdown, Event::Fleet),
        f = frames.recv() => Event::Frames(f?),
        () = timeout => Event::BarrierTimeout,
    })
}

impl<const D: usize> Service<D> {
    /// The one place that decides what an input does.
    async fn handle(&mut self, event: Event<D>) -> anyhow::Result<Next> {
        match event {
            Event::Shutdown => return Ok(Next::Stop),
            Event::Frames(frames) => self.on_frames(frames).await?,
            Event::BarrierTimeout => self.release(true).await?,
            Event::Fleet(FleetEvent::Message(
                m @ (Message::Map(_) | Message::Coverage(_) | Message::Assignment(_) | Message::Snapshot(_)),
            )) => {
                if self.lockstep.is_some() {
                    Lockstep::queue(&mut self.pending, m);
                    self.release(false).await?;
                } else {
                    self.pending.push(m);
                }
            }
            Event::Fleet(FleetEvent::Message(m @ (Message::Tick(_) | Message::Decided(_)))) => {
                if let Some(l) = self.lockstep.as_mut() {
                    l.absorb(&m);
                    self.release(false).await?;
                }
            }
            Event::Fleet(FleetEvent::Message(_)) => {}
            Event::Fleet(FleetEvent::Robot(m)) => self.on_robot(m).await?,
            Event::Fleet(FleetEvent::Alive(who)) => {
                info!("{who} is up");
                if let (Some(l), "coordinator") = (self.lockstep.as_mut(), who.as_str()) {
                    l.coordinator(true);
                }
            }
            Event::Fleet(FleetEvent::Lost(who)) if who.as_str() == "world" => {
                // A simulated robot does not outlive its world.
                info!("the simulated world is gone: stopping");
                return Ok(Next::Stop);
            }
            Event::Fleet(FleetEvent::Lost(who)) if who.as_str() == "coordinator" => {
                // Without a coordinator, work on alone: the current region,
                // then whatever the shared belief says is still uncovered.
                info!("the coordinator is gone: working on alone");
                self.robot.no_region_left = true;
                if let Some(l) = self.lockstep.as_mut() {
                    l.coordinator(false);
                    self.release(false).await?;
                }
            }
            Event::Fleet(FleetEvent::Lost(who)) => info!("{who} is gone"),
        }
        Ok(Next::Continue)
    }

    async fn send(&self, out: &[Out]) -> anyhow::Result<()> {
        for m in out {
            match m {
                Out::Fleet(m) => self.link.publish(m).await?,
                Out::Robot(m) => self.link.publish_robot(m).await?,
            }
        }
        Ok(())
    }

    /// Takes back what an earlier run of this agent published (its state
    /// file): its map evidence and photos' coverage into its planning
    /// state, everything into its snapshot, and its photo numbering after
    /// its last photo.
    fn resume(&mut self, s: &Snapshot) -> anyhow::Result<()> {
        self.link.restore(s)?;
        let r = &mut self.robot;
        let entered = r.agent.restore_own(&s.map, &s.coverage)?;
        // Restored cells are not news to the fleet.
        r.published_at = r.agent.own_map().map_version();
        let last = s.coverage.iter().map(|c| c.photo).chain(s.photos.iter().map(|p| p.photo)).max();
        r.photos = last.map_or(0, |n| n + 1);
        info!(
            "{} resumed its mission from its state file: {} map cells of its own, {} photos ({entered} into its \
             belief), its next photo is number {}",
            r.id,
            s.map.cells.len(),
            s.coverage.len(),
            r.photos
        );
        Ok(())
    }

    /// Writes the state file, with `out` in it, before `out` is sent: on a
    /// photo, or every [`SAVE_EVERY`] while the map grows. Written ahead,
    /// so that an agent killed just after it published a photo resumes
    /// after that photo's number (its peers and the judge already hold
    /// it). A failed write is logged: the mission goes on.
    fn persist(&mut self, out: &[Out]) {
        let Some((file, saved_at)) = &mut self.state else { return };
        let photo = out.iter().any(|o| matches!(o, Out::Fleet(Message::Photo(_))));
        let mapped = out.iter().any(|o| matches!(o, Out::Fleet(Message::Map(_))));
        if !(photo || (mapped && saved_at.elapsed() >= SAVE_EVERY)) {
            return;
        }
        *saved_at = std::time::Instant::now();
        for o in out {
            if let Out::Fleet(m) = o {
                self.link.keep_own(m);
            }
        }
        let Some(snapshot) = self.link.own_snapshot() else { return };
        if let Err(e) = file.save(&snapshot) {
            warn!("{}: {e}: a restart would lose what it published since the last write", self.robot.id);
        }
    }

    /// Integrates a batch of frames, decides on the newest, and sends the
    /// outcome.
    async fn on_frames(&mut self, mut frames: Vec<SensorFrame<D>>) -> anyhow::Result<()> {
        if self.lockstep.is_some() {
            once_each(&mut frames);
        }
        let Some(newest) = frames.last() else { return Ok(()) };
        let tick = newest.tick;
        // Ticks are the simulator's (a real robot's frames are all tick 0,
        // and no tick 0 is recorded as answered but in lockstep).
        if let Some((t, answer)) = &self.answered {
            if *t == tick {
                // The lockstep world asks again: answer again, never
                // step twice on one tick.
                self.tally.repeated += 1;
                return self.send(answer).await;
            }
        }
        if let (Some(_), Some((t, _))) = (&self.lockstep, &self.answered) {
            // A tick already answered, sent again before the next: its
            // frame is in the map once.
            let t = *t;
            frames.retain(|f| f.tick > t);
            if frames.is_empty() {
                return Ok(());
            }
        }
        if self.lockstep.is_some() {
            // Decided on once its tick's barrier is in ([`Self::release`]).
            match self.waiting.as_mut() {
                // The world sent the tick again: one wait, from the first,
                // and each frame integrated once.
                Some((waiting, _)) => {
                    for f in frames {
                        if !waiting.iter().any(|w| w.sequence == f.sequence) {
                            waiting.push(f);
                        }
                    }
                }
                None => self.waiting = Some((frames, tokio::time::Instant::now())),
            }
            return self.release(false).await;
        }
        let peers = std::mem::take(&mut self.pending);
        self.step_frames(frames, peers).await
    }

    /// Lockstep: decides on the waiting frames once what their tick's
    /// barrier lists is here, or, with `force` (the wait ran out), on what
    /// is here.
    async fn release(&mut self, force: bool) -> anyhow::Result<()> {
        let (Some(l), Some((frames, _))) = (self.lockstep.as_mut(), self.waiting.as_ref()) else { return Ok(()) };
        let tick = frames.last().map_or(0, |f| f.tick);
        if let Err(missing) = l.ready(&self.robot.id, tick, self.robot.assignment_epoch, &self.pending) {
            if !force {
                return Ok(());
            }
            l.timeouts += 1;
            warn!(
                "{}: tick {tick} waited {:?} for {missing}: deciding on what is here (this tick is not canonical)",
                self.robot.id,
                crate::lockstep::BARRIER_WAIT
            );
        }
        let peers = l.admit(tick, &mut self.pending, force);
        self.robot.heard = l.digest();
        let (frames, _) = self.waiting.take().expect("frames wait");
        self.step_frames(frames, peers).await
    }

    /// Merges `peers`, integrates `frames`, decides on the newest, and
    /// sends what it decided.
    async fn step_frames(&mut self, frames: Vec<SensorFrame<D>>, peers: Vec<Message>) -> anyhow::Result<()> {
        let tick = frames.last().map_or(0, |f| f.tick);
        let r = &mut self.robot;
        if self.lockstep.is_none() {
            r.heard = self.link.digest();
        }
        r.link = self.link.counters().stats();
        // Stepped on the loop's thread, which the frames woke: one wake-up
        // per frame.
        let started = std::time::Instant::now();
        let outgoing = step(r, peers, &frames);
        self.busy += started.elapsed();
        let (integrated, outgoing) = outgoing?;
        self.tally.integrated += integrated;
        self.tally.decisions += 1;
        self.persist(&outgoing);
        self.send(&outgoing).await?;
        if tick != 0 || self.lockstep.is_some() {
            let answer = outgoing.into_iter().filter(|o| matches!(o, Out::Robot(_) | Out::Fleet(Message::State(_))));
            self.answered = Some((tick, answer.collect()));
        }
        Ok(())
    }

    /// A message from its robot: a pose, a motion status, a photo.
    async fn on_robot(&mut self, m: RobotMessage) -> anyhow::Result<()> {
        let r = &mut self.robot;
        match m {
            RobotMessage::Pose(p) => {
                if r.pose.as_ref().is_none_or(|(stamp, ..)| p.stamp_ns >= *stamp) {
                    r.pose = Some((p.stamp_ns, to_vector::<D>(&p.position[..D]), p.heading, p.moving));
                }
            }
            RobotMessage::Status(s) => {
                let current = r.goal.as_ref().map(|g| g.0);
                if s.state == MotionState::Failed && Some(s.goal) == current {
                    warn!("{}'s vehicle could not follow goal {}: {}; planning afresh", r.id, s.goal, s.reason);
                    r.agent.drop_path();
                    r.goal = None;
                }
            }
            RobotMessage::Photo(p) => match photo_answer(r, &p)? {
                PhotoAnswer::Taken(out) => {
                    self.persist(&out);
                    self.send(&out).await?;
                }
                PhotoAnswer::Again(out) => {
                    info!("{}: the camera's answer to request {} came again: its state sent again", r.id, p.request);
                    self.send(&out).await?;
                }
                PhotoAnswer::Failed => {
                    self.tally.photos_failed += 1;
                    warn!("{}: photo request {} failed: {}", r.id, p.request, p.reason);
                }
                PhotoAnswer::NotAwaited => {
                    warn!("{}: the camera answered request {}, which is not awaited", r.id, p.request);
                }
            },
            RobotMessage::Goal(_) | RobotMessage::Trigger(_) => {}
        }
        Ok(())
    }
}

/// What a camera's answer calls for.
#[derive(Debug)]
enum PhotoAnswer {
    /// The photo awaited: its samples, record and state, to keep and send.
    Taken(Vec<Out>),
    /// An answer taken in already, repeated by whoever sent it (a camera,
    /// the simulator) that may have missed the state counting it: a state
    /// is dropped, not queued, on a congested link. The state again;
    /// nothing is taken twice.
    Again(Vec<Out>),
    /// The photo awaited was not taken.
    Failed,
    /// Not a request it waits for, nor the last one answered.
    NotAwaited,
}

/// Takes in the camera's answer `p`.
fn photo_answer<const D: usize>(r: &mut Robot<D>, p: &PhotoTaken) -> anyhow::Result<PhotoAnswer> {
    let Some(awaited) = r.awaited.clone().filter(|a| a.request == p.request) else {
        return Ok(match &r.answered_request {
            Some((request, counted)) if *request == p.request => PhotoAnswer::Again(vec![Out::Fleet(counted.clone())]),
            _ => PhotoAnswer::NotAwaited,
        });
    };
    r.awaited = None;
    if p.status == PhotoStatus::Failed {
        r.answered_request = Some((p.request, state(r)));
        return Ok(PhotoAnswer::Failed);
    }
    let out = photo_taken(r, &awaited, p)?;
    let counted = out.iter().rev().find_map(|o| match o {
        Out::Fleet(m @ Message::State(_)) => Some(m.clone()),
        _ => None,
    });
    r.answered_request = counted.map(|m| (p.request, m));
    Ok(PhotoAnswer::Taken(out))
}

/// Keeps the first of the frames that share a sequence number. The
/// lockstep world sends a frame again when its answer is slow; on a loaded
/// host the first and the repeat can reach the agent in one batch, and
/// the frame must be in the map once (a real robot's sensor numbers every
/// frame anew, but a restarted driver numbers from 0 again: hence lockstep
/// only).
fn once_each<const D: usize>(frames: &mut Vec<SensorFrame<D>>) {
    let mut seen = Vec::with_capacity(frames.len());
    frames.retain(|f| {
        let first = !seen.contains(&f.sequence);
        seen.push(f.sequence);
        first
    });
}

/// One batch of frames: merge the peers' messages, integrate every frame,
/// decide on the newest, and return how many frames were integrated and
/// what to send (map delta, goal or trigger, state).
fn step<const D: usize>(
    r: &mut Robot<D>,
    peers: Vec<Message>,
    frames: &[SensorFrame<D>],
) -> anyhow::Result<(u64, Vec<Out>)> {
    merge_peers(r, &peers);
    for frame in frames {
        let pose = frame.position;
        if let Some(last) = r.last_position {
            r.path_length += (pose - last).norm();
        }
        r.last_position = Some(pose);
        let beams: &[Beam<D>] = &frame.beams;
        r.agent.observe(&pose, beams)?;
    }
    let frame = frames.last().expect("a batch is never empty");
    r.frame = (frame.sequence, frame.timestamp_ns, frame.time_s);
    let mut out = Vec::new();
    out.extend(own_map_delta(r).map(Out::Fleet));
    act(r, frame, &mut out)?;
    out.push(Out::Fleet(state(r)));
    Ok((frames.len() as u64, out))
}

/// The agent's state now.
fn state<const D: usize>(r: &mut Robot<D>) -> Message {
    r.state_seq += 1;
    let (position, heading) = match (r.pose, r.last_position) {
        (Some((stamp, p, h, _)), _) if stamp >= r.frame.1 => (p, h),
        (_, Some(p)) => (p, r.pose.map_or(0.0, |x| x.2)),
        _ => (Vector::<D>::zeros(), 0.0),
    };
    Message::State(AgentState {
        agent: r.id.clone(),
        seq: r.state_seq,
        time_s: r.frame.2,
        position: position.iter().copied().collect(),
        heading,
        mode: r.mode,
        region: r.agent.focus(),
        region_left: r.agent.region_left(),
        photos: r.photos,
        path_length_m: r.path_length,
        finished: r.agent.finished_regions().to_vec(),
        assignment_epoch: r.assignment_epoch,
        frame: r.frame.0,
        note: r.done.clone().unwrap_or_default(),
        map_seq: if r.map_seq > r.map_base { r.map_seq } else { 0 },
        heard: r.heard.clone(),
        link: r.link,
    })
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
            Message::Snapshot(s) => merge_snapshot(r, s),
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

/// Merges a peer's snapshot (catch-up): its map, as a delta, and its
/// photos' coverage, by the same rules as the messages it repeats.
fn merge_snapshot<const D: usize>(r: &mut Robot<D>, s: &Snapshot) -> Result<(), bestshot_core::CoreError> {
    if !s.map.cells.is_empty() {
        r.agent.merge_peer_map(&s.map)?;
    }
    let mut new = 0;
    for c in &s.coverage {
        new += usize::from(r.agent.merge_peer_coverage(c)?);
    }
    info!(
        "{} caught up with {}: {} map cells to sequence {}, {} photos ({new} new)",
        r.id,
        s.source,
        s.map.cells.len(),
        s.map.seq,
        s.coverage.len()
    );
    Ok(())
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

/// A goal for the vehicle, unless it only repeats the last one (the same
/// path, or what is left of it as the vehicle follows it, and face).
fn goal<const D: usize>(r: &mut Robot<D>, path: &[Vector<D>], face: &Vector<D>) -> Option<Out> {
    let path: Vec<[f64; 3]> = path.iter().map(to3).collect();
    let face = Some(to3(face));
    if let Some((_, last, last_face)) = &r.goal {
        if *last_face == face && last.ends_with(&path) && (!path.is_empty() || last.is_empty()) {
            return None;
        }
    }
    let number = r.goal.as_ref().map_or(r.goal_base + 1, |g| g.0 + 1);
    r.goal = Some((number, path.clone(), face));
    Some(Out::Robot(RobotMessage::Goal(Goal {
        contract: CONTRACT_VERSION,
        robot: r.id.clone(),
        goal: number,
        stamp_ns: r.frame.1,
        frame: MISSION_FRAME.into(),
        path,
        face,
    })))
}

/// Decides on the newest frame: a goal for the vehicle, a trigger for the
/// camera, or nothing (waiting for a photo, done).
fn act<const D: usize>(r: &mut Robot<D>, frame: &SensorFrame<D>, out: &mut Vec<Out>) -> anyhow::Result<()> {
    // Plan from the newest pose there is: the vehicle's, if newer than the frame's.
    let (pose, heading, moving) = match r.pose {
        Some((stamp, p, h, m)) if stamp > frame.timestamp_ns => (p, h, m),
        _ => (frame.position, frame.heading, frame.moving),
    };
    if r.done.is_some() {
        r.mode = Mode::Done;
        return Ok(());
    }
    if let Some(a) = &r.awaited {
        if frame.time_s - a.asked_at_s <= PHOTO_TIMEOUT_S {
            return Ok(()); // holding for the camera
        }
        warn!("{}: the camera did not answer photo request {} within {PHOTO_TIMEOUT_S} s", r.id, a.request);
        r.awaited = None;
    }
    match r.agent.decide(&pose, heading)? {
        Decision::Move(path) => {
            r.mode = Mode::Moving;
            out.extend(goal(r, &path[1..], &r.agent.look_at()));
        }
        Decision::Capture { look_at, .. } if moving => {
            // Stop and turn the sensor to the target, then confirm the shot
            // on what it sees.
            r.mode = Mode::Capturing;
            out.extend(goal(r, &[], &look_at));
        }
        Decision::Capture { look_at, predicted } => {
            r.mode = Mode::Capturing;
            out.extend(goal(r, &[], &look_at));
            r.requests += 1;
            r.awaited = Some(Awaited { request: r.requests, predicted_gain: predicted.gain, asked_at_s: frame.time_s });
            out.push(Out::Robot(RobotMessage::Trigger(PhotoRequest {
                contract: CONTRACT_VERSION,
                robot: r.id.clone(),
                request: r.requests,
                stamp_ns: frame.timestamp_ns,
                frame: MISSION_FRAME.into(),
                position: to3(&pose),
                look_at: to3(&look_at),
            })));
        }
        Decision::Done(reason) if r.assignment_epoch > 0 && !r.no_region_left => {
            // A coordinator is splitting the work and has not said that
            // nothing is left: wait (idle) for its next assignment.
            tracing::debug!("{} idle: {reason}", r.id);
            r.mode = Mode::Idle;
            out.extend(goal(r, &[], &r.agent.look_at()));
        }
        Decision::Done(reason) => {
            info!("{} done: {reason}", r.id);
            r.mode = Mode::Done;
            r.done = Some(reason);
            out.extend(goal(r, &[], &r.agent.look_at()));
        }
    }
    Ok(())
}

/// The camera took the awaited photo: its samples enter the belief, its
/// coverage and record (and the agent's state) are returned to send.
fn photo_taken<const D: usize>(r: &mut Robot<D>, awaited: &Awaited, p: &PhotoTaken) -> anyhow::Result<Vec<Out>> {
    let pose = to_vector::<D>(&p.position[..D]);
    let look_at = to_vector::<D>(&p.look_at[..D]);
    let (score, samples) = r.agent.capture(&pose, &look_at)?;
    let photo = r.photos;
    r.photos += 1;
    let mut out = vec![Out::Fleet(Message::Coverage(CoverageSamples {
        source: r.id.clone(),
        photo,
        dimension: r.dimension,
        samples: samples.iter().map(|s| CoverageSample { point: to3(&s.x), value: s.y as f32, site: s.site }).collect(),
    }))];
    out.push(Out::Fleet(Message::Photo(PhotoRecord {
        source: r.id.clone(),
        photo,
        time_s: p.stamp_ns as f64 * 1e-9,
        position: pose.iter().copied().collect(),
        look_at: look_at.iter().copied().collect(),
        gamma_d: score.gamma_d.clamp(0.0, 1.0),
        gamma_s: score.gamma_s.clamp(0.0, 1.0),
        predicted_gain: awaited.predicted_gain,
        region: r.agent.focus(),
        image: p.image.clone(),
    })));
    info!(
        "{} photo {photo} (camera's {:?}, request {}): G {:.2}, predicted gain {:.1}",
        r.id, p.id, p.request, score.g, awaited.predicted_gain
    );
    out.push(Out::Fleet(state(r)));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(sequence: u64, tick: u64) -> SensorFrame<2> {
        SensorFrame {
            sequence,
            tick,
            timestamp_ns: tick * 500_000_000,
            time_s: tick as f64 * 0.5,
            position: Vector::<2>::new(sequence as f64, 0.0),
            heading: 0.0,
            moving: false,
            beams: Vec::new(),
        }
    }

    #[test]
    fn a_frame_and_its_repeat_in_one_batch_are_integrated_once() {
        let mut batch = vec![frame(7, 3), frame(7, 3), frame(8, 4), frame(7, 3), frame(8, 4)];
        once_each(&mut batch);
        let kept: Vec<(u64, u64)> = batch.iter().map(|f| (f.sequence, f.tick)).collect();
        assert_eq!(kept, [(7, 3), (8, 4)]);
        let mut distinct = vec![frame(1, 1), frame(2, 2)];
        once_each(&mut distinct);
        assert_eq!(distinct.len(), 2);
    }

    /// A robot before a 10 m wall across y = 30 (x 15-25), waiting for the
    /// camera's answer to request 5.
    fn robot_awaiting_a_photo() -> Robot<2> {
        use bestshot_core::camera::CameraParams;
        use bestshot_core::scorer::{Method, Scorer};
        use bestshot_core::target::Target;
        let wall = [
            Vector::<2>::new(15.0, 30.0),
            Vector::<2>::new(25.0, 30.0),
            Vector::<2>::new(25.0, 31.0),
            Vector::<2>::new(15.0, 31.0),
        ];
        let target = Target::from_polygons(&[wall.to_vec()], 0.5).unwrap();
        let camera = CameraParams {
            fov_deg: vec![90.0],
            range: 25.0,
            rays: vec![64],
            capture_radius: 0.4,
            obstacle_radius: Some(0.75),
        };
        let scorer = Scorer::new(target, &camera, Default::default(), Default::default(), Method::Fast).unwrap();
        let planner = Box::new(crate::planners::HybridAStarPlanner::default());
        let hi = Vector::<2>::new(40.0, 50.0);
        let agent = Agent::new(Default::default(), scorer, planner, 1.0, Vector::<2>::zeros(), hi, 7).unwrap();
        let mut r = Robot::new(agent, Name::new("agent", "r0").unwrap());
        r.awaited = Some(Awaited { request: 5, predicted_gain: 10.0, asked_at_s: 1.0 });
        r
    }

    fn answer(request: u64, status: PhotoStatus) -> PhotoTaken {
        PhotoTaken {
            contract: CONTRACT_VERSION,
            robot: Name::new("agent", "r0").unwrap(),
            request,
            stamp_ns: 1_000_000_000,
            status,
            id: "r0_000".into(),
            frame: MISSION_FRAME.into(),
            position: [20.0, 20.0, 0.0],
            look_at: [20.0, 30.0, 0.0],
            image: String::new(),
            reason: String::new(),
        }
    }

    fn states(out: &[Out]) -> Vec<u32> {
        out.iter().filter_map(|o| if let Out::Fleet(Message::State(s)) = o { Some(s.photos) } else { None }).collect()
    }

    #[test]
    fn a_cameras_answer_that_comes_again_is_answered_with_the_state_and_taken_once() {
        let mut r = robot_awaiting_a_photo();
        let PhotoAnswer::Taken(first) = photo_answer(&mut r, &answer(5, PhotoStatus::Taken)).unwrap() else {
            panic!("the awaited photo was not taken in");
        };
        assert!(first.iter().any(|o| matches!(o, Out::Fleet(Message::Photo(p)) if p.photo == 0)));
        assert_eq!(states(&first), [1]);
        // The same answer again (the simulator missed the state): the state
        // again, counting the one photo; no second record.
        for _ in 0..2 {
            let PhotoAnswer::Again(out) = photo_answer(&mut r, &answer(5, PhotoStatus::Taken)).unwrap() else {
                panic!("a repeated answer was not answered with the state");
            };
            assert_eq!(states(&out), [1]);
            assert_eq!(out.len(), 1, "only the state");
            assert_eq!(r.photos, 1);
            // The very state that counted it (its sequence too): a
            // receiver that has it drops the copy.
            assert_eq!(format!("{:?}", out.last()), format!("{:?}", first.last()));
        }
        // An answer to a request never made is no photo.
        assert!(matches!(photo_answer(&mut r, &answer(6, PhotoStatus::Taken)).unwrap(), PhotoAnswer::NotAwaited));
        assert_eq!(r.photos, 1);
    }

    #[test]
    fn a_failed_photo_is_counted_once_and_its_repeat_answered_with_the_state() {
        let mut r = robot_awaiting_a_photo();
        assert!(matches!(photo_answer(&mut r, &answer(5, PhotoStatus::Failed)).unwrap(), PhotoAnswer::Failed));
        let PhotoAnswer::Again(out) = photo_answer(&mut r, &answer(5, PhotoStatus::Failed)).unwrap() else {
            panic!("a repeated answer was not answered with the state");
        };
        assert_eq!(states(&out), [0]);
    }
}
