//! The world's lockstep loop: frames out over iceoryx2, and the robot-side
//! contract over Zenoh (`bestshot_proto::robot`): each robot's goals and
//! camera triggers in, its poses, motion status and photos out, carried out
//! on the shared vehicle and judge (`bestshot_sim::vehicle`). The world
//! uses nothing a real robot's drivers do not: a tick ends when every
//! agent's state names the tick's frame.

use super::*;
use bestshot_sim::sensor::Scan;
use rayon::prelude::*;

/// How long the world waits for one robot's answer before dropping it.
pub(super) const TICK_TIMEOUT: Duration = Duration::from_secs(120);
/// How long the world waits for the coordinator's answer to a barrier
/// before it goes on without (the coordinator restarting, say: that tick
/// is then not canonical).
pub(super) const DECIDED_WAIT: Duration = Duration::from_secs(2);

pub(super) struct SimRobot<const D: usize> {
    pub(super) id: Name,
    pub(super) vehicle: SimVehicle<D>,
    pub(super) look_at: Vector<D>,
    pub(super) photos: usize,
    pub(super) active: bool,
    pub(super) end_reason: String,
    pub(super) fleet_bytes: usize,
    pub(super) lost_at_s: Option<f64>,
    /// Its vehicle no longer moves (`--fault freeze:...`).
    pub(super) frozen: bool,
    /// Its sensor's shared-memory publisher (`None`: free-running, the
    /// robot's own process publishes).
    pub(super) sensor: Option<SensorOut>,
    pub(super) frame_seq: u64,
    /// Frames its own process published (free-running).
    pub(super) frames_published: u64,
    pub(super) frame_service: String,
    /// Its simulated robot's process (free-running).
    pub(super) vehicle_child: Option<Child>,
    /// The last goal it was given (0: none), and the motion state reported.
    pub(super) goal: u64,
    /// The last photo request its camera took (0: none): a request sent
    /// again, late, is not a second photo.
    pub(super) last_request: u64,
    pub(super) reported: Option<(u64, MotionState)>,
    pub(super) recorder: Option<std::io::BufWriter<std::fs::File>>,
    /// Its agent's process (`None`: not ours to start, `bestshot judge`).
    pub(super) child: Option<Child>,
    /// Its agent's seed (a restarted agent is given it again).
    pub(super) agent_seed: u64,
}

impl<const D: usize> SimRobot<D> {
    /// A robot standing at `start`, looking at `look_at`, not started.
    pub(super) fn new(
        id: Name,
        start: Vector<D>,
        look_at: Vector<D>,
        sensor: Option<SensorOut>,
        frame_service: String,
    ) -> Self {
        SimRobot {
            id,
            vehicle: SimVehicle::new(start),
            look_at,
            photos: 0,
            active: true,
            end_reason: String::new(),
            fleet_bytes: 0,
            lost_at_s: None,
            frozen: false,
            sensor,
            frame_seq: 0,
            frames_published: 0,
            frame_service,
            vehicle_child: None,
            goal: 0,
            last_request: 0,
            reported: None,
            recorder: None,
            agent_seed: 0,
            child: None,
        }
    }

    /// Its row of the report, after `t` simulated seconds.
    pub(super) fn report(&self, t: f64) -> RobotReport {
        RobotReport {
            id: self.id.to_string(),
            photos: self.photos,
            path_length_m: self.vehicle.path_length,
            collisions: self.vehicle.collisions,
            end_reason: self.end_reason.clone(),
            fleet_bytes: self.fleet_bytes,
            fleet_bytes_per_s: self.fleet_bytes as f64 / t.max(1e-9),
            lost_at_s: self.lost_at_s,
            frames_published: self.sensor.as_ref().map_or(self.frames_published, SensorOut::sent),
            frame_service: self.frame_service.clone(),
        }
    }
}

/// One robot's sensor publisher in the world: depth images or point clouds.
pub(super) enum SensorOut {
    Depth(FramePublisher<Depth>),
    Points(FramePublisher<Points>),
}

/// One tick's frame of one robot (kept to publish again).
pub(super) enum WorldFrame {
    Depth(DepthFrameHeader, Vec<f32>),
    Points(PointCloudHeader, Vec<CloudPoint>),
}

