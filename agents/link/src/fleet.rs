//! A process's link to its fleet over Zenoh: one session, a liveliness
//! token, publications of its own state, map deltas, coverage and photos,
//! and subscriptions to its peers' and to its assignment.
//!
//! Everything that arrives is decoded and validated here, at the edge
//! (DESIGN.md, invariant 5): bytes that do not decode, a message of another
//! kind than its key carries, or one whose source is not the agent its key
//! names is dropped, counted in [`Counters`] and logged with the key. Only
//! valid messages reach the agent, as [`FleetEvent`]s on a channel.
//!
//! The subscription callbacks run on Zenoh's threads, so they only decode
//! and forward into a bounded channel without waiting (a blocked callback
//! stalls the whole session). The consumer must drain it: when it falls
//! [`ZenohParams::event_buffer`] events behind, further events are dropped,
//! counted in [`Counters::overflowed`] and logged, so memory stays bounded
//! and the loss is visible. Map,
//! coverage and photo messages are published with
//! `CongestionControl::Block` (they must not be lost), state with `Drop`
//! (the next one supersedes it).

use std::sync::atomic::Ordering;
use std::sync::Arc;

use bestshot_proto::keys::{self, AgentTopic, Key, Name};
use bestshot_proto::robot::{self, ContractError, RobotMessage, RobotTopic};
use bestshot_proto::{decode_kind, encode, DecodeError, Message, PeerDigest, Snapshot};
use serde::{Deserialize, Serialize};
use tokio::sync::mpsc;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::Wait;

