//! `bestshot-agent`: the robot runtime around `bestshot-core`.
//!
//! Today it holds one robot's mission loop ([`mission::Agent`]), the
//! paper's planners behind a common trait ([`planners`]), and the fusion of
//! peers' map deltas and coverage ([`fusion`]). It knows the world
//! only through its pose and sensor frames (invariant 2). The fleet issue
//! adds its Zenoh session; the sensor issue its iceoryx2 subscription.

pub mod fleet;
pub mod fusion;
pub mod mission;
pub mod planners;
