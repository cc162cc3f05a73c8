//! A sensor driver in miniature: replays recorded depth frames into a
//! running agent over its iceoryx2 shared-memory service.
//!
//! ```text
//! bestshot sim --robots 1 --record-frames --out out/rec
//! bestshot agent --config my-agent.toml &        # fleet "demo", id "r0"
//! cargo run --release -p bestshot --example replay_frames -- \
//!     --file out/rec/frames/r0.bsdf --fleet demo --robot r0 --rate 10
//! ```
//!
//! A real driver does the same with its own frames: open the service
//! `bestshot/<fleet>/<robot>/depth` (`bestshot_proto::sensor::service_name`)
//! with the agent's `[sensor]` limits, loan a sample, write the depths into
//! it and fill in a `DepthFrameHeader` (layout in the README and in
//! `bestshot_proto::sensor`), send it, notify. The replay numbers the frames
//! afresh from sequence 1 with tick 0, as a robot's driver does, and keeps
//! everything else as recorded. Run it twice: the second run is a
//! restarted driver, and the agent takes its frames as they come.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use bestshot_link::shm::{self, FramePublisher, SensorConfig};
use bestshot_proto::keys::Name;
use bestshot_proto::sensor::{self, SensorKind};
use clap::Parser;

/// Replay recorded depth frames into an agent's iceoryx2 sensor service.
#[derive(Debug, Parser)]
struct Args {
    /// A recorded frame file (`bestshot sim --record-frames` writes DIR/frames/<id>.bsdf).
    #[arg(long)]
    file: PathBuf,
    /// The agent's configuration: its fleet, id and `[sensor]` limits
    /// (instead of --fleet and --robot and the default limits).
    #[arg(long, conflicts_with_all = ["fleet", "robot"])]
    config: Option<PathBuf>,
    /// The agent's fleet.
    #[arg(long, required_unless_present = "config")]
    fleet: Option<String>,
    /// The agent's robot id.
    #[arg(long, required_unless_present = "config")]
    robot: Option<String>,
    /// Frames per second (0: as fast as it can; an agent slower than that
    /// integrates the newest `[sensor] buffer` frames at each decision and
    /// counts the older ones as superseded).
    #[arg(long, default_value_t = 10.0)]
    rate: f64,
    /// Replay only the first N frames.
    #[arg(long)]
    frames: Option<usize>,
    /// Seconds to wait for the agent's subscriber before the first frame.
    #[arg(long, default_value_t = 10.0)]
    wait: f64,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt().with_writer(std::io::stderr).init();
    let args = Args::parse();
    anyhow::ensure!(args.rate.is_finite() && args.rate >= 0.0, "--rate: {} is not a rate", args.rate);
    let (fleet, robot, limits) = match &args.config {
        Some(file) => {
            let c = bestshot_link::config::AgentConfig::load(file)?;
            (c.fleet, c.id, c.sensor)
        }
        None => (
            Name::new("--fleet", args.fleet.as_deref().unwrap_or_default())?,
            Name::new("--robot", args.robot.as_deref().unwrap_or_default())?,
            SensorConfig::default(),
        ),
    };
    anyhow::ensure!(limits.kind == SensorKind::Depth, "the agent's [sensor] kind is not depth: it wants point clouds");
    let bytes = std::fs::read(&args.file).with_context(|| format!("cannot read {}", args.file.display()))?;
    let mut frames =
        sensor::record::read_records(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", args.file.display()))?;
    frames.truncate(args.frames.unwrap_or(usize::MAX));
    anyhow::ensure!(!frames.is_empty(), "{}: no frame", args.file.display());
    let service = sensor::service_name(&fleet, &robot, SensorKind::Depth);
    let mut publisher =
        FramePublisher::<sensor::Depth>::open(&format!("bestshot-replay-{}", std::process::id()), &service, &limits)?;
    // Wait until the agent subscribes (its node shows up on the host).
    let until = Instant::now() + Duration::from_secs_f64(args.wait);
    let agent_node = sensor::agent_node_name(&fleet, &robot);
    while !shm::node_names().iter().any(|(n, alive)| *alive && *n == agent_node) {
        anyhow::ensure!(Instant::now() < until, "no agent {agent_node} on this host within {} s", args.wait);
        std::thread::sleep(Duration::from_millis(50));
    }
    tracing::info!("replaying {} frames from {} into {service}", frames.len(), args.file.display());
    let period = if args.rate > 0.0 { Duration::from_secs_f64(1.0 / args.rate) } else { Duration::ZERO };
    let started = Instant::now();
    for (k, (header, depths)) in frames.iter().enumerate() {
        let mut h = *header;
        h.sequence = k as u64 + 1;
        h.tick = 0;
        let mut frame = publisher.loan(depths.len())?;
        frame.depths_mut().copy_from_slice(depths);
        publisher.send(frame, &h)?;
        if (k + 1) % 50 == 0 {
            tracing::info!("{} of {} frames sent", k + 1, frames.len());
        }
        let next = started + period * (k as u32 + 1);
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    println!("sent {} frames to {service}", publisher.sent());
    Ok(())
}
