//! What a fleet link keeps to survive its network (anti-entropy):
//!
//! - per source, how complete its publications are here
//!   ([`Completeness`]); a gap (a missed delta, photo or record, a state
//!   that names more than was heard, a peer that appears or comes back)
//!   asks the source for its snapshot, one query at a time per source;
//! - the newest state sequence and assignment epoch per agent: a message
//!   below them is stale (a replay, an old copy re-delivered after a
//!   reconnection) and dropped, counted, with the reason; one equal to
//!   them is a copy of what was delivered (a state sent again to answer a
//!   repeated tick or camera answer) and ignored, counted apart;
//! - an agent's own publications ([`Published`]): served as its snapshot,
//!   and its photo records sent again until the coordinator acknowledges
//!   them.

use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::Mutex;

use bestshot_proto::keys::Name;
use bestshot_proto::{LinkStats, Message, PeerDigest};
use tokio::sync::mpsc;

use crate::fusion::{Completeness, Published};

/// How long a snapshot query waits for its reply.
pub const FETCH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(5);
/// How long a photo record goes unacknowledged before it is sent again.
pub const RESEND_AFTER: std::time::Duration = std::time::Duration::from_secs(3);

/// What arrived from the network, and what was dropped.
#[derive(Debug, Default)]
pub struct Counters {
    /// Valid messages delivered.
    pub accepted: AtomicU64,
    /// Messages dropped (undecodable, wrong kind, wrong source, bad key).
    pub rejected: AtomicU64,
    /// Valid events dropped because the consumer was
    /// [`crate::fleet::ZenohParams::event_buffer`] events behind.
    pub overflowed: AtomicU64,
    /// Valid messages dropped as stale: a state or assignment older than
    /// one already delivered.
    pub stale: AtomicU64,
    /// Copies of the state or assignment delivered last (the same sequence
    /// or epoch), ignored: nothing is lost with them, so they are not
    /// counted as dropped. A lockstep agent answers a repeated tick with
    /// its state again, as often as the world repeats itself, which follows
    /// the wall clock: were they counted in [`LinkStats::dropped`], the
    /// states carrying it would differ in size between two runs of one seed.
    pub copies: AtomicU64,
    /// Gaps that asked for a snapshot.
    pub gaps: AtomicU64,
    /// Snapshots received and delivered.
    pub snapshots: AtomicU64,
    /// Snapshot queries that got no valid reply.
    pub snapshot_failures: AtomicU64,
    /// Times the session lost every router and peer and found one again.
    pub reconnects: AtomicU32,
    /// Photo records sent again for want of an acknowledgement.
    pub resent: AtomicU64,
    /// Bytes of the map deltas, coverage and photo records this agent
    /// published (what a history a late joiner replays would hold).
    pub published_bytes: AtomicU64,
    /// Snapshots this agent served.
    pub served: AtomicU64,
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

    /// The counts an agent reports in its state.
    pub fn stats(&self) -> LinkStats {
        let n = |c: &AtomicU64| c.load(Ordering::Relaxed);
        LinkStats {
            reconnects: self.reconnects.load(Ordering::Relaxed),
            gaps: n(&self.gaps),
            snapshots: n(&self.snapshots),
            dropped: n(&self.rejected) + n(&self.overflowed) + n(&self.stale),
        }
    }
}

/// Why a state or assignment is not delivered.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Stale {
    /// Older than the one delivered last: dropped.
    Older(String),
    /// The one delivered last, again: ignored.
    Copy(String),
}

#[derive(Debug, Default)]
struct Track {
    complete: Completeness,
    fetching: bool,
    again: bool,
}

/// The newest state sequence and assignment epoch delivered, per agent.
#[derive(Debug, Default)]
struct Latest {
    states: HashMap<Name, u64>,
    epochs: HashMap<Name, u64>,
}

/// Shared by a link's subscription callbacks (on Zenoh's threads) and its
/// tasks.
#[derive(Debug)]
pub(crate) struct Shared {
    pub(crate) counters: Counters,
    pub(crate) id: Name,
    /// Whether this link asks for snapshots (agents and observers do).
    fetches: bool,
    tracks: Mutex<BTreeMap<Name, Track>>,
    latest: Mutex<Latest>,
    /// An agent's own publications.
    pub(crate) published: Option<Mutex<Published>>,
    /// When each unacknowledged photo record was last sent.
    pub(crate) unacked: Mutex<BTreeMap<u32, std::time::Instant>>,
    pub(crate) acked: AtomicU32,
    pub(crate) coordinator_up: AtomicBool,
    fetch_tx: mpsc::Sender<Name>,
}

