//! A vehicle and camera driver in miniature: the robot-side contract
//! (`bestshot_proto::robot`) for a simple kinematic vehicle, to copy.
//!
//! ```text
//! bestshot agent --config deploy/config/agent.toml &           # fleet "demo", id "r0"
//! cargo run --release -p bestshot --example kinematic_vehicle -- \
//!     --connect tcp/127.0.0.1:7447 --fleet demo --robot r0 --start 2,2 --photos out/photos
//! ```
//!
//! It speaks nothing but Zenoh and JSON, as a ROS 2 or MAVLink bridge
//! would (no bestshot runtime: only the contract's types, for their serde
//! derives and validation):
//!
//! - subscribes to `bestshot/<fleet>/robot/<id>/motion/goal`: a goal
//!   replaces the one before; its waypoints are followed in order at
//!   `--speed`, then the vehicle turns to the goal's `face`;
//! - publishes `.../pose` every `--period` and `.../motion/status` when the
//!   state changes (and once a second while moving);
//! - subscribes to `.../camera/trigger`: "takes" the photo (writes a small
//!   PGM image of where it looked into `--photos`; a real camera driver
//!   fires the shutter here) and answers on `.../camera/photo` with the same
//!   `request`, the photo's id, time, pose and file.
//!
//! A real vehicle replaces `step` with its autopilot (PX4 offboard
//! setpoints, a ROS 2 `nav2` goal) and reports what the autopilot says.
//! Its depth frames go over iceoryx2, as `replay_frames` shows.

use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use bestshot_proto::keys::{self, Name};
use bestshot_proto::robot::{
    self, Goal, MotionState, MotionStatus, PhotoRequest, PhotoStatus, PhotoTaken, Pose, RobotMessage, RobotTopic,
    CONTRACT_VERSION, MISSION_FRAME,
};
use clap::Parser;

/// A kinematic vehicle and camera speaking bestshot's robot-side contract.
#[derive(Debug, Parser)]
struct Args {
    /// A Zenoh router or peer to connect to (the agent's, or the robot's router).
    #[arg(long, required = true)]
    connect: Vec<String>,
    /// The fleet.
    #[arg(long)]
    fleet: String,
    /// The robot's id.
    #[arg(long)]
    robot: String,
    /// Start position, `x,y` or `x,y,z` (mission frame, m).
    #[arg(long, default_value = "2,2")]
    start: String,
    /// Speed, m/s.
    #[arg(long, default_value_t = 2.0)]
    speed: f64,
    /// Control period, s (a pose per period).
    #[arg(long, default_value_t = 0.1)]
    period: f64,
    /// Where the camera writes its photos.
    #[arg(long, default_value = "photos")]
    photos: PathBuf,
    /// Stop after this many seconds (0: run until Ctrl-C).
    #[arg(long, default_value_t = 0.0)]
    duration: f64,
}

/// The vehicle: where it is, and what is left of its goal.
struct Vehicle {
    position: [f64; 3],
    heading: f64,
    goal: u64,
    route: Vec<[f64; 3]>,
    face: Option<[f64; 3]>,
    state: MotionState,
}

impl Vehicle {
    /// Moves up to `budget` metres along the route; the heading follows the
    /// direction of travel, then turns to `face` once standing.
    fn step(&mut self, budget: f64) -> bool {
        let mut left = budget;
        let moved = !self.route.is_empty();
        while left > 1e-9 && !self.route.is_empty() {
            let w = self.route[0];
            let d: Vec<f64> = (0..3).map(|a| w[a] - self.position[a]).collect();
            let len = d.iter().map(|x| x * x).sum::<f64>().sqrt();
            if len > 1e-9 {
                self.heading = d[1].atan2(d[0]);
            }
            if len <= left {
                self.position = w;
                self.route.remove(0);
                left -= len;
            } else {
                for (a, da) in d.iter().enumerate() {
                    self.position[a] += da * left / len;
                }
                left = 0.0;
            }
        }
        if self.route.is_empty() {
            if let Some(f) = self.face {
                self.heading = (f[1] - self.position[1]).atan2(f[0] - self.position[0]);
            }
        }
        self.state = match (self.route.is_empty(), self.goal) {
            (false, _) => MotionState::Moving,
            (true, 0) => MotionState::Holding,
            (true, _) if moved || self.state == MotionState::Arrived => MotionState::Arrived,
            (true, _) => MotionState::Holding,
        };
        moved
    }

