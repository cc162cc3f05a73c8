//! The iceoryx2 transport of sensor frames within one host: the sensor
//! driver (or, in simulation, the world process) publishes, the agent
//! subscribes. Frames never cross the network; only their products (map
//! deltas, coverage samples) do, over Zenoh. The layouts, their validation,
//! the record file and the service names are vocabulary, in
//! `bestshot_proto::sensor`; this module moves them.
//!
//! # Threads
//!
//! iceoryx2 ports are not `Send` and have no async API of their own, so
//! [`FrameReceiver::spawn`] runs the subscriber on a dedicated thread that
//! sleeps in a `WaitSet` on the event service (woken by each frame, and by
//! an interval to notice shutdown), validates each sample in place, turns
//! its depths into beams ([`BeamDecoder`]), and hands them to the async
//! runtime through a [`FrameQueue`] of the newest `buffer` frames: the
//! thread never waits for the agent, so the shared-memory buffer never
//! overflows; when the agent falls behind, the oldest frames in the queue
//! give way to newer ones (counted as superseded). Gaps in the sequence
//! numbers (counted as missed) are frames the receiver never saw.
//!
//! [`FrameStream`] is the other way, and the agent's: no thread of its own,
//! the awaiting task is woken by epoll on the iceoryx2 listener's file
//! descriptor and takes the frames itself (one wake-up per frame on a
//! one-thread runtime; see `BENCHMARKS.md`). Frames wait in the
//! subscriber's buffer; when the task falls behind, the oldest are
//! overwritten there (counted as superseded). It is not `Send`: it is
//! awaited where it was opened.
//!
//! # Crash safety
//!
//! Every process removes the stale resources of dead nodes (a SIGKILLed
//! publisher or subscriber) before it opens a service ([`clean_up_dead_nodes`]);
//! a subscriber keeps waiting through a publisher's crash and receives from
//! the next publisher that opens the service.

use bestshot_proto::sensor::{Layout, SensorKind, MAX_SIDE};
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

mod decode;
mod publisher;
mod receiver;

pub use decode::{points_to_frame, BeamDecoder, SensorFrame};
pub use publisher::{FramePublisher, LoanedFrame};
pub use receiver::{FrameCounts, FrameQueue, FrameReceiver, FrameStats, FrameStream, FrameSubscriber};

/// An agent's sensor: the kind of frames and the service's limits
/// (iceoryx2's defaults are 2 publishers, 8 subscribers, 20 nodes and a
/// subscriber buffer of 2). Every process that opens a robot's service must
/// ask for the same limits: the sim writes its own into each agent's
/// configuration (`[sensor]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Depth images or point clouds.
    pub kind: SensorKind,
    /// Publishers per robot service (the driver, a replay, the simulator).
    pub max_publishers: usize,
    /// Subscribers per robot service (the agent, recorders, monitors).
    pub max_subscribers: usize,
    /// Nodes (processes) that may open one robot's service.
    pub max_nodes: usize,
    /// Frames the subscriber buffers before the oldest is overwritten.
    pub buffer: usize,
    /// Largest frame (width x height) a publisher pre-allocates for.
    pub max_rays: usize,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            kind: SensorKind::Depth,
            max_publishers: 4,
            max_subscribers: 4,
            max_nodes: 8,
            buffer: 8,
            max_rays: 640 * 480,
        }
    }
}

impl SensorConfig {
    /// Limits for a host running `robots` agents and the simulated world:
    /// each robot's service is opened by its agent, the world and, at most,
    /// a few tools (replay, recorder).
    pub fn for_fleet(robots: usize) -> Self {
        let d = SensorConfig::default();
        SensorConfig { max_nodes: d.max_nodes.max(robots + 4), ..d }
    }

    /// What every process that opens a robot's service must ask for, as
    /// said when it cannot (iceoryx2 refuses a service opened with other
    /// limits than it was created with).
    pub fn requirement(&self) -> String {
        format!(
            "every process that opens this service must ask for the same limits: this one asks for \
             [sensor] max_publishers = {}, max_subscribers = {}, max_nodes = {}, buffer = {} (the \
             subscriber's buffer), history 1, and the event service's notifiers = max_publishers, listeners = \
             max_subscribers, nodes = max_nodes (iceoryx2 {}; see the README's \"Sensor frames\")",
            self.max_publishers, self.max_subscribers, self.max_nodes, self.buffer, ICEORYX2_VERSION
        )
    }

