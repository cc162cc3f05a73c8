//! Fusing what peers publish: occupancy deltas and photos' coverage samples
//! (DESIGN.md, "Wire and merge semantics"; invariant 4).
//!
//! Both merges are idempotent, commutative and associative, so a message
//! received twice, late or out of order leaves the same state:
//!
//! * [`PeerMaps`] keeps, per source and cell, the log-odds of the highest
//!   sequence number seen (last-writer-wins by the source's own sequence;
//!   a tie, which only a misbehaving source can produce, keeps the larger
//!   value, so even then the order does not matter). The fused log-odds of
//!   a cell is the sum over sources (independent evidence), clamped.
//! * [`CoverageSet`] is a grow-only set of photos keyed by (source, photo);
//!   two different payloads under one key (again a misbehaving source)
//!   resolve to the one whose encoding sorts first.
//! * A [`Snapshot`] ([`Published`]: everything one source published) is
//!   merged as the delta and photos it repeats, so it obeys the same laws.
//! * [`Completeness`] tells a receiver when a source's sequence has a gap.

use std::collections::{BTreeMap, HashMap};

use bestshot_core::bayes::KeyMap;
use bestshot_proto::keys::Name;
use bestshot_proto::{Cell, CoverageSamples, MapDelta, Message, PhotoRecord, Snapshot};

/// Per-source occupancy evidence and its fusion.
///
/// Kept by cell: a cell's fused value is then one lookup, not one per
/// source (an agent of a fleet of eight fuses a cell on every change of its
/// own or a peer's evidence of it, tens of thousands of times a tick).
#[derive(Debug, Clone, Default)]
pub struct PeerMaps {
    /// The sources, in the order first met; [`Evidence::source`] indexes it.
    names: Vec<Name>,
    /// Per cell, each source's evidence of it, sorted by source name (the
    /// order its sum is taken in, so the sum does not depend on the order
    /// the sources were met in). Hashed as the agent's own map hashes its
    /// chunks ([`KeyMap`]): every key merged here goes into that map too,
    /// so SipHash here would guard nothing the map leaves open.
    cells: KeyMap<[i32; 3], Vec<Evidence>>,
    last_seq: BTreeMap<Name, u64>,
}

/// One source's evidence of a cell: the log-odds of the highest sequence.
#[derive(Debug, Clone, Copy)]
struct Evidence {
    source: u32,
    seq: u64,
    log_odds: f32,
}

impl PartialEq for PeerMaps {
    /// The same evidence, by source name (whatever order the sources were
    /// met in).
    fn eq(&self, other: &Self) -> bool {
        let named = |m: &PeerMaps, e: &Evidence| (m.names[e.source as usize].clone(), e.seq, e.log_odds);
        self.last_seq == other.last_seq
            && self.cells.len() == other.cells.len()
            && self.cells.iter().all(|(k, list)| {
                other.cells.get(k).is_some_and(|o| {
                    o.len() == list.len() && list.iter().zip(o).all(|(a, b)| named(self, a) == named(other, b))
                })
            })
    }
}

impl PeerMaps {
    /// Merges a delta; returns the cells whose fused value may have changed.
    pub fn apply(&mut self, delta: &MapDelta) -> Vec<[i32; 3]> {
        if delta.cells.is_empty() {
            // Nothing to merge (a snapshot of a source that mapped nothing yet).
            return Vec::new();
        }
        let source = match self.names.iter().position(|n| *n == delta.source) {
            Some(i) => i as u32,
            None => {
                self.names.push(delta.source.clone());
                (self.names.len() - 1) as u32
            }
        };
        let names = &self.names;
        let mut changed = Vec::new();
        for c in &delta.cells {
            let list = self.cells.entry(c.key).or_default();
            let newer = match list.iter_mut().find(|e| e.source == source) {
                None => {
                    let at = list.partition_point(|e| names[e.source as usize] < delta.source);
                    list.insert(at, Evidence { source, seq: delta.seq, log_odds: c.log_odds });
                    true
                }
                Some(e) if delta.seq > e.seq || (delta.seq == e.seq && c.log_odds > e.log_odds) => {
                    (e.seq, e.log_odds) = (delta.seq, c.log_odds);
                    true
                }
                Some(_) => false,
            };
            if newer {
                changed.push(c.key);
            }
        }
        let last = self.last_seq.entry(delta.source.clone()).or_insert(0);
        *last = (*last).max(delta.seq);
        changed
    }