impl SensorOut {
    pub(super) fn open(kind: SensorKind, fleet: &Name, id: &Name, limits: &SensorConfig) -> Result<Self, ShmError> {
        let node = sensor::world_node_name(fleet, id);
        let service = sensor::service_name(fleet, id, kind);
        Ok(match kind {
            SensorKind::Depth => SensorOut::Depth(FramePublisher::open(&node, &service, limits)?),
            SensorKind::Points => SensorOut::Points(FramePublisher::open(&node, &service, limits)?),
        })
    }

    pub(super) fn publish(&mut self, frame: &WorldFrame) -> Result<(), ShmError> {
        match (self, frame) {
            (SensorOut::Depth(p), WorldFrame::Depth(h, d)) => p.publish(h, d),
            (SensorOut::Points(p), WorldFrame::Points(h, d)) => p.publish(h, d),
            (out, _) => Err(ShmError { service: out.service().to_string(), what: "wrong kind of frame".into() }),
        }
    }

    pub(super) fn kind(&self) -> SensorKind {
        match self {
            SensorOut::Depth(_) => SensorKind::Depth,
            SensorOut::Points(_) => SensorKind::Points,
        }
    }

    pub(super) fn sent(&self) -> u64 {
        match self {
            SensorOut::Depth(p) => p.sent(),
            SensorOut::Points(p) => p.sent(),
        }
    }

    pub(super) fn service(&self) -> &str {
        match self {
            SensorOut::Depth(p) => p.service(),
            SensorOut::Points(p) => p.service(),
        }
    }
}

/// What the world hears during the mission (beside the commands).
pub(super) struct Heard {
    pub(super) assignments: Vec<AssignmentRecord>,
    /// The photo records heard, once each: (robot, photo).
    pub(super) photo_records: std::collections::BTreeSet<(Name, u32)>,
    pub(super) fused_maps: PeerMaps,
    /// Every state and liveliness change heard, with the wall clock
    /// (`timeline.jsonl`: how long the fleet took to notice a fault and to
    /// converge after it).
    pub(super) timeline: Vec<serde_json::Value>,
}

/// Seconds since the Unix epoch, now.
pub(super) fn unix_s() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

impl Heard {
    /// Nothing heard yet.
    pub(super) fn new() -> Self {
        Heard {
            assignments: Vec::new(),
            photo_records: Default::default(),
            fused_maps: PeerMaps::default(),
            timeline: Vec::new(),
        }
    }

    /// Accounts and records one fleet message heard at time `t` (the link
    /// dropped stale states and assignments already); returns the photo
    /// records it heard for the first time.
    pub(super) fn absorb<const D: usize>(
        &mut self,
        robots: &mut [SimRobot<D>],
        m: &Message,
        t: f64,
    ) -> Vec<bestshot_proto::PhotoRecord> {
        // What each robot published, once: not the snapshots it served to
        // catch-up queries, nor a record sent again until acknowledged
        // (both follow the wall clock, and a report's bytes do not).
        let first = match m {
            Message::Photo(p) => !self.photo_records.contains(&(p.source.clone(), p.photo)),
            Message::Snapshot(_) => false,
            _ => true,
        };
        if first {
            account(robots, m);
        }
        self.assignments.extend(AssignmentRecord::from_message(m, t));
        let mut new = Vec::new();
        match m {
            Message::State(s) => self.timeline.push(serde_json::json!({
                "unix_s": unix_s(),
                "t": t,
                "agent": s.agent,
                "mode": s.mode,
                "region": s.region,
                "epoch": s.assignment_epoch,
                "photos": s.photos,
                "map_seq": s.map_seq,
                "heard": s.heard,
                "link": s.link,
            })),
            Message::Photo(p) => new.push(p.clone()),
            Message::Map(d) => {
                self.fused_maps.apply(d);
            }
            Message::Snapshot(s) => {
                self.fused_maps.apply(&s.map);
                new.extend(s.photos.iter().cloned());
            }
            _ => {}
        }
        new.retain(|p| self.photo_records.insert((p.source.clone(), p.photo)));
        new
    }
}