    /// Checks the values; errors name `sensor.<key>`.
    pub fn validate(&self) -> Result<(), String> {
        for (key, v, max) in [
            ("max_publishers", self.max_publishers, 64),
            ("max_subscribers", self.max_subscribers, 64),
            ("max_nodes", self.max_nodes, 1024),
            ("buffer", self.buffer, 1024),
            ("max_rays", self.max_rays, (MAX_SIDE * MAX_SIDE) as usize),
        ] {
            if !(1..=max).contains(&v) {
                return Err(format!("sensor.{key}: {v} is not in 1..={max}"));
            }
        }
        Ok(())
    }
}

/// The iceoryx2 release a driver must use (its shared-memory layout is not
/// stable across releases).
pub const ICEORYX2_VERSION: &str = "0.10.0";

/// A failure of the shared-memory transport (names the service).
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2 service {service}: {what}")]
pub struct ShmError {
    /// The service.
    pub service: String,
    /// What failed.
    pub what: String,
}

pub(crate) fn shm_err(service: &str, what: impl std::fmt::Display) -> ShmError {
    ShmError { service: service.to_string(), what: what.to_string() }
}

/// Removes the stale shared-memory resources of dead nodes on this host
/// (processes that were killed before they could clean up). Returns how
/// many dead nodes were cleaned.
pub fn clean_up_dead_nodes() -> usize {
    let mut cleaned = 0;
    let listed = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::<ipc::Service>::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(()) => cleaned += 1,
                Err(e) => tracing::warn!("could not remove a dead iceoryx2 node's resources: {e:?}"),
            }
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::warn!("could not list iceoryx2 nodes: {e:?}");
    }
    if cleaned > 0 {
        tracing::info!("removed the stale resources of {cleaned} dead iceoryx2 node(s)");
    }
    cleaned
}

/// The iceoryx2 nodes on this host, by name, and whether each is alive
/// (dead: its process ended without cleaning up).
pub fn node_names() -> Vec<(String, bool)> {
    let mut out = Vec::new();
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        let entry = match &state {
            NodeState::Alive(v) => v.details().as_ref().map(|d| (d.name().to_string(), true)),
            NodeState::Dead(v) => v.details().as_ref().map(|d| (d.name().to_string(), false)),
            _ => None,
        };
        out.extend(entry);
        CallbackProgression::Continue
    });
    out
}

pub(crate) fn node(name: &str) -> Result<Node<ipc::Service>, ShmError> {
    // iceoryx2 logs to the console itself: errors only, unless IOX2_LOG_LEVEL says otherwise.
    set_log_level_from_env_or(LogLevel::Error);
    clean_up_dead_nodes();
    let node_name = NodeName::new(name).map_err(|e| shm_err(name, format!("node name: {e:?}")))?;
    NodeBuilder::new()
        .name(&node_name)
        // Signals belong to the process (tokio's handlers), not to iceoryx2.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| shm_err(name, format!("cannot create node: {e:?}")))
}

pub(crate) type FrameService<L> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    ipc::Service,
    [<L as Layout>::Item],
    <L as Layout>::Header,
>;
pub(crate) type EventService = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

pub(crate) fn open_services<L: Layout>(
    node: &Node<ipc::Service>,
    service: &str,
    limits: &SensorConfig,
) -> Result<(FrameService<L>, EventService), ShmError> {
    let name = ServiceName::new(service).map_err(|e| shm_err(service, format!("bad name: {e:?}")))?;
    let frames = node
        .service_builder(&name)
        .publish_subscribe::<[L::Item]>()
        .user_header::<L::Header>()
        .max_publishers(limits.max_publishers)
        .max_subscribers(limits.max_subscribers)
        .max_nodes(limits.max_nodes)
        .subscriber_max_buffer_size(limits.buffer)
        .history_size(1)
        .open_or_create()
        .map_err(|e| shm_err(service, format!("cannot open the frame service: {e:?}; {}", limits.requirement())))?;
    let events = node
        .service_builder(&name)
        .event()
        .max_notifiers(limits.max_publishers)
        .max_listeners(limits.max_subscribers)
        .max_nodes(limits.max_nodes)
        .open_or_create()
        .map_err(|e| shm_err(service, format!("cannot open the event service: {e:?}; {}", limits.requirement())))?;
    Ok((frames, events))
}