/// How an agent (or the coordinator) joins the fleet's Zenoh network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohParams {
    /// `"peer"` (default; processes on one host), `"client"` (through a
    /// router, for fleets across hosts), or `"router"` (the simulation
    /// launcher, which relays between the processes it starts: peers do not
    /// relay for each other).
    pub mode: String,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:0` (port 0: any free one).
    pub listen: Vec<String>,
    /// Endpoints to connect to (peers or routers).
    pub connect: Vec<String>,
    /// Multicast scouting; off by default (tests, containers, secured fleets).
    pub multicast_scouting: bool,
    /// Link lease, ms: how soon a silent peer (crashed, stopped) is declared
    /// lost and its liveliness token removed.
    pub lease_ms: u64,
    /// Events (valid messages, tokens) waiting for the consumer at most;
    /// beyond that they are dropped and counted.
    pub event_buffer: usize,
    /// How long opening the session may try to reach the endpoints in
    /// `connect`, ms; -1: keep trying in the background (a robot that
    /// boots before its base station); unset: Zenoh's default (a client
    /// tries once, a peer or router keeps trying). After a link is lost,
    /// Zenoh retries by itself.
    pub connect_timeout_ms: Option<i64>,
    /// The retry period when connecting, ms: the first wait, growing to
    /// the second.
    pub connect_retry_ms: [u64; 2],
    /// TLS with mutual authentication on every `tls/` endpoint (a secured
    /// fleet): the fleet's CA and this node's certificate and key.
    pub tls: Option<TlsParams>,
}

/// A node's TLS identity (PEM files; relative paths are relative to the
/// configuration file that names them).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsParams {
    /// The fleet CA's certificate: peers must present a certificate it signed.
    pub root_ca: std::path::PathBuf,
    /// This node's certificate (its common name is its id).
    pub certificate: std::path::PathBuf,
    /// This node's private key.
    pub private_key: std::path::PathBuf,
}

impl TlsParams {
    /// Makes relative paths relative to `dir`.
    pub fn resolve(&mut self, dir: &std::path::Path) {
        for p in [&mut self.root_ca, &mut self.certificate, &mut self.private_key] {
            if p.is_relative() {
                *p = dir.join(&*p);
            }
        }
    }

    /// Checks that each file is a readable PEM file of the right kind.
    pub fn check(&self) -> Result<(), FleetError> {
        for (key, path, marker) in [
            ("tls.root_ca", &self.root_ca, "CERTIFICATE"),
            ("tls.certificate", &self.certificate, "CERTIFICATE"),
            ("tls.private_key", &self.private_key, "PRIVATE KEY"),
        ] {
            let bad = |reason: String| FleetError::Config { key, reason: format!("{}: {reason}", path.display()) };
            let text = std::fs::read_to_string(path).map_err(|e| bad(format!("cannot read: {e}")))?;
            if !text.contains("-----BEGIN ") || !text.contains(marker) {
                return Err(bad(format!("not a PEM file holding a {marker}")));
            }
        }
        Ok(())
    }
}

impl Default for ZenohParams {
    fn default() -> Self {
        ZenohParams {
            mode: "peer".into(),
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: Vec::new(),
            multicast_scouting: false,
            lease_ms: 3000,
            event_buffer: 1 << 16,
            connect_timeout_ms: None,
            connect_retry_ms: [500, 4000],
            tls: None,
        }
    }
}

/// A fleet link could not be set up or used.
#[derive(Debug, thiserror::Error)]
pub enum FleetError {
    /// A configuration value is wrong.
    #[error("zenoh.{key}: {reason}")]
    Config {
        /// The key under `[zenoh]`.
        key: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// Zenoh failed.
    #[error("zenoh: {0}")]
    Zenoh(String),
    /// An outgoing message is invalid.
    #[error("outgoing {kind} message: {source}")]
    Outgoing {
        /// Its kind.
        kind: &'static str,
        /// Why.
        source: DecodeError,
    },
    /// An outgoing robot-side message is invalid.
    #[error("outgoing robot message: {0}")]
    OutgoingRobot(ContractError),
}

fn zerr(e: impl std::fmt::Display) -> FleetError {
    FleetError::Zenoh(e.to_string())
}

impl ZenohParams {
    /// The Zenoh configuration, after checking every value.
    pub fn to_config(&self) -> Result<zenoh::Config, FleetError> {
        let bad = |key, reason: String| FleetError::Config { key, reason };
        if !["peer", "client", "router"].contains(&self.mode.as_str()) {
            return Err(bad("mode", format!("{:?} is not \"peer\", \"client\" or \"router\"", self.mode)));
        }
        for (key, list) in [("listen", &self.listen), ("connect", &self.connect)] {
            for e in list {
                if !(e.starts_with("tcp/") || e.starts_with("tls/")) || e.contains(['"', '\\']) {
                    return Err(bad(key, format!("{e:?} is not a tcp/ or tls/ endpoint")));
                }
            }
        }
        if self.mode == "client" && self.connect.is_empty() {
            return Err(bad("connect", "a client needs a router to connect to".into()));
        }
        if !(200..=120_000).contains(&self.lease_ms) {
            return Err(bad("lease_ms", format!("{} is not in 200..=120000", self.lease_ms)));
        }
        if !(1..=1 << 24).contains(&self.event_buffer) {
            return Err(bad("event_buffer", format!("{} is not in 1..=16777216", self.event_buffer)));
        }
        if let Some(t) = self.connect_timeout_ms.filter(|t| *t < -1) {
            return Err(bad("connect_timeout_ms", format!("{t} is neither -1 (forever) nor a time")));
        }
        let [first, most] = self.connect_retry_ms;
        if !(10..=600_000).contains(&first) || most < first || most > 600_000 {
            return Err(bad(
                "connect_retry_ms",
                format!("{:?} is not [first, most] within 10..=600000 ms", [first, most]),
            ));
        }
        let uses_tls = self.listen.iter().chain(&self.connect).any(|e| e.starts_with("tls/"));
        match &self.tls {
            Some(tls) => tls.check()?,
            None if uses_tls => {
                return Err(bad("tls", "a tls/ endpoint needs [zenoh.tls] root_ca, certificate and private_key".into()))
            }
            None => {}
        }
        let list = |v: &[String]| format!("[{}]", v.iter().map(|e| format!("\"{e}\"")).collect::<Vec<_>>().join(","));
        let mut c = zenoh::Config::default();
        let mut set = |key: &str, value: String| c.insert_json5(key, &value).map_err(zerr);
        set("mode", format!("\"{}\"", self.mode))?;
        set("listen/endpoints", list(if self.mode == "client" { &[] } else { &self.listen }))?;
        set("connect/endpoints", list(&self.connect))?;
        set("scouting/multicast/enabled", self.multicast_scouting.to_string())?;
        set("scouting/gossip/enabled", "false".into())?;
        if self.mode == "router" && !self.multicast_scouting && self.connect.is_empty() {
            // A router opens only after `scouting/delay` (500 ms by
            // default), the time it gives scouting to find others. With
            // nothing to scout for and nothing to connect to, that wait is
            // for nothing: every simulation's world lost half a second to it.
            set("scouting/delay", "0".into())?;
        }
        set("transport/link/tx/lease", self.lease_ms.to_string())?;
        set("transport/link/tx/keep_alive", "4".into())?;
        if let Some(t) = self.connect_timeout_ms {
            set("connect/timeout_ms", t.to_string())?;
            set("connect/exit_on_failure", (t >= 0).to_string())?;
        }
        set(
            "connect/retry",
            format!("{{\"period_init_ms\": {first}, \"period_max_ms\": {most}, \"period_increase_factor\": 2.0}}"),
        )?;
        if let Some(tls) = &self.tls {
            // A JSON string (Debug quotes and escapes as JSON does for a path).
            let path = |p: &std::path::Path| Ok::<_, FleetError>(format!("{:?}", p.display().to_string()));
            set("transport/link/tls/root_ca_certificate", path(&tls.root_ca)?)?;
            set("transport/link/tls/enable_mtls", "true".into())?;
            set("transport/link/tls/connect_certificate", path(&tls.certificate)?)?;
            set("transport/link/tls/connect_private_key", path(&tls.private_key)?)?;
            set("transport/link/tls/listen_certificate", path(&tls.certificate)?)?;
            set("transport/link/tls/listen_private_key", path(&tls.private_key)?)?;
            set("transport/link/tls/close_link_on_expiration", "true".into())?;
        }
        Ok(c)
    }
}

pub use crate::catchup::Counters;
use crate::catchup::{Shared, Stale, FETCH_TIMEOUT, RESEND_AFTER};

/// The fleet events of one link, in arrival order (bounded: see the module
/// documentation).
pub type FleetEvents = mpsc::Receiver<FleetEvent>;

/// Hands `event` to the consumer without waiting; counts and logs (the
/// first, then every 1000th) what a full channel drops. Returns whether it
/// was handed over.
fn forward(tx: &mpsc::Sender<FleetEvent>, counters: &Counters, event: FleetEvent) -> bool {
    forward_then(tx, counters, event, |_| ())
}

/// As [`forward`], with `before` run on the event once its place in the
/// channel is reserved and before the consumer can see it: what the link
/// learns from a message (its digest) is never behind what was delivered.
fn forward_then(
    tx: &mpsc::Sender<FleetEvent>,
    counters: &Counters,
    event: FleetEvent,
    before: impl FnOnce(&FleetEvent),
) -> bool {
    match tx.try_reserve() {
        Ok(permit) => {
            before(&event);
            permit.send(event);
            true
        }
        Err(mpsc::error::TrySendError::Full(())) => {
            let n = counters.overflowed.fetch_add(1, Ordering::Relaxed) + 1;
            if n == 1 || n % 1000 == 0 {
                tracing::error!(
                    "the fleet link's consumer is {} events behind: dropped {n} events so far (this one: {})",
                    tx.max_capacity(),
                    match &event {
                        FleetEvent::Message(m) => m.kind(),
                        FleetEvent::Robot(m) => m.topic().as_str(),
                        FleetEvent::Alive(_) => "alive",
                        FleetEvent::Lost(_) => "lost",
                    }
                );
            }
            false
        }
        Err(mpsc::error::TrySendError::Closed(())) => false,
    }
}

/// A valid input from the fleet.
#[derive(Debug, Clone, PartialEq)]
pub enum FleetEvent {
    /// A peer's (or the coordinator's) message.
    Message(Message),
    /// A message of the robot-side contract (from a robot's vehicle or
    /// camera, or from an agent to them).
    Robot(RobotMessage),
    /// Another process's liveliness token appeared (an agent, the
    /// `coordinator`, the simulated `world`).
    Alive(Name),
    /// A liveliness token went away (left, crashed, or its lease expired).
    Lost(Name),
}

/// The agent an agent-topic message comes from (its state's agent, a
/// delta's, coverage's or photo's source); `None` for other messages.
pub fn source_of(m: &Message) -> Option<&Name> {
    match m {
        Message::State(s) => Some(&s.agent),
        Message::Map(d) => Some(&d.source),
        Message::Coverage(c) => Some(&c.source),
        Message::Photo(p) => Some(&p.source),
        Message::Snapshot(s) => Some(&s.source),
        Message::Assignment(_) | Message::Ack(_) | Message::Tick(_) | Message::Decided(_) => None,
    }
}

fn topic_of(m: &Message) -> Option<AgentTopic> {
    match m {
        Message::State(_) => Some(AgentTopic::State),
        Message::Map(_) => Some(AgentTopic::Map),
        Message::Coverage(_) => Some(AgentTopic::Coverage),
        Message::Photo(_) => Some(AgentTopic::Photo),
        Message::Assignment(_) | Message::Snapshot(_) | Message::Ack(_) | Message::Tick(_) | Message::Decided(_) => {
            None
        }
    }
}

/// What arrived under a key, valid.
enum Accepted {
    Fleet(Message),
    Robot(RobotMessage),
}

/// Decodes one sample under `key`; the error says why it was dropped.
fn accept(fleet: &Name, own: Option<&Name>, key: &str, bytes: &[u8]) -> Result<Option<Accepted>, String> {
    match keys::parse(fleet, key) {
        Some(Key::Agent(src, topic)) => {
            if own == Some(&src) {
                return Ok(None);
            }
            let m = decode_kind(bytes, topic.as_str()).map_err(|e| e.to_string())?;
            match source_of(&m) {
                Some(s) if *s == src => Ok(Some(Accepted::Fleet(m))),
                Some(s) => Err(format!("source {s} does not match the key's agent {src}")),
                None => Err("no source".into()),
            }
        }
        Some(Key::Assignment(agent)) => {
            let m = decode_kind(bytes, "assignment").map_err(|e| e.to_string())?;
            match &m {
                Message::Assignment(a) if a.agent == agent => Ok(Some(Accepted::Fleet(m))),
                Message::Assignment(a) => Err(format!("assignment for {} under the key of {agent}", a.agent)),
                _ => Err("not an assignment".into()),
            }
        }
        Some(Key::PhotoAck(agent)) => {
            let m = decode_kind(bytes, "ack").map_err(|e| e.to_string())?;
            match &m {
                Message::Ack(a) if a.agent == agent => Ok(Some(Accepted::Fleet(m))),
                Message::Ack(a) => Err(format!("acknowledgement for {} under the key of {agent}", a.agent)),
                _ => Err("not an acknowledgement".into()),
            }
        }
        Some(Key::WorldTick) => Ok(Some(Accepted::Fleet(decode_kind(bytes, "tick").map_err(|e| e.to_string())?))),
        Some(Key::CoordinatorTick) => {
            Ok(Some(Accepted::Fleet(decode_kind(bytes, "decided").map_err(|e| e.to_string())?)))
        }
        Some(Key::Robot(id, topic)) => {
            let m = robot::decode(topic, bytes).map_err(|e| e.to_string())?;
            if *m.robot() != id {
                return Err(format!("robot {} does not match the key's robot {id}", m.robot()));
            }
            Ok(Some(Accepted::Robot(m)))
        }
        _ => Err("not a key of this fleet".into()),
    }
}

/// Declares a background subscriber that validates every sample under
/// `key_expr` and forwards the valid ones.
async fn subscribe(
    session: &zenoh::Session,
    key_expr: String,
    fleet: &Name,
    own: Option<Name>,
    tx: &mpsc::Sender<FleetEvent>,
    shared: &Arc<Shared>,
) -> Result<(), FleetError> {
    let (tx, shared, fleet) = (tx.clone(), shared.clone(), fleet.clone());
    session
        .declare_subscriber(key_expr)
        .callback(move |sample| {
            let key = sample.key_expr().as_str().to_string();
            let counters = &shared.counters;
            match accept(&fleet, own.as_ref(), &key, &sample.payload().to_bytes()) {
                Ok(Some(Accepted::Fleet(Message::Ack(a)))) => {
                    // The coordinator holds this agent's records up to here.
                    counters.accepted.fetch_add(1, Ordering::Relaxed);
                    shared.acked.fetch_max(a.received, Ordering::Relaxed);
                    shared.unacked.lock().expect("unacked lock").retain(|&p, _| p >= a.received);
                }
                Ok(Some(Accepted::Fleet(m))) => {
                    match shared.stale(&m) {
                        Some(Stale::Older(why)) => {
                            counters.stale.fetch_add(1, Ordering::Relaxed);
                            tracing::debug!("dropped a message on {key}: {why}");
                            return;
                        }
                        Some(Stale::Copy(what)) => {
                            counters.copies.fetch_add(1, Ordering::Relaxed);
                            tracing::trace!("ignored a message on {key}: {what}");
                            return;
                        }
                        None => {}
                    }
                    counters.accepted.fetch_add(1, Ordering::Relaxed);
                    forward_then(&tx, counters, FleetEvent::Message(m), |e| {
                        if let FleetEvent::Message(m) = e {
                            if let Some(s) = source_of(m) {
                                shared.absorb(s, m);
                            }
                        }
                    });
                }
                Ok(Some(Accepted::Robot(m))) => {
                    counters.accepted.fetch_add(1, Ordering::Relaxed);
                    forward(&tx, counters, FleetEvent::Robot(m));
                }
                Ok(None) => {}
                Err(why) => {
                    counters.rejected.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!("dropped a message on {key}: {why}");
                }
            }
        })
        .background()
        .await
        .map_err(zerr)
}

/// Largest photo image an agent serves over Zenoh.
pub const MAX_IMAGE_BYTES: u64 = 32 << 20;

/// The bytes of the camera's image file at `path` (what a photo record's
/// `image` names), or why it cannot be served.
fn read_image(path: &str) -> Result<Vec<u8>, String> {
    if path.is_empty() {
        return Err("the camera named no image for this photo".into());
    }
    let size = std::fs::metadata(path).map_err(|e| format!("image {path}: {e}"))?.len();
    if size > MAX_IMAGE_BYTES {
        return Err(format!("image {path}: {size} bytes, more than the {MAX_IMAGE_BYTES} served"));
    }
    std::fs::read(path).map_err(|e| format!("image {path}: {e}"))
}

/// Asks `source` for its snapshot and delivers the valid reply.
async fn fetch_snapshot(
    session: zenoh::Session,
    fleet: Name,
    source: Name,
    tx: mpsc::Sender<FleetEvent>,
    shared: Arc<Shared>,
) {
    let key = keys::snapshot(&fleet, &source);
    let mut got = false;
    match session.get(&key).timeout(FETCH_TIMEOUT).await {
        Ok(replies) => {
            while let Ok(reply) = replies.recv_async().await {
                let sample = match reply.result() {
                    Ok(s) => s,
                    Err(e) => {
                        tracing::warn!("{key}: an error reply: {:?}", e.payload().try_to_string());
                        continue;
                    }
                };
                let m = match decode_kind(&sample.payload().to_bytes(), "snapshot") {
                    Ok(Message::Snapshot(s)) if s.source == source => Message::Snapshot(s),
                    Ok(_) => {
                        shared.counters.rejected.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!("dropped a reply on {key}: a snapshot of another source");
                        continue;
                    }
                    Err(e) => {
                        shared.counters.rejected.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!("dropped a reply on {key}: {e}");
                        continue;
                    }
                };
                if forward_then(&tx, &shared.counters, FleetEvent::Message(m), |e| {
                    if let FleetEvent::Message(m) = e {
                        shared.counters.snapshots.fetch_add(1, Ordering::Relaxed);
                        shared.absorb(&source, m);
                    }
                }) {
                    got = true;
                }
            }
        }
        Err(e) => tracing::warn!("{key}: {e}"),
    }
    if !got {
        shared.counters.snapshot_failures.fetch_add(1, Ordering::Relaxed);
        tracing::debug!("no snapshot from {source} (unreachable, or gone)");
    }
    shared.fetched(&source);
}

/// A process's session in the fleet.
pub struct FleetLink {
    session: zenoh::Session,
    fleet: Name,
    id: Name,
    shared: Arc<Shared>,
    events: mpsc::Sender<FleetEvent>,
    token: Option<zenoh::liveliness::LivelinessToken>,
    /// Its background tasks (snapshot queries, the connection watch, the
    /// records' resending), stopped with it.
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Drop for FleetLink {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}

impl std::fmt::Debug for FleetLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FleetLink").field("fleet", &self.fleet).field("id", &self.id).finish()
    }
}

/// What a link subscribes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// An agent: its peers' topics (not its own) and its assignment.
    Agent,
    /// Every agent's topics: the coordinator, the simulated world, recorders.
    Observer,
    /// A robot's vehicle or camera (or a driver bridging them): none of the
    /// fleet's topics; it subscribes to its own robot's goals and triggers
    /// ([`FleetLink::subscribe_robot`]).
    Robot,
}

impl FleetLink {
    /// Opens the session and subscribes for `role`; events arrive on the
    /// returned channel. The liveliness token comes with [`Self::announce`].
    pub async fn open(
        params: &ZenohParams,
        fleet: Name,
        id: Name,
        role: Role,
    ) -> Result<(Self, FleetEvents), FleetError> {
        let session = zenoh::open(params.to_config()?).await.map_err(zerr)?;
        let (fetch_tx, mut fetch_rx) = mpsc::channel::<Name>(1024);
        let shared = Arc::new(Shared::new(id.clone(), role != Role::Robot, role == Role::Agent, fetch_tx));
        let (tx, rx) = mpsc::channel(params.event_buffer);
        let own = (role == Role::Agent).then(|| id.clone());
        let mut key_exprs: Vec<String> = match role {
            Role::Agent | Role::Observer => AgentTopic::ALL.iter().map(|t| keys::all_agents(&fleet, *t)).collect(),
            Role::Robot => Vec::new(),
        };
        if role == Role::Agent {
            key_exprs.push(keys::assignment(&fleet, &id));
            key_exprs.push(keys::photo_ack(&fleet, &id));
            // Its own robot's pose, motion status and photos.
            key_exprs.extend(RobotTopic::FROM_ROBOT.iter().map(|t| keys::robot(&fleet, &id, *t)));
        }
        for ke in key_exprs {
            subscribe(&session, ke, &fleet, own.clone(), &tx, &shared).await?;
        }
        if role == Role::Agent {
            let for_images = (shared.clone(), fleet.clone());
            // Its snapshot, for peers that missed something.
            let (shared, fleet) = (shared.clone(), fleet.clone());
            session
                .declare_queryable(keys::snapshot(&fleet, &id))
                .callback(move |query| {
                    let snapshot = match &shared.published {
                        Some(p) => p.lock().expect("published lock").snapshot(),
                        None => return,
                    };
                    match encode(&Message::Snapshot(snapshot)) {
                        Ok(bytes) => {
                            shared.counters.served.fetch_add(1, Ordering::Relaxed);
                            if let Err(e) = query.reply(keys::snapshot(&fleet, &shared.id), bytes).wait() {
                                tracing::warn!("could not serve a snapshot: {e}");
                            }
                        }
                        Err(e) => tracing::error!("could not encode this agent's snapshot: {e}"),
                    }
                })
                .background()
                .await
                .map_err(zerr)?;
            // Its photos' images, for dashboards.
            let (shared, fleet) = for_images;
            session
                .declare_queryable(keys::photo_images(&fleet, &id))
                .callback(move |query| {
                    let asked = query.key_expr().as_str().to_string();
                    let result = match keys::parse(&fleet, &asked) {
                        Some(Key::PhotoImage(who, n)) if who == shared.id => {
                            let image = shared
                                .published
                                .as_ref()
                                .and_then(|p| p.lock().expect("published lock").records_from(n).next().cloned())
                                .filter(|r| r.photo == n)
                                .map(|r| r.image);
                            match image {
                                Some(path) => {
                                    read_image(&path).map(|bytes| (keys::photo_image(&fleet, &who, n), bytes))
                                }
                                None => Err(format!("{} has no photo {n}", shared.id)),
                            }
                        }
                        // A wildcard query: the agent does not send all its images at once.
                        _ => Err(format!("{asked}: ask for one photo, agent/<id>/photo/<n>/image")),
                    };
                    let sent = match result {
                        Ok((key, bytes)) => {
                            shared.counters.served.fetch_add(1, Ordering::Relaxed);
                            query.reply(key, bytes).wait()
                        }
                        Err(why) => {
                            tracing::debug!("{asked}: {why}");
                            query.reply_err(why).wait()
                        }
                    };
                    if let Err(e) = sent {
                        tracing::warn!("could not answer {asked}: {e}");
                    }
                })
                .background()
                .await
                .map_err(zerr)?;
        }
        {
            let (tx, fleet, shared, me) = (tx.clone(), fleet.clone(), shared.clone(), id.clone());
            session
                .liveliness()
                .declare_subscriber(keys::all_alive(&fleet))
                .history(true)
                .callback(move |sample| {
                    let key = sample.key_expr().as_str();
                    let Some(Key::Alive(who)) = keys::parse(&fleet, key) else {
                        tracing::warn!("ignored a liveliness token {key}");
                        return;
                    };
                    if who == me {
                        return; // this process's own token
                    }
                    let up = sample.kind() == SampleKind::Put;
                    if who.as_str() == "coordinator" {
                        shared.coordinator_up.store(up, Ordering::Relaxed);
                    }
                    let event = if up { FleetEvent::Alive(who.clone()) } else { FleetEvent::Lost(who.clone()) };
                    if forward(&tx, &shared.counters, event) && up {
                        // A peer that joined late or came back: catch up with it.
                        shared.fetch(&who);
                    }
                })
                .background()
                .await
                .map_err(zerr)?;
        }
        let mut tasks = Vec::new();
        {
            let (session, fleet, tx, shared) = (session.clone(), fleet.clone(), tx.clone(), shared.clone());
            tasks.push(tokio::spawn(async move {
                while let Some(source) = fetch_rx.recv().await {
                    let (session, fleet, tx, shared) = (session.clone(), fleet.clone(), tx.clone(), shared.clone());
                    tokio::spawn(fetch_snapshot(session, fleet, source, tx, shared));
                }
            }));
        }
        tasks.push(tokio::spawn(watch_connection(session.clone(), shared.clone())));
        if role == Role::Agent {
            tasks.push(tokio::spawn(resend_records(session.clone(), fleet.clone(), shared.clone())));
        }
        Ok((FleetLink { session, fleet, id, shared, events: tx, token: None, tasks }, rx))
    }

    /// Declares this process's liveliness token `alive/<id>`. Call it after
    /// the last subscription: a peer that sees the token may publish to this
    /// process at once, and the declarations travel in order.
    pub async fn announce(&mut self) -> Result<(), FleetError> {
        if self.token.is_none() {
            let token =
                self.session.liveliness().declare_token(keys::alive(&self.fleet, &self.id)).await.map_err(zerr)?;
            self.token = Some(token);
        }
        Ok(())
    }

    /// Also delivers the validated messages under `key_expr` (e.g. every
    /// robot's goals: `keys::all_robots(fleet, RobotTopic::Goal)`).
    pub async fn subscribe(&self, key_expr: String) -> Result<(), FleetError> {
        subscribe(&self.session, key_expr, &self.fleet, None, &self.events, &self.shared).await
    }

    /// Also delivers robot `robot`'s messages on `topics` (`None`: every
    /// robot's): a vehicle subscribes to its goals and triggers, the
    /// simulated world to every robot's.
    pub async fn subscribe_robot(&self, robot: Option<&Name>, topics: &[RobotTopic]) -> Result<(), FleetError> {
        for &t in topics {
            let ke = match robot {
                Some(id) => keys::robot(&self.fleet, id, t),
                None => keys::all_robots(&self.fleet, t),
            };
            self.subscribe(ke).await?;
        }
        Ok(())
    }

    /// Publishes a message of the robot-side contract under its robot's key
    /// (`robot/<id>/<topic>`), reliably. An agent publishes goals and
    /// triggers for its own robot; a vehicle its poses and statuses.
    pub async fn publish_robot(&self, m: &RobotMessage) -> Result<(), FleetError> {
        let bytes = robot::encode(m).map_err(FleetError::OutgoingRobot)?;
        let key = keys::robot(&self.fleet, m.robot(), m.topic());
        let cc = if m.topic() == RobotTopic::Pose { CongestionControl::Drop } else { CongestionControl::Block };
        self.session.put(key, bytes).congestion_control(cc).await.map_err(zerr)
    }

    /// Publishes one of this process's messages under its key: agent topics
    /// under `agent/<id>/...` (the message's source must be this link's id),
    /// assignments under `coordinator/assignment/<agent>`.
    pub async fn publish(&self, m: &Message) -> Result<(), FleetError> {
        let bytes = encode(m).map_err(|source| FleetError::Outgoing { kind: m.kind(), source })?;
        let (key, congestion) = match (topic_of(m), source_of(m), m) {
            (Some(topic), Some(src), _) => {
                if *src != self.id {
                    return Err(FleetError::Outgoing {
                        kind: m.kind(),
                        source: DecodeError::Invalid {
                            field: "source",
                            reason: format!("{src} is not this agent ({})", self.id),
                        },
                    });
                }
                if let Message::Photo(p) = m {
                    self.shared.unacked.lock().expect("unacked lock").insert(p.photo, std::time::Instant::now());
                }
                // Lost or not, it is repaired: a peer that misses a delta
                // or a photo sees the gap and asks for the snapshot, and a
                // record is sent again until acknowledged. A congested or
                // cut link must not stall the agent.
                (keys::agent(&self.fleet, &self.id, topic), CongestionControl::Drop)
            }
            (_, _, Message::Assignment(a)) => (keys::assignment(&self.fleet, &a.agent), CongestionControl::Block),
            (_, _, Message::Ack(a)) => (keys::photo_ack(&self.fleet, &a.agent), CongestionControl::Drop),
            (_, _, Message::Tick(_) | Message::Decided(_)) => {
                let (owner, key) = match m {
                    Message::Tick(_) => ("world", keys::world_tick(&self.fleet)),
                    _ => ("coordinator", keys::coordinator_tick(&self.fleet)),
                };
                if self.id.as_str() != owner {
                    return Err(FleetError::Outgoing {
                        kind: m.kind(),
                        source: DecodeError::Invalid {
                            field: "kind",
                            reason: format!("only the {owner} publishes a {} ({} is not)", m.kind(), self.id),
                        },
                    });
                }
                // The lockstep waits for it: never dropped.
                (key, CongestionControl::Block)
            }
            (_, _, Message::Snapshot(_)) => {
                return Err(FleetError::Outgoing {
                    kind: m.kind(),
                    source: DecodeError::Invalid {
                        field: "kind",
                        reason: "a snapshot is served, not published".into(),
                    },
                })
            }
            _ => unreachable!("agent topics carry a source"),
        };
        let mine = matches!(m, Message::Map(_) | Message::Coverage(_) | Message::Photo(_));
        if mine {
            self.shared.counters.published_bytes.fetch_add(bytes.len() as u64, Ordering::Relaxed);
        }
        let sent = self.session.put(key, bytes).congestion_control(congestion).await.map_err(zerr);
        // Kept for the snapshot after it is on its way (not in its path).
        if let (true, Some(p)) = (mine, &self.shared.published) {
            p.lock().expect("published lock").record(m);
        }
        sent
    }

    /// Everything this agent has published (what it serves as its
    /// snapshot), if it is an agent.
    pub fn own_snapshot(&self) -> Option<Snapshot> {
        self.shared.published.as_ref().map(|p| p.lock().expect("published lock").snapshot())
    }

    /// Keeps `m`, one of this agent's own map deltas, coverage or photo
    /// records, in what it serves as its snapshot before it is published
    /// (publishing keeps it too; keeping twice changes nothing). The agent
    /// writes its state file from that snapshot ahead of publishing a
    /// photo, so a crash between the two never gives a photo's number out
    /// twice. Other messages are ignored.
    pub fn keep_own(&self, m: &Message) {
        if let Some(p) = &self.shared.published {
            p.lock().expect("published lock").record(m);
        }
    }

    /// Takes back what this agent published before it restarted (its
    /// state file): served in its snapshot again, and its photo records
    /// sent again until the coordinator acknowledges them. The snapshot
    /// must be this agent's own.
    pub fn restore(&self, s: &Snapshot) -> Result<(), FleetError> {
        let invalid = |reason: String| FleetError::Outgoing {
            kind: "snapshot",
            source: DecodeError::Invalid { field: "source", reason },
        };
        if s.source != self.id {
            return Err(invalid(format!("{} is not this agent ({})", s.source, self.id)));
        }
        let Some(published) = &self.shared.published else {
            return Err(invalid(format!("{} publishes no snapshot", self.id)));
        };
        let mut p = published.lock().expect("published lock");
        p.record(&Message::Map(s.map.clone()));
        for c in &s.coverage {
            p.record(&Message::Coverage(c.clone()));
        }
        // Due at once: the coordinator acknowledges those it holds.
        let now = std::time::Instant::now();
        let due = now.checked_sub(RESEND_AFTER).unwrap_or(now);
        let mut unacked = self.shared.unacked.lock().expect("unacked lock");
        for r in &s.photos {
            p.record(&Message::Photo(r.clone()));
            unacked.insert(r.photo, due);
        }
        Ok(())
    }

    /// The encoded size of this agent's snapshot now, bytes (0 if it
    /// serves none).
    pub fn snapshot_bytes(&self) -> usize {
        self.shared.published.as_ref().map_or(0, |p| {
            encode(&Message::Snapshot(p.lock().expect("published lock").snapshot())).map_or(0, |b| b.len())
        })
    }

    /// Publishes raw bytes under any key of the fleet (for tools and tests
    /// that exercise the receivers' validation).
    pub async fn publish_raw(&self, key: &str, bytes: Vec<u8>) -> Result<(), FleetError> {
        self.session.put(key, bytes).congestion_control(CongestionControl::Block).await.map_err(zerr)
    }

    /// The endpoints this session listens on (with the real port where the
    /// configuration said 0).
    pub async fn locators(&self) -> Vec<String> {
        self.session.info().locators().await.into_iter().map(|l| l.to_string()).collect()
    }

    /// How much of each peer this link has delivered (every map delta up
    /// to a sequence, photos from 0 on).
    pub fn digest(&self) -> Vec<PeerDigest> {
        self.shared.digest()
    }

    /// The photo records of `source` delivered, from 0 on without a gap.
    pub fn records(&self, source: &Name) -> u32 {
        self.shared.records(source)
    }

    /// Asks `source` for its snapshot (catch-up), as a gap would.
    pub fn fetch_snapshot(&self, source: &Name) {
        self.shared.fetch(source);
    }

    /// The Zenoh session (for queryables and queries).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// This process's id.
    pub fn id(&self) -> &Name {
        &self.id
    }

    /// The fleet.
    pub fn fleet(&self) -> &Name {
        &self.fleet
    }

    /// What arrived and what was dropped.
    pub fn counters(&self) -> &Counters {
        &self.shared.counters
    }

    /// Closes the session (the liveliness token goes with it).
    pub async fn close(self) -> Result<(), FleetError> {
        for t in &self.tasks {
            t.abort();
        }
        self.session.close().await.map_err(zerr)
    }
}

/// How often the link looks at its connections.
const WATCH_PERIOD: std::time::Duration = std::time::Duration::from_millis(500);

/// Watches the session's routers and peers: counts and logs each time it
/// loses them all and finds one again, and then catches up with every
/// source it knows (what was published meanwhile did not reach it).
async fn watch_connection(session: zenoh::Session, shared: Arc<Shared>) {
    let mut connected = None;
    loop {
        let n = session.info().routers_zid().await.count() + session.info().peers_zid().await.count();
        match (connected, n > 0) {
            (Some(true), false) => tracing::warn!("{}: lost every router and peer: reconnecting", shared.id),
            (Some(false), true) => {
                let k = shared.counters.reconnects.fetch_add(1, Ordering::Relaxed) + 1;
                tracing::info!("{}: connected again (reconnection {k}): catching up", shared.id);
                for s in shared.sources() {
                    shared.fetch(&s);
                }
            }
            _ => {}
        }
        connected = Some(n > 0);
        tokio::time::sleep(WATCH_PERIOD).await;
    }
}

/// Sends an agent's photo records again, while a coordinator is up, until
/// it acknowledges them.
async fn resend_records(session: zenoh::Session, fleet: Name, shared: Arc<Shared>) {
    let key = keys::agent(&fleet, &shared.id, AgentTopic::Photo);
    loop {
        tokio::time::sleep(RESEND_AFTER).await;
        if !shared.coordinator_up.load(Ordering::Relaxed) {
            continue;
        }
        let now = std::time::Instant::now();
        let due: Vec<u32> = {
            let mut unacked = shared.unacked.lock().expect("unacked lock");
            let due: Vec<u32> = unacked.iter().filter(|(_, &at)| now - at >= RESEND_AFTER).map(|(&p, _)| p).collect();
            for p in &due {
                unacked.insert(*p, now);
            }
            due
        };
        let Some(published) = &shared.published else { return };
        let records: Vec<Message> = {
            let p = published.lock().expect("published lock");
            p.records_from(0).filter(|r| due.contains(&r.photo)).cloned().map(Message::Photo).collect()
        };
        for m in records {
            let Ok(bytes) = encode(&m) else { continue };
            shared.counters.resent.fetch_add(1, Ordering::Relaxed);
            if let Err(e) = session.put(&key, bytes).congestion_control(CongestionControl::Drop).await {
                tracing::warn!("{}: could not send a photo record again: {e}", shared.id);
            }
        }
    }
}