/// Waits until every agent and the coordinator are up; returns what else
/// it heard meanwhile, in order. A judge that joins a fleet already at
/// work (a robot that starts late) must judge the photos taken before it
/// saw the whole fleet: it hands these on instead of dropping them.
pub(super) async fn wait_for_fleet<const D: usize>(
    events: &mut FleetEvents,
    robots: &mut [SimRobot<D>],
    out: &Path,
) -> anyhow::Result<Vec<FleetEvent>> {
    let mut held = Vec::new();
    let mut alive: std::collections::BTreeSet<Name> = Default::default();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    let coordinator = Name::new("id", "coordinator")?;
    while robots.iter().any(|r| !alive.contains(&r.id)) || !alive.contains(&coordinator) {
        match tokio::time::timeout_at(deadline, events.recv()).await {
            Ok(Some(FleetEvent::Alive(who))) => {
                alive.insert(who);
            }
            Ok(Some(e)) => held.push(e),
            Ok(None) => anyhow::bail!("the world's link closed"),
            Err(_) => {
                for r in robots.iter_mut() {
                    if let Some(Ok(Some(status))) = r.child.as_mut().map(Child::try_wait) {
                        anyhow::bail!("agent {} exited with {status}; see {}/logs/{}.log", r.id, out.display(), r.id);
                    }
                }
                anyhow::bail!("agents did not come up within 60 s");
            }
        }
    }
    info!("all {} agents and the coordinator are up", robots.len());
    Ok(held)
}

/// Casts every active robot's sensor frame for `tick` (ray casting: a
/// blocking section, off the async executor's hands) and publishes it.
pub(super) fn publish_frames<const D: usize>(
    world: &World<D>,
    sensor: &DepthSensor<D>,
    rng: &mut Rng,
    robots: &mut [SimRobot<D>],
    t: f64,
    tick: u64,
) -> anyhow::Result<Vec<(Name, WorldFrame)>> {
    tokio::task::block_in_place(|| {
        // Every robot's rays side by side (the frames were a serial part of
        // each tick, the agents waiting), then the noise robot by robot,
        // from the one stream of draws in the order it always had.
        let views: Vec<(Vector<D>, Vector<D>)> = robots
            .iter()
            .filter(|r| r.active)
            .map(|r| (r.vehicle.pose, r.vehicle.sensor_forward(&r.look_at)))
            .collect();
        let scans: Vec<Scan<D>> = views.par_iter().map(|(p, forward)| sensor.scan(world, p, forward)).collect();
        let mut frames = Vec::new();
        for (r, scan) in robots.iter_mut().filter(|r| r.active).zip(scans) {
            let frame = sensor_frame(sensor, rng, r, t, tick, scan)?;
            r.sensor.as_mut().expect("a lockstep robot's sensor").publish(&frame)?;
            frames.push((r.id.clone(), frame));
        }
        Ok(frames)
    })
}

/// One robot's frame for this tick, of the rays `scan` cast from it: a
/// depth image or a point cloud (recorded with `--record-frames`).
pub(super) fn sensor_frame<const D: usize>(
    sensor: &DepthSensor<D>,
    rng: &mut Rng,
    r: &mut SimRobot<D>,
    t: f64,
    tick: u64,
    scan: Scan<D>,
) -> anyhow::Result<WorldFrame> {
    r.frame_seq += 1;
    let kind = r.sensor.as_ref().map_or(SensorKind::Depth, SensorOut::kind);
    let frame = frame_of_scan(sensor, rng, &r.vehicle, &r.look_at, scan, kind, r.frame_seq, t, tick);
    if let (Some(rec), WorldFrame::Depth(header, depths)) = (r.recorder.as_mut(), &frame) {
        record::write_record(rec, header, depths).context("cannot record a frame")?;
    }
    Ok(frame)
}

/// The frame a vehicle's sensor takes at time `t`: a depth image or a
/// point cloud, facing the direction of travel while moving, `look_at`
/// otherwise.
#[allow(clippy::too_many_arguments)]
pub(super) fn make_frame<const D: usize>(
    world: &World<D>,
    sensor: &DepthSensor<D>,
    rng: &mut Rng,
    v: &SimVehicle<D>,
    look_at: &Vector<D>,
    kind: SensorKind,
    sequence: u64,
    t: f64,
    tick: u64,
) -> WorldFrame {
    let scan = sensor.scan(world, &v.pose, &v.sensor_forward(look_at));
    frame_of_scan(sensor, rng, v, look_at, scan, kind, sequence, t, tick)
}

