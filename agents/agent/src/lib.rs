//! `bestshot-agent`: the robot runtime around `bestshot-core`.
//!
//! It will own one robot's mission loop (sense, map, optimize, plan, move,
//! capture), its Zenoh session and its iceoryx2 sensor subscription, keeping
//! heavy compute off the async executor. It knows the world only through
//! sensor frames and peers' messages (invariant 2). Built by the
//! single-robot and fleet issues; nothing here yet.
