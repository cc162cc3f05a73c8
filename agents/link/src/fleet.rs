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

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use bestshot_proto::keys::{self, AgentTopic, Key, Name};
use bestshot_proto::robot::{self, ContractError, RobotMessage, RobotTopic};
use bestshot_proto::{decode_kind, encode, DecodeError, Message};
use serde::{Deserialize, Serialize};
use tokio::sync::mpsc;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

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

/// What arrived from the network, and what was dropped.
#[derive(Debug, Default)]
pub struct Counters {
    /// Valid messages delivered.
    pub accepted: AtomicU64,
    /// Messages dropped (undecodable, wrong kind, wrong source, bad key).
    pub rejected: AtomicU64,
    /// Valid events dropped because the consumer was
    /// [`ZenohParams::event_buffer`] events behind.
    pub overflowed: AtomicU64,
}

impl Counters {
    /// `(accepted, rejected)` now.
    pub fn snapshot(&self) -> (u64, u64) {
        (self.accepted.load(Ordering::Relaxed), self.rejected.load(Ordering::Relaxed))
    }

    /// Events dropped for a full channel so far.
    pub fn overflowed(&self) -> u64 {
        self.overflowed.load(Ordering::Relaxed)
    }
}

/// The fleet events of one link, in arrival order (bounded: see the module
/// documentation).
pub type FleetEvents = mpsc::Receiver<FleetEvent>;

/// Hands `event` to the consumer without waiting; counts and logs (the
/// first, then every 1000th) what a full channel drops.
fn forward(tx: &mpsc::Sender<FleetEvent>, counters: &Counters, event: FleetEvent) {
    match tx.try_send(event) {
        Ok(()) => {}
        Err(mpsc::error::TrySendError::Full(e)) => {
            let n = counters.overflowed.fetch_add(1, Ordering::Relaxed) + 1;
            if n == 1 || n % 1000 == 0 {
                tracing::error!(
                    "the fleet link's consumer is {} events behind: dropped {n} events so far (this one: {})",
                    tx.max_capacity(),
                    match &e {
                        FleetEvent::Message(m) => m.kind(),
                        FleetEvent::Robot(m) => m.topic().as_str(),
                        FleetEvent::Alive(_) => "alive",
                        FleetEvent::Lost(_) => "lost",
                    }
                );
            }
        }
        Err(mpsc::error::TrySendError::Closed(_)) => {}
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
        Message::Assignment(_) => None,
    }
}

fn topic_of(m: &Message) -> Option<AgentTopic> {
    match m {
        Message::State(_) => Some(AgentTopic::State),
        Message::Map(_) => Some(AgentTopic::Map),
        Message::Coverage(_) => Some(AgentTopic::Coverage),
        Message::Photo(_) => Some(AgentTopic::Photo),
        Message::Assignment(_) => None,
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
    counters: &Arc<Counters>,
) -> Result<(), FleetError> {
    let (tx, counters, fleet) = (tx.clone(), counters.clone(), fleet.clone());
    session
        .declare_subscriber(key_expr)
        .callback(move |sample| {
            let key = sample.key_expr().as_str().to_string();
            match accept(&fleet, own.as_ref(), &key, &sample.payload().to_bytes()) {
                Ok(Some(m)) => {
                    counters.accepted.fetch_add(1, Ordering::Relaxed);
                    let event = match m {
                        Accepted::Fleet(m) => FleetEvent::Message(m),
                        Accepted::Robot(m) => FleetEvent::Robot(m),
                    };
                    forward(&tx, &counters, event);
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

/// A process's session in the fleet.
pub struct FleetLink {
    session: zenoh::Session,
    fleet: Name,
    id: Name,
    counters: Arc<Counters>,
    events: mpsc::Sender<FleetEvent>,
    token: Option<zenoh::liveliness::LivelinessToken>,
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
        let counters = Arc::new(Counters::default());
        let (tx, rx) = mpsc::channel(params.event_buffer);
        let own = (role == Role::Agent).then(|| id.clone());
        let mut key_exprs: Vec<String> = match role {
            Role::Agent | Role::Observer => AgentTopic::ALL.iter().map(|t| keys::all_agents(&fleet, *t)).collect(),
            Role::Robot => Vec::new(),
        };
        if role == Role::Agent {
            key_exprs.push(keys::assignment(&fleet, &id));
            // Its own robot's pose, motion status and photos.
            key_exprs.extend(RobotTopic::FROM_ROBOT.iter().map(|t| keys::robot(&fleet, &id, *t)));
        }
        for ke in key_exprs {
            subscribe(&session, ke, &fleet, own.clone(), &tx, &counters).await?;
        }
        {
            let (tx, fleet, counters, me) = (tx.clone(), fleet.clone(), counters.clone(), id.clone());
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
                    let event = match sample.kind() {
                        SampleKind::Put => FleetEvent::Alive(who),
                        SampleKind::Delete => FleetEvent::Lost(who),
                    };
                    forward(&tx, &counters, event);
                })
                .background()
                .await
                .map_err(zerr)?;
        }
        Ok((FleetLink { session, fleet, id, counters, events: tx, token: None }, rx))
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
        subscribe(&self.session, key_expr, &self.fleet, None, &self.events, &self.counters).await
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
                let cc = if topic == AgentTopic::State { CongestionControl::Drop } else { CongestionControl::Block };
                (keys::agent(&self.fleet, &self.id, topic), cc)
            }
            (_, _, Message::Assignment(a)) => (keys::assignment(&self.fleet, &a.agent), CongestionControl::Block),
            _ => unreachable!("agent topics carry a source"),
        };
        self.session.put(key, bytes).congestion_control(congestion).await.map_err(zerr)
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
        &self.counters
    }

    /// Closes the session (the liveliness token goes with it).
    pub async fn close(self) -> Result<(), FleetError> {
        self.session.close().await.map_err(zerr)
    }
}