    fn remaining(&self) -> f64 {
        let mut at = self.position;
        let mut total = 0.0;
        for w in &self.route {
            total += (0..3).map(|a| (w[a] - at[a]).powi(2)).sum::<f64>().sqrt();
            at = *w;
        }
        total
    }
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

async fn put(session: &zenoh::Session, fleet: &Name, m: &RobotMessage) -> anyhow::Result<()> {
    let key = keys::robot(fleet, m.robot(), m.topic());
    let json = robot::encode(m)?;
    session.put(key, json).await.map_err(|e| anyhow::anyhow!("zenoh: {e}"))
}

/// "Takes" a photo: a 64 x 48 grey PGM whose brightness encodes the
/// heading, so the file is real and differs per view.
fn shoot(dir: &std::path::Path, id: &str, n: u64, v: &Vehicle) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let file = dir.join(format!("{id}_{n:03}.pgm"));
    let shade = (((v.heading.sin() + 1.0) * 127.0) as u8).max(16);
    let mut bytes = b"P5\n64 48\n255\n".to_vec();
    bytes.extend(std::iter::repeat_n(shade, 64 * 48));
    std::fs::write(&file, bytes).with_context(|| format!("cannot write {}", file.display()))?;
    Ok(std::fs::canonicalize(&file).unwrap_or(file))
}