/// [`make_frame`] of the rays `scan` cast from the vehicle.
#[allow(clippy::too_many_arguments)]
fn frame_of_scan<const D: usize>(
    sensor: &DepthSensor<D>,
    rng: &mut Rng,
    v: &SimVehicle<D>,
    look_at: &Vector<D>,
    scan: Scan<D>,
    kind: SensorKind,
    sequence: u64,
    t: f64,
    tick: u64,
) -> WorldFrame {
    let forward = v.sensor_forward(look_at);
    let flags = if v.travel.is_some() { sensor::FLAG_MOVING } else { 0 };
    match kind {
        SensorKind::Depth => {
            let [width, height] = sensor.rays();
            let depths = sensor.depths_of(scan, rng);
            let header = DepthFrameHeader {
                magic: sensor::MAGIC,
                layout_version: sensor::LAYOUT_VERSION,
                width: width as u32,
                height: height as u32,
                dimension: D as u32,
                flags,
                sequence,
                timestamp_ns: (t * 1e9) as u64,
                tick,
                position: to3(&v.pose),
                forward: to3(&forward),
                heading: v.heading,
                fov: sensor.fov(),
                max_range: sensor.range(),
            };
            WorldFrame::Depth(header, depths)
        }
        SensorKind::Points => {
            // A point per ray: its end, relative to the sensor; a ray with
            // no return within range ends at maximum range.
            let points: Vec<CloudPoint> = sensor
                .frame_of(&v.pose, scan, rng)
                .iter()
                .map(|b| {
                    let [x, y, z] = to3(&(b.end - v.pose));
                    let flags = if b.hit { sensor::POINT_HIT } else { 0 };
                    CloudPoint { x: x as f32, y: y as f32, z: z as f32, flags }
                })
                .collect();
            let header = PointCloudHeader {
                magic: sensor::CLOUD_MAGIC,
                layout_version: sensor::LAYOUT_VERSION,
                dimension: D as u32,
                flags,
                points: points.len() as u32,
                reserved: 0,
                sequence,
                timestamp_ns: (t * 1e9) as u64,
                tick,
                origin: to3(&v.pose),
                heading: v.heading,
                max_range: sensor.range(),
            };
            WorldFrame::Points(header, points)
        }
    }
}

/// What the agents answered to one tick: their goals, triggers and
/// states, as they came.
#[derive(Debug, Default)]
pub(super) struct Answers {
    pub(super) goals: BTreeMap<Name, Goal>,
    pub(super) triggers: BTreeMap<Name, Vec<PhotoRequest>>,
    pub(super) states: BTreeMap<Name, AgentState>,
}

