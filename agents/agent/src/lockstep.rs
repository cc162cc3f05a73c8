//! The agent's side of `bestshot sim`'s deterministic lockstep.
//!
//! In lockstep the world closes every tick with a barrier
//! ([`TickBarrier`]: what each agent had published when the tick ended),
//! and the coordinator answers it once it has decided on exactly those
//! states ([`TickDecided`]: each agent's newest assignment epoch). Before
//! an agent decides on tick `k`, it waits for the barrier of tick `k - 1`
//! and the coordinator's answer, and for every message they list to have
//! arrived; then it merges exactly those, in a canonical order (map deltas,
//! then coverage, then assignments; each by source and sequence), and keeps
//! what came early (a peer's tick-`k` delta, say) for the next tick. What
//! an agent decides on tick `k` then depends on the seed and on the
//! messages of ticks before `k`, never on the order in which they arrived.
//!
//! A snapshot (catch-up) is split into the map delta and the coverage it
//! repeats, so its parts are admitted by the same bounds. Nothing waits
//! forever: after [`BARRIER_WAIT`] the agent merges what it has and goes
//! on, logs why, and counts it (a coordinator restarting, a message lost).

use std::collections::BTreeMap;
use std::time::Duration;

use bestshot_proto::keys::Name;
use bestshot_proto::{Message, PeerDigest, TickBarrier, TickDecided};

/// The longest an agent waits for a tick's barrier and what it lists.
pub const BARRIER_WAIT: Duration = Duration::from_secs(3);

/// What the agent knows of the lockstep's barriers.
#[derive(Debug, Default)]
pub struct Lockstep {
    barrier: Option<TickBarrier>,
    decided: Option<TickDecided>,
    /// The coordinator's token went away (it does not answer barriers).
    coordinator_lost: bool,
    /// Per peer: the newest map sequence and the photos merged.
    merged: BTreeMap<Name, (u64, u32)>,
    /// Ticks decided on without the whole barrier (waited too long).
    pub timeouts: u64,
}

/// A message's place in the canonical order.
fn order(m: &Message) -> (u8, &str, u64) {
    match m {
        Message::Map(d) => (0, d.source.as_str(), d.seq),
        Message::Coverage(c) => (1, c.source.as_str(), u64::from(c.photo)),
        Message::Assignment(a) => (2, a.agent.as_str(), a.epoch),
        _ => (3, "", 0),
    }
}

impl Lockstep {
    /// Takes in a barrier or the coordinator's answer (newest wins).
    pub fn absorb(&mut self, m: &Message) {
        match m {
            Message::Tick(b) if self.barrier.as_ref().is_none_or(|x| b.tick >= x.tick) => {
                self.barrier = Some(b.clone())
            }
            Message::Decided(d) if self.decided.as_ref().is_none_or(|x| d.tick >= x.tick) => {
                self.decided = Some(d.clone())
            }
            _ => {}
        }
    }

    /// The coordinator's token went away (`false`) or came back (`true`).
    pub fn coordinator(&mut self, up: bool) {
        self.coordinator_lost = !up;
    }

    /// What a peer's message adds to what waits to be merged: a snapshot
    /// becomes the map delta and the coverage it repeats.
    pub fn queue(pending: &mut Vec<Message>, m: Message) {
        match m {
            Message::Snapshot(s) => {
                if !s.map.cells.is_empty() {
                    pending.push(Message::Map(s.map));
                }
                pending.extend(s.coverage.into_iter().map(Message::Coverage));
            }
            m => pending.push(m),
        }
    }

    /// Whether everything the barrier before tick `tick` lists is here
    /// (merged or in `pending`); otherwise what is missing.
    pub fn ready(&self, me: &Name, tick: u64, my_epoch: u64, pending: &[Message]) -> Result<(), String> {
        let Some(before) = tick.checked_sub(1) else { return Ok(()) };
        let b = match &self.barrier {
            Some(b) if b.tick == before => b,
            Some(b) => return Err(format!("the world's barrier of tick {before} (the newest is of tick {})", b.tick)),
            None => return Err(format!("the world's barrier of tick {before}")),
        };
        for a in b.agents.iter().filter(|a| a.agent != *me) {
            let (mut map, mut photos) = self.merged.get(&a.agent).copied().unwrap_or((0, 0));
            for m in pending {
                match m {
                    Message::Map(d) if d.source == a.agent => map = map.max(d.seq),
                    Message::Coverage(c) if c.source == a.agent => photos = photos.max(c.photo + 1),
                    _ => {}
                }
            }
            if map < a.map_seq || photos < a.photos {
                return Err(format!(
                    "{}'s messages up to map delta {} and photo {} (here: {map}, {photos})",
                    a.agent, a.map_seq, a.photos
                ));
            }
        }
        if self.coordinator_lost {
            return Ok(());
        }
        let d = match &self.decided {
            Some(d) if d.tick == before => d,
            _ => return Err(format!("the coordinator's answer to the barrier of tick {before}")),
        };
        let want = d.epoch(me);
        let have = pending
            .iter()
            .filter_map(|m| match m {
                Message::Assignment(a) => Some(a.epoch),
                _ => None,
            })
            .fold(my_epoch, u64::max);
        if have < want {
            return Err(format!("its assignment of epoch {want} (here: {have})"));
        }
        Ok(())
    }

