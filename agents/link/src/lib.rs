//! `bestshot-link`: what every bestshot process shares to reach the others.
//!
//! - [`fleet`]: a process's Zenoh session in the fleet (publications,
//!   validated subscriptions, liveliness), used by agents, the coordinator
//!   and the simulated world alike;
//! - [`shm`]: the iceoryx2 transport of sensor frames within one host (the
//!   layouts themselves are vocabulary, in `bestshot_proto::sensor`);
//! - [`fusion`]: the merges of peers' map deltas and coverage (idempotent,
//!   order-independent);
//! - [`catchup`]: what a link keeps to survive its network: gaps, stale
//!   copies, snapshots, photo records sent again until acknowledged;
//! - [`config`]: the configuration files of the agent and coordinator
//!   processes;
//! - [`wire`]: conversions between the core's vectors and the wire's
//!   coordinate lists.
//!
//! It knows nothing of ground truth (no dependency on `bestshot-sim`) and
//! defines nothing that travels (invariant 3): every message, key, layout
//! and name comes from `bestshot-proto`.

pub mod catchup;
pub mod config;
pub mod fleet;
pub mod fusion;
pub mod shm;
pub mod wire;