/// Waits until every active robot's agent has published a state for which
/// `answered(robot, state)` holds, taking its goals and triggers as they
/// come and re-sending `frames` that got no answer, and `again` (a
/// camera's answer: the agent answers a repeat with the state that
/// counted it, as it answers a repeated frame with its answer) while any
/// robot has not answered; a robot
/// lost or silent past [`TICK_TIMEOUT`] is dropped from the simulation.
#[allow(clippy::too_many_arguments)]
pub(super) async fn collect_answers<const D: usize>(
    link: &FleetLink,
    events: &mut FleetEvents,
    robots: &mut [SimRobot<D>],
    frames: &[(Name, WorldFrame)],
    again: &[RobotMessage],
    heard: &mut Heard,
    answers: &mut Answers,
    t: f64,
    resend_after: Duration,
    what: &str,
    answered: impl Fn(&SimRobot<D>, &AgentState) -> bool,
) -> anyhow::Result<()> {
    let waiting = |answers: &Answers, robots: &[SimRobot<D>]| {
        robots.iter().filter(|r| r.active && !answers.states.get(&r.id).is_some_and(|s| answered(r, s))).count()
    };
    let deadline = tokio::time::Instant::now() + TICK_TIMEOUT;
    let mut resend_at = tokio::time::Instant::now() + resend_after;
    while waiting(answers, robots) > 0 {
        if tokio::time::Instant::now() >= resend_at {
            // A frame can be lost to a subscription still propagating: ask
            // again (agents answer a repeated tick without stepping).
            for (id, frame) in frames {
                if let Some(r) = robots.iter_mut().find(|r| r.id == *id && r.active) {
                    if !answers.states.get(id).is_some_and(|s| answered(r, s)) {
                        if let Some(out) = r.sensor.as_mut() {
                            out.publish(frame)?;
                        }
                    }
                }
            }
            for m in again {
                link.publish_robot(m).await?;
            }
            resend_at = tokio::time::Instant::now() + resend_after;
        }
        match tokio::time::timeout_at(deadline.min(resend_at), events.recv()).await {
            Ok(Some(FleetEvent::Message(m))) => {
                heard.absorb(robots, &m, t);
                if let Message::State(s) = m {
                    answers.states.insert(s.agent.clone(), s);
                }
            }
            Ok(Some(FleetEvent::Robot(RobotMessage::Goal(g)))) => {
                // An answer sent again (the agent answers a frame sent again)
                // can come after the newer one: the newest goal stands.
                if answers.goals.get(&g.robot).is_none_or(|o| g.goal > o.goal) {
                    answers.goals.insert(g.robot.clone(), g);
                }
            }
            Ok(Some(FleetEvent::Robot(RobotMessage::Trigger(q)))) => {
                let list = answers.triggers.entry(q.robot.clone()).or_default();
                if !list.iter().any(|x| x.request == q.request) {
                    list.push(q);
                }
            }
            Ok(Some(FleetEvent::Lost(who))) => mark_lost(robots, &who, t),
            Ok(Some(_)) => {}
            Ok(None) => anyhow::bail!("the world's link closed"),
            Err(_) if tokio::time::Instant::now() < deadline => {}
            Err(_) => {
                for r in robots.iter_mut().filter(|r| r.active) {
                    if !answers.states.get(&r.id).is_some_and(|s| answered(r, s)) {
                        warn!("agent {} did not answer {what} within {TICK_TIMEOUT:?}; dropped", r.id);
                        r.active = false;
                        r.end_reason = "no answer".into();
                    }
                }
            }
        }
    }
    Ok(())
}

/// Takes the photo a trigger asks for: judges it, renders it, and returns
/// the camera's answer and the report's row (a blocking section, off the
/// async executor's hands).
pub(super) fn take_photo<const D: usize>(
    world: &World<D>,
    judge: &mut Judge,
    r: &mut SimRobot<D>,
    q: &PhotoRequest,
    t: f64,
    out: &Path,
) -> anyhow::Result<(PhotoTaken, FleetPhoto)> {
    let n = r.photos;
    r.look_at = to_vector::<D>(&q.look_at[..D]);
    let shot = judge.photograph(world, robots_index(&r.id), &mut r.vehicle, &r.look_at);
    let pose = r.vehicle.pose;
    let image = format!("photos/{}_{n:03}.png", r.id);
    tokio::task::block_in_place(|| -> anyhow::Result<()> {
        let p = report_photo(world, &pose, &r.look_at);
        Canvas::from_rgb(p.width, p.height, p.rgb)?.save_png(&out.join(&image))
    })?;
    info!(
        "{} photo {n} at {:?}: shows {} target points, {} new",
        r.id,
        pose.iter().map(|v| (v * 10.0).round() / 10.0).collect::<Vec<_>>(),
        shot.captured.len(),
        shot.new_points
    );
    r.photos += 1;
    let taken = PhotoTaken {
        contract: CONTRACT_VERSION,
        robot: r.id.clone(),
        request: q.request,
        stamp_ns: (t * 1e9) as u64,
        status: PhotoStatus::Taken,
        id: format!("{}_{n:03}", r.id),
        frame: MISSION_FRAME.into(),
        position: to3(&pose),
        look_at: to3(&r.look_at),
        // Where the agent, which serves it, finds it (another process).
        image: std::path::absolute(out.join(&image))?.to_string_lossy().into_owned(),
        reason: String::new(),
    };
    let row = FleetPhoto {
        robot: r.id.to_string(),
        photo: n as u32,
        position: pose.iter().copied().collect(),
        look_at: r.look_at.iter().copied().collect(),
        time_s: t,
        captured_points: shot.captured.len(),
        new_points: shot.new_points,
        already_by_others: shot.already_by_others,
        image,
    };
    Ok((taken, row))
}

