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
//! `bestshot/<fleet>/<robot>/depth` (`bestshot_proto::sensor::service_name`),
//! loan a sample, write the depths into it and fill in a `DepthFrameHeader`
//! (layout in the README and in `bestshot_link::shm`), send it. The
//! replay numbers the frames (sequence and tick) afresh from 1, so an agent
//! steps once per frame, and keeps everything else as recorded.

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
    /// The agent's fleet.
    #[arg(long)]
    fleet: String,
    /// The agent's robot id.
    #[arg(long)]
    robot: String,
    /// Frames per second (0: as fast as the agent's buffer allows).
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
    bestshot_proto::keys::Name::new("--fleet", &args.fleet)?;
    bestshot_proto::keys::Name::new("--robot", &args.robot)?;
    let bytes = std::fs::read(&args.file).with_context(|| format!("cannot read {}", args.file.display()))?;
    let mut frames =
        sensor::record::read_records(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", args.file.display()))?;
    frames.truncate(args.frames.unwrap_or(usize::MAX));
    anyhow::ensure!(!frames.is_empty(), "{}: no frame", args.file.display());
    let fleet = Name::new("--fleet", &args.fleet)?;
    let robot = Name::new("--robot", &args.robot)?;
    let service = sensor::service_name(&fleet, &robot, SensorKind::Depth);
    let mut publisher = FramePublisher::<sensor::Depth>::open(
        &format!("bestshot-replay-{}", std::process::id()),
        &service,
        &SensorConfig::default(),
    )?;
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
        h.tick = k as u64 + 1;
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