    /// Takes out of `pending` what tick `tick` merges, in the canonical
    /// order: for tick 0 nothing; after a barrier, what it (and the
    /// coordinator's answer) bounds; with `all` (the wait ran out), all.
    pub fn admit(&mut self, tick: u64, pending: &mut Vec<Message>, all: bool) -> Vec<Message> {
        let barrier = self.barrier.as_ref().filter(|b| tick.checked_sub(1) == Some(b.tick));
        let decided = self.decided.as_ref().filter(|d| tick.checked_sub(1) == Some(d.tick));
        let admissible = |m: &Message| {
            if all {
                return true;
            }
            let Some(b) = barrier else { return false };
            match m {
                Message::Map(d) => b.agent(&d.source).is_none_or(|a| d.seq <= a.map_seq),
                Message::Coverage(c) => b.agent(&c.source).is_none_or(|a| c.photo < a.photos),
                Message::Assignment(a) => decided.is_none_or(|d| a.epoch <= d.epoch(&a.agent)),
                _ => true,
            }
        };
        let (mut now, later): (Vec<Message>, Vec<Message>) = pending.drain(..).partition(admissible);
        *pending = later;
        now.sort_by(|x, y| order(x).cmp(&order(y)));
        for m in &now {
            match m {
                Message::Map(d) => {
                    let e = self.merged.entry(d.source.clone()).or_default();
                    e.0 = e.0.max(d.seq);
                }
                Message::Coverage(c) => {
                    let e = self.merged.entry(c.source.clone()).or_default();
                    e.1 = e.1.max(c.photo + 1);
                }
                _ => {}
            }
        }
        now
    }

    /// What it has merged of each peer (its state's `heard`).
    pub fn digest(&self) -> Vec<PeerDigest> {
        self.merged
            .iter()
            .map(|(source, &(map_seq, photos))| PeerDigest { source: source.clone(), map_seq, photos })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bestshot_proto::{Assignment, AssignmentEpoch, CoverageSamples, MapDelta, TickAgent};

    fn n(s: &str) -> Name {
        Name::new("test", s).unwrap()
    }

    fn delta(source: &str, seq: u64) -> Message {
        Message::Map(MapDelta { source: n(source), seq, dimension: 2, resolution: 1.0, cells: Vec::new() })
    }

    fn coverage(source: &str, photo: u32) -> Message {
        Message::Coverage(CoverageSamples { source: n(source), photo, dimension: 2, samples: Vec::new() })
    }

    fn barrier(tick: u64, agents: &[(&str, u64, u32)]) -> Message {
        Message::Tick(TickBarrier {
            tick,
            time_s: tick as f64 * 0.5,
            agents: agents
                .iter()
                .map(|&(a, map_seq, photos)| TickAgent { agent: n(a), state_seq: 1, map_seq, photos })
                .collect(),
        })
    }

    #[test]
    fn a_tick_merges_what_the_barrier_lists_in_one_order_whatever_the_arrival() {
        let mut one = Lockstep::default();
        one.coordinator(false);
        // r2's delta 8 and photo 1 belong to the next tick; r1's photo 0
        // arrived before its delta.
        let arrivals = vec![delta("r2", 8), coverage("r1", 0), delta("r2", 7), delta("r1", 3), coverage("r2", 1)];
        let mut pending = arrivals.clone();
        assert!(one.ready(&n("r0"), 5, 0, &pending).is_err(), "no barrier yet");
        one.absorb(&barrier(4, &[("r0", 2, 0), ("r1", 3, 1), ("r2", 7, 1)]));
        one.ready(&n("r0"), 5, 0, &pending).unwrap();
        let merged = one.admit(5, &mut pending, false);
        assert_eq!(merged, vec![delta("r1", 3), delta("r2", 7), coverage("r1", 0)]);
        assert_eq!(pending, vec![delta("r2", 8), coverage("r2", 1)]);
        // The same messages in another order merge the same.
        let mut other = Lockstep::default();
        other.coordinator(false);
        other.absorb(&barrier(4, &[("r0", 2, 0), ("r1", 3, 1), ("r2", 7, 1)]));
        let mut pending: Vec<Message> = arrivals.into_iter().rev().collect();
        assert_eq!(other.admit(5, &mut pending, false), merged);
        assert_eq!(one.digest(), other.digest());
    }

    #[test]
    fn a_tick_waits_for_what_is_missing_and_says_what() {
        let mut l = Lockstep::default();
        l.absorb(&barrier(0, &[("r0", 0, 0), ("r1", 4, 0)]));
        let pending = vec![delta("r1", 3)];
        let why = l.ready(&n("r0"), 1, 0, &pending).unwrap_err();
        assert!(why.contains("r1's messages up to map delta 4"), "{why}");
        let pending = vec![delta("r1", 4)];
        let why = l.ready(&n("r0"), 1, 0, &pending).unwrap_err();
        assert!(why.contains("coordinator's answer"), "{why}");
        l.absorb(&Message::Decided(TickDecided {
            tick: 0,
            epochs: vec![AssignmentEpoch { agent: n("r0"), epoch: 2 }],
        }));
        let why = l.ready(&n("r0"), 1, 0, &pending).unwrap_err();
        assert!(why.contains("assignment of epoch 2"), "{why}");
        let mut pending =
            vec![Message::Assignment(Assignment { agent: n("r0"), epoch: 2, region: None }), delta("r1", 4)];
        l.ready(&n("r0"), 1, 0, &pending).unwrap();
        let merged = l.admit(1, &mut pending, false);
        assert!(matches!(merged.last(), Some(Message::Assignment(_))), "assignments last: {merged:?}");
        // Tick 0 merges nothing; a wait that ran out merges everything.
        let mut early = vec![delta("r1", 9)];
        assert!(l.admit(0, &mut early, false).is_empty());
        assert_eq!(l.admit(7, &mut early, true).len(), 1);
    }
}