    /// The sum of the sources' log-odds of a cell (0 if no source saw it),
    /// taken in the order of the sources' names.
    pub fn sum(&self, key: &[i32; 3]) -> f32 {
        self.cells.get(key).map_or(0.0, |list| list.iter().map(|e| e.log_odds).sum())
    }

    /// The fused log-odds of a cell (0, unknown, if no source saw it),
    /// clamped to `[min, max]`.
    pub fn fused(&self, key: &[i32; 3], min: f32, max: f32) -> f32 {
        self.sum(key).clamp(min, max)
    }

    /// Every cell some source reported, sorted.
    pub fn cells(&self) -> Vec<[i32; 3]> {
        let mut keys: Vec<[i32; 3]> = self.cells.keys().copied().collect();
        keys.sort_unstable();
        keys
    }

    /// Per source, the highest sequence number merged.
    pub fn last_sequences(&self) -> &BTreeMap<Name, u64> {
        &self.last_seq
    }
}

/// The grow-only set of photos' coverage samples.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CoverageSet {
    photos: BTreeMap<(Name, u32), (Vec<u8>, CoverageSamples)>,
}

impl CoverageSet {
    /// Adds a photo's samples; returns whether the set changed (a new photo,
    /// or a conflicting payload that sorts first).
    pub fn insert(&mut self, samples: CoverageSamples) -> bool {
        let key = (samples.source.clone(), samples.photo);
        let encoded =
            bestshot_proto::encode(&bestshot_proto::Message::Coverage(samples.clone())).unwrap_or_else(|_| Vec::new());
        match self.photos.get(&key) {
            Some((existing, _)) if *existing <= encoded => false,
            _ => {
                self.photos.insert(key, (encoded, samples));
                true
            }
        }
    }

    /// Whether the photo is in the set.
    pub fn contains(&self, source: &Name, photo: u32) -> bool {
        self.photos.contains_key(&(source.clone(), photo))
    }

    /// Every photo, by source then number.
    pub fn iter(&self) -> impl Iterator<Item = &CoverageSamples> {
        self.photos.values().map(|(_, s)| s)
    }

    /// Number of photos.
    pub fn len(&self) -> usize {
        self.photos.len()
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.photos.is_empty()
    }
}

/// Everything one agent has published, kept to serve as a [`Snapshot`]
/// (catch-up: a peer that joined late, or missed messages, asks for it)
/// and to send its photo records again until they are acknowledged.
#[derive(Debug, Clone, PartialEq)]
pub struct Published {
    source: Name,
    /// Each cell's value in the newest delta that listed it, and that
    /// delta's sequence.
    cells: HashMap<[i32; 3], (u64, f32)>,
    map_seq: u64,
    dimension: u8,
    resolution: f64,
    coverage: BTreeMap<u32, CoverageSamples>,
    photos: BTreeMap<u32, PhotoRecord>,
}

impl Published {
    /// Nothing published yet by `source`.
    pub fn new(source: Name) -> Self {
        Published {
            source,
            cells: HashMap::new(),
            map_seq: 0,
            dimension: 2,
            resolution: 1.0,
            coverage: BTreeMap::new(),
            photos: BTreeMap::new(),
        }
    }

    /// Records a message this source publishes (other kinds, and other
    /// sources' messages, are ignored).
    pub fn record(&mut self, m: &Message) {
        match m {
            Message::Map(d) if d.source == self.source && d.seq >= self.map_seq => {
                self.map_seq = d.seq;
                self.dimension = d.dimension;
                self.resolution = d.resolution;
                for c in &d.cells {
                    // The rule of `PeerMaps::apply`, a tie included.
                    let e = self.cells.entry(c.key).or_insert((d.seq, c.log_odds));
                    if d.seq > e.0 || c.log_odds > e.1 {
                        *e = (d.seq, c.log_odds);
                    }
                }
            }
            Message::Coverage(c) if c.source == self.source => {
                self.coverage.insert(c.photo, c.clone());
            }
            Message::Photo(p) if p.source == self.source => {
                self.photos.insert(p.photo, p.clone());
            }
            _ => {}
        }
    }