/// A simulated vehicle's pose, as the contract reports it.
pub(super) fn pose_of<const D: usize>(id: &Name, v: &SimVehicle<D>, stamp_ns: u64) -> RobotMessage {
    RobotMessage::Pose(Pose {
        contract: CONTRACT_VERSION,
        robot: id.clone(),
        stamp_ns,
        frame: MISSION_FRAME.into(),
        position: to3(&v.pose),
        heading: v.heading,
        moving: v.travel.is_some(),
    })
}

/// Gives the vehicle goal `g`, unless it has a goal numbered as high (a
/// late copy of one it took: taking it again would restart its route).
pub(super) fn apply_goal<const D: usize>(r: &mut SimRobot<D>, g: &Goal) {
    if g.goal <= r.goal {
        return;
    }
    r.goal = g.goal;
    let route = g.path.iter().map(|p| to_vector::<D>(&p[..D])).collect();
    let face = g.face.map(|f| to_vector::<D>(&f[..D]));
    r.vehicle.set_goal(route, face);
    if let Some(f) = face {
        r.look_at = f;
    }
}

/// Moves a robot's vehicle for one tick and publishes its pose (stamped
/// at the end of the tick, `t_next`) and, when it changed, its motion status.
pub(super) async fn move_and_report<const D: usize>(
    world: &World<D>,
    link: &FleetLink,
    r: &mut SimRobot<D>,
    t: f64,
    t_next: f64,
) -> anyhow::Result<()> {
    let spec = &world.scenario.truth.robot;
    let state = if r.frozen {
        r.vehicle.stop();
        if r.vehicle.route.is_empty() {
            MotionState::Holding
        } else {
            MotionState::Moving
        }
    } else {
        let (state, collided) = r.vehicle.follow(world, spec.speed * spec.tick);
        if collided {
            warn!("{} collided at {:?}, t = {t:.1} s", r.id, r.vehicle.pose.as_slice());
        }
        match state {
            RouteState::Holding if r.goal > 0 && r.reported.is_some_and(|x| x.1 == MotionState::Arrived) => {
                MotionState::Arrived
            }
            RouteState::Holding => MotionState::Holding,
            RouteState::Moving => MotionState::Moving,
            RouteState::Arrived => MotionState::Arrived,
        }
    };
    let stamp_ns = (t_next * 1e9) as u64;
    link.publish_robot(&pose_of(&r.id, &r.vehicle, stamp_ns)).await?;
    if r.reported != Some((r.goal, state)) || (state == MotionState::Moving && r.frame_seq % 2 == 0) {
        r.reported = Some((r.goal, state));
        link.publish_robot(&RobotMessage::Status(MotionStatus {
            contract: CONTRACT_VERSION,
            robot: r.id.clone(),
            goal: r.goal,
            stamp_ns,
            state,
            remaining_m: r.vehicle.remaining(),
            reason: String::new(),
        }))
        .await?;
    }
    Ok(())
}