#[tokio::main(flavor = "multi_thread", worker_threads = 1)]
async fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt().with_writer(std::io::stderr).init();
    let args = Args::parse();
    let fleet = Name::new("--fleet", &args.fleet)?;
    let id = Name::new("--robot", &args.robot)?;
    anyhow::ensure!(args.speed.is_finite() && args.speed > 0.0, "--speed: {} is not a speed", args.speed);
    anyhow::ensure!(
        args.period.is_finite() && (0.001..=10.0).contains(&args.period),
        "--period: {} is not in [0.001, 10] s",
        args.period
    );
    let start: Vec<f64> = args
        .start
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| anyhow::anyhow!("--start: {:?} is not x,y or x,y,z", args.start))?;
    anyhow::ensure!((2..=3).contains(&start.len()), "--start: {:?} is not x,y or x,y,z", args.start);
    // A client of the robot's (or the base station's) router; no scouting.
    let mut config = zenoh::Config::default();
    let endpoints = serde_json::to_string(&args.connect)?;
    for (key, value) in [
        ("mode", "\"client\"".to_string()),
        ("connect/endpoints", endpoints),
        ("scouting/multicast/enabled", "false".to_string()),
    ] {
        config.insert_json5(key, &value).map_err(|e| anyhow::anyhow!("zenoh config {key}: {e}"))?;
    }
    let session = zenoh::open(config).await.map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let goals = session
        .declare_subscriber(keys::robot(&fleet, &id, RobotTopic::Goal))
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let triggers = session
        .declare_subscriber(keys::robot(&fleet, &id, RobotTopic::Trigger))
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let mut v = Vehicle {
        position: [start[0], start[1], start.get(2).copied().unwrap_or(0.0)],
        heading: 0.0,
        goal: 0,
        route: Vec::new(),
        face: None,
        state: MotionState::Holding,
    };
    let mut photos = 0u64;
    let mut reported: Option<(u64, MotionState, u64)> = None;
    let mut ticker = tokio::time::interval(Duration::from_secs_f64(args.period));
    let until = (args.duration > 0.0).then(|| Instant::now() + Duration::from_secs_f64(args.duration));
    tracing::info!("vehicle {id} of fleet {fleet} at {:?}", v.position);
    loop {
        if until.is_some_and(|u| Instant::now() >= u) {
            break;
        }
        tokio::select! {
            _ = tokio::signal::ctrl_c() => break,
            s = goals.recv_async() => {
                let Ok(s) = s else { break };
                // Validate what arrives: a bad goal is logged and ignored.
                match robot::decode(RobotTopic::Goal, &s.payload().to_bytes()) {
                    Ok(RobotMessage::Goal(Goal { robot, goal, path, face, .. })) if robot == id && goal >= v.goal => {
                        tracing::info!("goal {goal}: {} waypoints", path.len());
                        (v.goal, v.route, v.face) = (goal, path, face.or(v.face));
                    }
                    Ok(m) => tracing::warn!("ignored {:?} goal of {}", m.topic(), m.robot()),
                    Err(e) => tracing::warn!("ignored a goal: {e}"),
                }
            }
            s = triggers.recv_async() => {
                let Ok(s) = s else { break };
                match robot::decode(RobotTopic::Trigger, &s.payload().to_bytes()) {
                    Ok(RobotMessage::Trigger(PhotoRequest { robot, request, look_at, .. })) if robot == id => {
                        let taken = match shoot(&args.photos, id.as_str(), photos, &v) {
                            Ok(file) => PhotoTaken {
                                contract: CONTRACT_VERSION,
                                robot: id.clone(),
                                request,
                                stamp_ns: now_ns(),
                                status: PhotoStatus::Taken,
                                id: format!("{id}_{photos:03}"),
                                frame: MISSION_FRAME.into(),
                                position: v.position,
                                look_at,
                                image: file.display().to_string(),
                                reason: String::new(),
                            },
                            Err(e) => PhotoTaken {
                                contract: CONTRACT_VERSION,
                                robot: id.clone(),
                                request,
                                stamp_ns: now_ns(),
                                status: PhotoStatus::Failed,
                                id: String::new(),
                                frame: MISSION_FRAME.into(),
                                position: v.position,
                                look_at,
                                image: String::new(),
                                reason: e.to_string(),
                            },
                        };
                        photos += 1;
                        tracing::info!("photo request {request}: {:?} {}", taken.status, taken.image);
                        put(&session, &fleet, &RobotMessage::Photo(taken)).await?;
                    }
                    Ok(m) => tracing::warn!("ignored a trigger of {}", m.robot()),
                    Err(e) => tracing::warn!("ignored a trigger: {e}"),
                }
            }
            _ = ticker.tick() => {
                let moving = v.step(args.speed * args.period);
                let stamp_ns = now_ns();
                put(&session, &fleet, &RobotMessage::Pose(Pose {
                    contract: CONTRACT_VERSION,
                    robot: id.clone(),
                    stamp_ns,
                    frame: MISSION_FRAME.into(),
                    position: v.position,
                    heading: v.heading,
                    moving,
                })).await?;
                let due = reported.is_none_or(|(g, s, at)| {
                    g != v.goal || s != v.state || (v.state == MotionState::Moving && stamp_ns >= at + 1_000_000_000)
                });
                if due {
                    reported = Some((v.goal, v.state, stamp_ns));
                    put(&session, &fleet, &RobotMessage::Status(MotionStatus {
                        contract: CONTRACT_VERSION,
                        robot: id.clone(),
                        goal: v.goal,
                        stamp_ns,
                        state: v.state,
                        remaining_m: v.remaining(),
                        reason: String::new(),
                    })).await?;
                }
            }
        }
    }
    tracing::info!("vehicle {id}: {photos} photos, at {:?}", v.position);
    println!("vehicle {id} stopped at {:?} after {photos} photos", v.position);
    session.close().await.map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    Ok(())
}
