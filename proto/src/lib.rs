//! `bestshot-proto`: the only crate that defines what crosses the network
//! (architecture invariant 3).
//!
//! It will hold every wire message (agent state, occupancy deltas, coverage
//! samples, photo records, assignments, dashboard replies), the key
//! expressions of `proto::keys`, and the one versioned `encode`/`decode`
//! pair. It depends on no other bestshot crate. The fleet issue builds it;
//! today it only fixes the protocol version number the codec will carry.

/// The wire protocol version every encoded message will carry.
pub const PROTOCOL_VERSION: u16 = 1;