/// One lockstep tick after the frames went out: the agents' answers,
/// then, per robot in id order, its goal, its photos (each answered, and
/// acknowledged in the agent's state before the world goes on), its move.
#[allow(clippy::too_many_arguments)]
pub(super) async fn run_tick<const D: usize>(
    world: &World<D>,
    link: &FleetLink,
    events: &mut FleetEvents,
    robots: &mut [SimRobot<D>],
    frames: &[(Name, WorldFrame)],
    heard: &mut Heard,
    judge: &mut Judge,
    photos: &mut Vec<FleetPhoto>,
    t: f64,
    resend_after: Duration,
    out: &Path,
) -> anyhow::Result<BTreeMap<Name, AgentState>> {
    let mut answers = Answers::default();
    let seq_of: BTreeMap<Name, u64> = robots.iter().map(|r| (r.id.clone(), r.frame_seq)).collect();
    collect_answers(link, events, robots, frames, &[], heard, &mut answers, t, resend_after, "its frame", |r, s| {
        s.frame >= seq_of.get(&r.id).copied().unwrap_or(0)
    })
    .await?;
    let spec = &world.scenario.truth.robot;
    for k in 0..robots.len() {
        if !robots[k].active {
            continue;
        }
        let id = robots[k].id.clone();
        if let Some(s) = answers.states.get(&id).filter(|s| s.mode == Mode::Done) {
            let r = &mut robots[k];
            info!("{} is done: {}", r.id, s.note);
            r.active = false;
            r.end_reason = if s.note.is_empty() { "done".into() } else { s.note.clone() };
            continue;
        }
        if let Some(g) = answers.goals.remove(&id) {
            apply_goal(&mut robots[k], &g);
        }
        for q in answers.triggers.remove(&id).unwrap_or_default() {
            if q.request <= robots[k].last_request {
                continue; // a request answered already, sent again
            }
            robots[k].last_request = q.request;
            let (taken, row) = take_photo(world, judge, &mut robots[k], &q, t, out)?;
            photos.push(row);
            let taken = [RobotMessage::Photo(taken)];
            link.publish_robot(&taken[0]).await?;
            // The agent's state counts the photo once it has taken it in.
            // Its state may be dropped on a congested link (behind the
            // photo's samples): the camera's answer goes again until it
            // comes (on a loaded host a 3D agent was dropped, its state
            // not heard for the whole timeout).
            let want = robots[k].photos as u32;
            let mut more = Answers::default();
            let robot = &mut robots[k..=k];
            collect_answers(
                link,
                events,
                robot,
                &[],
                &taken,
                heard,
                &mut more,
                t,
                resend_after,
                "its photo",
                |_, s| s.photos >= want,
            )
            .await?;
            if let Some(g) = more.goals.remove(&id) {
                apply_goal(&mut robots[k], &g);
            }
            answers.states.extend(more.states);
        }
        move_and_report(world, link, &mut robots[k], t, t + spec.tick).await?;
    }
    Ok(answers.states)
}

/// A robot whose agent's token went away at `t` is no longer simulated.
fn mark_lost<const D: usize>(robots: &mut [SimRobot<D>], who: &Name, t: f64) {
    if let Some(r) = robots.iter_mut().find(|r| r.id == *who && r.active) {
        warn!("agent {who} was lost at t = {t:.1} s");
        r.active = false;
        r.end_reason = "lost (its process ended or hung)".into();
        r.lost_at_s = Some(t);
    }
}

/// Closes lockstep tick `tick` (begun at mission time `t`): publishes the
/// barrier, what each agent had published by its end (`last`: the newest
/// state of every agent not lost), and waits for the coordinator's answer
/// to it, so that what it decided on these states is out before the next
/// frames.
#[allow(clippy::too_many_arguments)]
pub(super) async fn close_tick<const D: usize>(
    link: &FleetLink,
    events: &mut FleetEvents,
    robots: &mut [SimRobot<D>],
    heard: &mut Heard,
    last: &BTreeMap<Name, AgentState>,
    tick: u64,
    t: f64,
) -> anyhow::Result<()> {
    let agents = last
        .values()
        .filter(|s| robots.iter().any(|r| r.id == s.agent && r.lost_at_s.is_none()))
        .map(|s| TickAgent { agent: s.agent.clone(), state_seq: s.seq, map_seq: s.map_seq, photos: s.photos })
        .collect();
    link.publish(&Message::Tick(TickBarrier { tick, time_s: t, agents })).await?;
    let deadline = tokio::time::Instant::now() + DECIDED_WAIT;
    loop {
        match tokio::time::timeout_at(deadline, events.recv()).await {
            Ok(Some(FleetEvent::Message(Message::Decided(d)))) if d.tick == tick => return Ok(()),
            Ok(Some(FleetEvent::Message(m))) => {
                heard.absorb(robots, &m, t);
            }
            Ok(Some(FleetEvent::Lost(who))) => mark_lost(robots, &who, t),
            Ok(Some(_)) => {}
            Ok(None) => anyhow::bail!("the world's link closed"),
            Err(_) => {
                warn!(
                    "the coordinator did not answer the barrier of tick {tick} within {DECIDED_WAIT:?}: going on \
                     (this tick is not canonical)"
                );
                return Ok(());
            }
        }
    }
}

