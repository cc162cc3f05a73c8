//! `bestshot-agent`: the robot runtime around `bestshot-core`.
//!
//! One robot's mission loop ([`mission::Agent`]), the paper's planners
//! behind a common trait ([`planners`]), its link to the fleet over Zenoh
//! ([`fleet`]), the fusion of peers' map deltas and coverage ([`fusion`]),
//! and its depth frames over iceoryx2 shared memory ([`shm`]). It knows the
//! world only through its pose and sensor frames (invariant 2).

pub mod fleet;
pub mod fusion;
pub mod mission;
pub mod planners;
pub mod shm;
