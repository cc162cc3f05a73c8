//! `bestshot flood`: a fault injector for a fleet's own tests. With a
//! robot's identity (its agent configuration: fleet, id, Zenoh and TLS), it
//! publishes every message that robot's agent publishes `times` times in
//! all: valid messages, at that many times the agent's rate, from a node
//! the routers' access control admits. The rest of the fleet must keep its
//! liveliness and bounded memory, and count what it drops (bounded queues;
//! repeated states are stale, repeated deltas and photos merge to
//! nothing).

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use bestshot_link::config::AgentConfig;
use bestshot_link::fleet::{FleetEvent, FleetLink, Role};
use bestshot_proto::keys::{self, AgentTopic};
use bestshot_proto::Message;
use tracing::info;

/// Runs the flood until `shutdown` resolves; returns the messages sent.
pub async fn run(
    config: &AgentConfig,
    times: u32,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<u64> {
    anyhow::ensure!((2..=1000).contains(&times), "--times: {times} is not in [2, 1000]");
    let (link, mut events) =
        FleetLink::open(&config.zenoh, config.fleet.clone(), config.id.clone(), Role::Robot).await?;
    // Hear the agent's own publications (an observer of its keys only).
    for t in AgentTopic::ALL {
        link.subscribe(keys::agent(&config.fleet, &config.id, t)).await?;
    }
    let sent = Arc::new(AtomicU64::new(0));
    // This session hears its own copies too: each message is flooded once
    // (the newest 4096 remembered), so the rate is `times` the agent's.
    let mut seen: std::collections::VecDeque<u64> = std::collections::VecDeque::new();
    info!("flooding {}'s messages {times} times over", config.id);
    tokio::pin!(shutdown);
    loop {
        let m = tokio::select! {
            _ = &mut shutdown => break,
            e = events.recv() => match e {
                Some(FleetEvent::Message(m)) => m,
                Some(_) => continue,
                None => break,
            },
        };
        let topic = match &m {
            Message::State(_) => AgentTopic::State,
            Message::Map(_) => AgentTopic::Map,
            Message::Coverage(_) => AgentTopic::Coverage,
            Message::Photo(_) => AgentTopic::Photo,
            _ => continue,
        };
        let bytes = bestshot_proto::encode(&m)?;
        let hash = {
            use std::hash::{Hash, Hasher};
            let mut h = std::collections::hash_map::DefaultHasher::new();
            bytes.hash(&mut h);
            h.finish()
        };
        if seen.contains(&hash) {
            continue;
        }
        seen.push_back(hash);
        if seen.len() > 4096 {
            seen.pop_front();
        }
        let key = keys::agent(&config.fleet, &config.id, topic);
        for _ in 1..times {
            link.publish_raw(&key, bytes.clone()).await?;
            sent.fetch_add(1, Ordering::Relaxed);
        }
    }
    let n = sent.load(Ordering::Relaxed);
    info!("flood of {}: {n} messages sent", config.id);
    link.close().await?;
    Ok(n)
}
