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

use std::collections::{BTreeMap, HashMap};

use bestshot_proto::keys::Name;
use bestshot_proto::{CoverageSamples, MapDelta};

/// Per-source occupancy evidence and its fusion.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PeerMaps {
    sources: BTreeMap<Name, HashMap<[i32; 3], (u64, f32)>>,
    last_seq: BTreeMap<Name, u64>,
}

impl PeerMaps {
    /// Merges a delta; returns the cells whose fused value may have changed.
    pub fn apply(&mut self, delta: &MapDelta) -> Vec<[i32; 3]> {
        let cells = self.sources.entry(delta.source.clone()).or_default();
        let mut changed = Vec::new();
        for c in &delta.cells {
            let newer = match cells.get(&c.key) {
                None => true,
                Some(&(seq, value)) => delta.seq > seq || (delta.seq == seq && c.log_odds > value),
            };
            if newer {
                cells.insert(c.key, (delta.seq, c.log_odds));
                changed.push(c.key);
            }
        }
        let last = self.last_seq.entry(delta.source.clone()).or_insert(0);
        *last = (*last).max(delta.seq);
        changed
    }

    /// The sum of the sources' log-odds of a cell (0 if no source saw it).
    pub fn sum(&self, key: &[i32; 3]) -> f32 {
        self.sources.values().filter_map(|cells| cells.get(key)).map(|&(_, v)| v).sum()
    }

    /// The fused log-odds of a cell (0, unknown, if no source saw it),
    /// clamped to `[min, max]`.
    pub fn fused(&self, key: &[i32; 3], min: f32, max: f32) -> f32 {
        self.sum(key).clamp(min, max)
    }

    /// Every cell some source reported, sorted.
    pub fn cells(&self) -> Vec<[i32; 3]> {
        let mut keys: Vec<[i32; 3]> = self.sources.values().flat_map(|c| c.keys().copied()).collect();
        keys.sort_unstable();
        keys.dedup();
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