    /// The newest map delta's sequence (0: none).
    pub fn map_seq(&self) -> u64 {
        self.map_seq
    }

    /// The photo records from number `from` on.
    pub fn records_from(&self, from: u32) -> impl Iterator<Item = &PhotoRecord> {
        self.photos.range(from..).map(|(_, p)| p)
    }

    /// Everything published, as one message (cells sorted, so equal
    /// histories give equal bytes).
    pub fn snapshot(&self) -> Snapshot {
        let mut cells: Vec<Cell> = self.cells.iter().map(|(&key, &(_, log_odds))| Cell { key, log_odds }).collect();
        cells.sort_unstable_by_key(|c| c.key);
        Snapshot {
            source: self.source.clone(),
            map: MapDelta {
                source: self.source.clone(),
                seq: self.map_seq,
                dimension: self.dimension,
                resolution: self.resolution,
                cells,
            },
            coverage: self.coverage.values().cloned().collect(),
            photos: self.photos.values().cloned().collect(),
        }
    }
}

/// How complete one source's publications are at a receiver: every map
/// delta up to [`Self::map_seq`], and which photos' samples and records.
/// It says when something is missing (a gap), so the receiver asks for a
/// snapshot.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Completeness {
    map_seq: u64,
    /// Deltas merged above `map_seq` (after a gap).
    beyond: std::collections::BTreeSet<u64>,
    coverage: std::collections::BTreeSet<u32>,
    records: std::collections::BTreeSet<u32>,
}

impl Completeness {
    /// Every delta up to this sequence is merged.
    pub fn map_seq(&self) -> u64 {
        self.map_seq
    }

    /// Photos 0 to n - 1 have their samples merged: n.
    pub fn photos(&self) -> u32 {
        contiguous(&self.coverage)
    }

    /// Photo records 0 to n - 1 are merged: n.
    pub fn records(&self) -> u32 {
        contiguous(&self.records)
    }

    /// Takes in a message of this source; returns whether it shows that
    /// something is missing.
    pub fn absorb(&mut self, m: &Message) -> bool {
        match m {
            Message::Map(d) => {
                if d.seq == self.map_seq + 1 {
                    self.map_seq = d.seq;
                    self.advance();
                } else if d.seq > self.map_seq {
                    self.beyond.insert(d.seq);
                }
                self.map_seq < d.seq
            }
            Message::Coverage(c) => {
                self.coverage.insert(c.photo);
                self.photos() <= c.photo
            }
            Message::Photo(p) => {
                self.records.insert(p.photo);
                self.records() <= p.photo
            }
            Message::State(s) => {
                let map_behind = s.map_seq > self.map_seq && !self.beyond.contains(&s.map_seq);
                map_behind || s.photos > self.photos() || s.photos > self.records()
            }
            Message::Snapshot(s) => {
                if s.map.seq > self.map_seq {
                    self.map_seq = s.map.seq;
                    self.beyond.retain(|&q| q > s.map.seq);
                    self.advance();
                }
                self.coverage.extend(s.coverage.iter().map(|c| c.photo));
                self.records.extend(s.photos.iter().map(|p| p.photo));
                false
            }
            Message::Assignment(_) | Message::Ack(_) | Message::Tick(_) | Message::Decided(_) => false,
        }
    }

    fn advance(&mut self) {
        while self.beyond.remove(&(self.map_seq + 1)) {
            self.map_seq += 1;
        }
    }
}

/// The length of the run 0, 1, 2, ... at the start of `set`.
fn contiguous(set: &std::collections::BTreeSet<u32>) -> u32 {
    set.iter().enumerate().take_while(|&(i, &p)| i as u32 == p).count() as u32
}
