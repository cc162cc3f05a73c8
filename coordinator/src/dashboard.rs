//! What the dashboards read (`status/**` queryables): the fleet's state,
//! rebuilt from what the agents publish, so a restarted coordinator answers
//! again as soon as they publish.

use std::collections::BTreeMap;

use bestshot_link::fleet::FleetEvent;
use bestshot_link::fusion::PeerMaps;
use bestshot_proto::dashboard::{self, AgentStatus, CoverageReply, FleetStatus, MapSummary, PhotoList, TargetReply};
use bestshot_proto::keys::{Name, StatusTopic};
use bestshot_proto::{LinkStats, Message, PhotoRecord, PROTOCOL_VERSION};

/// What the dashboards read: rebuilt from what the agents publish.
#[derive(Debug)]
pub struct Dashboard {
    fleet: String,
    target_points: usize,
    dimension: u8,
    resolution: f64,
    agents: BTreeMap<Name, AgentStatus>,
    /// Target points some photo's ray hit (a sample on the point's site).
    hit: Vec<bool>,
    photos: BTreeMap<(Name, u32), PhotoRecord>,
    maps: PeerMaps,
    /// What the coordinator's link counted.
    pub link: LinkStats,
    /// Copies of the newest states and assignments its link ignored.
    pub copies: u64,
    /// The `status/target` reply (encoded once: the mission does not change).
    target: Vec<u8>,
}

/// Whether every live agent holds, of every other live one, the map
/// deltas and photos that one says it published.
pub fn converged(agents: &BTreeMap<Name, AgentStatus>) -> bool {
    let live: Vec<&AgentStatus> = agents.values().filter(|a| a.alive).collect();
    live.iter().all(|a| {
        live.iter().filter(|b| b.id != a.id && (b.map_seq > 0 || b.photos > 0)).all(|b| {
            a.heard.iter().any(|h| h.source.as_str() == b.id && h.map_seq >= b.map_seq && h.photos >= b.photos)
        })
    })
}

impl Dashboard {
    /// An empty board for a target of `target_points` points.
    pub fn new(fleet: &Name, target_points: usize, dimension: u8, resolution: f64) -> Self {
        Dashboard {
            fleet: fleet.to_string(),
            target_points,
            dimension,
            resolution,
            agents: BTreeMap::new(),
            hit: vec![false; target_points],
            photos: BTreeMap::new(),
            maps: PeerMaps::default(),
            link: LinkStats::default(),
            copies: 0,
            target: Vec::new(),
        }
    }

    /// Sets what `status/target` answers.
    pub fn set_target(&mut self, target: &TargetReply) {
        self.target = dashboard::to_json(target);
    }

    /// Takes in one fleet event.
    pub fn absorb(&mut self, event: &FleetEvent) {
        match event {
            FleetEvent::Message(Message::State(s)) => {
                let alive = self.agents.get(&s.agent).is_none_or(|a| a.alive);
                self.agents.insert(
                    s.agent.clone(),
                    AgentStatus {
                        id: s.agent.to_string(),
                        alive,
                        mode: s.mode,
                        position: s.position.clone(),
                        region: s.region,
                        photos: s.photos,
                        path_length_m: s.path_length_m,
                        assignment_epoch: s.assignment_epoch,
                        map_seq: s.map_seq,
                        heard: s.heard.clone(),
                        link: s.link,
                    },
                );
            }
            FleetEvent::Message(Message::Coverage(c)) => {
                for site in c.samples.iter().filter(|s| s.value > 0.5).filter_map(|s| s.site) {
                    if let Some(h) = self.hit.get_mut(site as usize) {
                        *h = true;
                    }
                }
            }
            FleetEvent::Message(Message::Photo(p)) => {
                self.photos.insert((p.source.clone(), p.photo), p.clone());
            }
            FleetEvent::Message(Message::Snapshot(s)) => {
                // What it missed of one agent: the same merges.
                self.maps.apply(&s.map);
                for c in &s.coverage {
                    self.absorb(&FleetEvent::Message(Message::Coverage(c.clone())));
                }
                for p in &s.photos {
                    self.photos.insert((p.source.clone(), p.photo), p.clone());
                }
            }
            FleetEvent::Message(Message::Map(d)) => {
                self.maps.apply(d);
            }
            FleetEvent::Alive(who) | FleetEvent::Lost(who) => {
                if let Some(a) = self.agents.get_mut(who) {
                    a.alive = matches!(event, FleetEvent::Alive(_));
                }
            }
            FleetEvent::Message(_) | FleetEvent::Robot(_) => {}
        }
    }

    /// How many of `agent`'s photo records, from photo 0 on without a gap,
    /// are on record.
    pub fn records(&self, agent: &Name) -> u32 {
        self.photos
            .range((agent.clone(), 0)..)
            .take_while(|((a, _), _)| a == agent)
            .enumerate()
            .take_while(|(i, ((_, p), _))| *i as u32 == *p)
            .count() as u32
    }

    /// The JSON reply to a query for `what`.
    pub fn reply(&self, what: StatusTopic) -> Vec<u8> {
        match what {
            StatusTopic::Fleet => {
                let covered = self.hit.iter().filter(|h| **h).count();
                dashboard::to_json(&FleetStatus {
                    protocol_version: PROTOCOL_VERSION,
                    fleet: self.fleet.clone(),
                    target_points: self.target_points,
                    covered_points: covered,
                    coverage: covered as f64 / self.target_points.max(1) as f64,
                    photos: self.photos.len(),
                    agents: self.agents.values().cloned().collect(),
                    converged: converged(&self.agents),
                    link: self.link,
                    copies: self.copies,
                })
            }
            StatusTopic::Coverage => dashboard::to_json(&CoverageReply {
                protocol_version: PROTOCOL_VERSION,
                coverage: self.hit.iter().map(|&h| if h { 1.0 } else { 0.0 }).collect(),
            }),
            StatusTopic::Map => {
                let cells = self.maps.cells();
                dashboard::to_json(&MapSummary {
                    protocol_version: PROTOCOL_VERSION,
                    dimension: self.dimension,
                    resolution: self.resolution,
                    known_cells: cells.len(),
                    occupied_cells: cells.iter().filter(|k| self.maps.sum(k) > 0.0).count(),
                    sources: self.maps.last_sequences().iter().map(|(n, s)| (n.to_string(), *s)).collect(),
                })
            }
            StatusTopic::Photos => dashboard::to_json(&PhotoList {
                protocol_version: PROTOCOL_VERSION,
                photos: self.photos.values().cloned().collect(),
            }),
            StatusTopic::Target => self.target.clone(),
        }
    }
}