impl Shared {
    pub(crate) fn new(id: Name, fetches: bool, publishes: bool, fetch_tx: mpsc::Sender<Name>) -> Self {
        Shared {
            counters: Counters::default(),
            published: publishes.then(|| Mutex::new(Published::new(id.clone()))),
            id,
            fetches,
            tracks: Mutex::default(),
            latest: Mutex::default(),
            unacked: Mutex::default(),
            acked: AtomicU32::new(0),
            coordinator_up: AtomicBool::new(false),
            fetch_tx,
        }
    }

    /// Why `m` is not delivered, if it is not: a state or an assignment
    /// older than the one delivered last for its agent, or a copy of it.
    /// Records it as the newest otherwise.
    pub(crate) fn stale(&self, m: &Message) -> Option<Stale> {
        let mut latest = self.latest.lock().expect("latest lock");
        let (map, who, n, what) = match m {
            Message::State(s) => (&mut latest.states, &s.agent, s.seq, "state sequence"),
            Message::Assignment(a) => (&mut latest.epochs, &a.agent, a.epoch, "assignment epoch"),
            _ => return None,
        };
        match map.get(who) {
            Some(&last) if n == last => Some(Stale::Copy(format!("a copy of {what} {n} of {who}, delivered already"))),
            Some(&last) if n < last => {
                Some(Stale::Older(format!("stale: {what} {n} of {who}, {last} already delivered")))
            }
            _ => {
                map.insert(who.clone(), n);
                None
            }
        }
    }

    /// Takes in a delivered message of `source`; asks for its snapshot if
    /// the message shows a gap.
    pub(crate) fn absorb(&self, source: &Name, m: &Message) {
        if !self.fetches || *source == self.id {
            return;
        }
        let gap = self.tracks.lock().expect("tracks lock").entry(source.clone()).or_default().complete.absorb(m);
        if gap {
            self.counters.gaps.fetch_add(1, Ordering::Relaxed);
            tracing::debug!("{}: a gap in {source}'s {} messages: asking for its snapshot", self.id, m.kind());
            self.fetch(source);
        }
    }

    /// Asks `source` for its snapshot (after one in flight, if any).
    pub(crate) fn fetch(&self, source: &Name) {
        if !self.fetches || *source == self.id || bestshot_proto::keys::is_reserved(source) {
            return;
        }
        let mut tracks = self.tracks.lock().expect("tracks lock");
        let t = tracks.entry(source.clone()).or_default();
        if t.fetching {
            t.again = true;
            return;
        }
        t.fetching = true;
        if self.fetch_tx.try_send(source.clone()).is_err() {
            t.fetching = false;
            tracing::warn!("{}: too many snapshot queries queued: not asking {source}", self.id);
        }
    }

    /// Every source heard of.
    pub(crate) fn sources(&self) -> Vec<Name> {
        self.tracks.lock().expect("tracks lock").keys().cloned().collect()
    }

    /// The query to `source` ended; asks again if a gap came meanwhile.
    pub(crate) fn fetched(&self, source: &Name) {
        let again = {
            let mut tracks = self.tracks.lock().expect("tracks lock");
            let t = tracks.entry(source.clone()).or_default();
            t.fetching = false;
            std::mem::take(&mut t.again)
        };
        if again {
            self.fetch(source);
        }
    }

    /// How much of each source this link delivered.
    pub(crate) fn digest(&self) -> Vec<PeerDigest> {
        self.tracks
            .lock()
            .expect("tracks lock")
            .iter()
            .map(|(s, t)| PeerDigest { source: s.clone(), map_seq: t.complete.map_seq(), photos: t.complete.photos() })
            .collect()
    }

    /// Photo records delivered from `source`, from 0 on without a gap.
    pub(crate) fn records(&self, source: &Name) -> u32 {
        self.tracks.lock().expect("tracks lock").get(source).map_or(0, |t| t.complete.records())
    }
}