pub(super) async fn simulate<const D: usize>(
    world: &World<D>,
    link: &FleetLink,
    events: &mut FleetEvents,
    robots: &mut [SimRobot<D>],
    control: &mut Control<'_>,
    out: &Path,
    started: Instant,
) -> anyhow::Result<FleetReport> {
    let mut heard = Heard::new();
    // In lockstep nothing moves before the first tick: of what the agents
    // said while they came up, only the coordinator's assignments count.
    for e in wait_for_fleet(events, robots, out).await? {
        if let FleetEvent::Message(m) = e {
            heard.assignments.extend(AssignmentRecord::from_message(&m, 0.0));
        }
    }
    let resend_after = control.resend_after;
    let spec = &world.scenario.truth.robot;
    let sensor = world.depth_sensor()?;
    let mut rng = Rng::new(control.seed ^ 0x5eed);
    let mut judge = Judge::new(world.mission.target.len());
    let mut photos: Vec<FleetPhoto> = Vec::new();
    let (mut t, mut tick, mut last_progress) = (0.0, 0u64, 0.0);
    let mut last: BTreeMap<Name, AgentState> = BTreeMap::new();
    let end_reason = loop {
        let coverage = judge.coverage();
        if let Some(why) = spec.end_reason(coverage, t) {
            break why;
        }
        if robots.iter().all(|r| !r.active) {
            break "every robot is done".to_string();
        }
        control.inject(t, robots).await?;
        if t - last_progress >= 30.0 {
            last_progress = t;
            info!(
                "t = {t:.0} s: {} photos, coverage {:.1} %, {} robots active",
                photos.len(),
                100.0 * coverage,
                robots.iter().filter(|r| r.active).count()
            );
        }
        let frames = publish_frames(world, &sensor, &mut rng, robots, t, tick)?;
        let states =
            run_tick(world, link, events, robots, &frames, &mut heard, &mut judge, &mut photos, t, resend_after, out)
                .await?;
        last.extend(states);
        close_tick(link, events, robots, &mut heard, &last, tick, t).await?;
        t += spec.tick;
        tick += 1;
    };
    let judged = super::free::Judged { t, end_reason, judge, photos, heard };
    super::free::finish(world, link, events, robots, judged, out, started).await
}

/// `map.png`: the fleet's map as its members published it, every robot's
/// track and photos.
pub(super) fn draw_fleet_map<const D: usize>(
    world: &World<D>,
    fused_maps: &PeerMaps,
    robots: &[SimRobot<D>],
    covered: &[bool],
    out: &Path,
) -> anyhow::Result<()> {
    let mut map = BayesMap::<D>::new(world.mission.spec.world.map_resolution, Default::default())?;
    let params = map.params();
    for k3 in fused_maps.cells() {
        let key: [i32; D] = std::array::from_fn(|a| k3[a]);
        map.set_log_odds(&key, fused_maps.fused(&k3, params.min, params.max))?;
    }
    let tracks: Vec<Track<D>> = robots
        .iter()
        .map(|r| Track { trajectory: r.vehicle.trajectory.clone(), viewpoints: r.vehicle.viewpoints.clone() })
        .collect();
    tokio::task::block_in_place(|| render_map(world, &map, &tracks, covered, &out.join("map.png")))
}

/// Counts a fleet message's encoded bytes against the robot that sent it.
pub(super) fn account<const D: usize>(robots: &mut [SimRobot<D>], m: &Message) {
    let Some(source) = bestshot_link::fleet::source_of(m) else { return };
    if let (Some(r), Ok(bytes)) = (robots.iter_mut().find(|r| r.id == *source), bestshot_proto::encode(m)) {
        r.fleet_bytes += bytes.len();
    }
}

/// A robot's index from its id `r<k>`.
pub(super) fn robots_index(id: &Name) -> usize {
    id.as_str().trim_start_matches('r').parse().unwrap_or(usize::MAX)
}
