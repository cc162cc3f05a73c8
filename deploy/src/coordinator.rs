//! `bestshot coordinator --config FILE`: splits the target into regions and
//! assigns them to the agents (`bestshot-coordinator` holds the method).
//!
//! A loop over fleet events: an agent's state brings its position and the
//! regions it finished (a grow-only set, so a restarted coordinator learns
//! what is done from the agents); an agent without a region gets the open
//! region it reaches soonest per unit of gain; a lost agent's region is
//! open again. No region is held by two agents at once. Assignments carry
//! an increasing epoch; agents apply only newer ones.

use std::collections::{BTreeMap, BTreeSet};

use bestshot_agent::fleet::{FleetEvent, FleetLink, Role};
use bestshot_coordinator::{assign, split, Region};
use bestshot_core::math::Vector;
use bestshot_proto::keys::Name;
use bestshot_proto::{Assignment, Message};
use bestshot_sim::{AnyWorld, World};
use tracing::info;

use crate::agent::AgentConfig;

/// Runs the coordinator until `shutdown` resolves. Its configuration file
/// has the agent's schema, with `id = "coordinator"`.
pub async fn run(config: AgentConfig, shutdown: impl std::future::Future<Output = ()>) -> anyhow::Result<()> {
    match AnyWorld::load(&config.scenario)? {
        AnyWorld::D2(w) => serve(config, w, shutdown).await,
        AnyWorld::D3(w) => serve(config, w, shutdown).await,
    }
}

#[derive(Debug, Default)]
struct Known<const D: usize> {
    position: Option<Vector<D>>,
    holds: Option<u32>,
    told_none: bool,
}

async fn serve<const D: usize>(
    config: AgentConfig,
    world: World<D>,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let fleet = Name::new("fleet", &config.fleet)?;
    let id = Name::new("id", &config.id)?;
    let standoff = 0.4 * world.scenario.camera.range;
    let regions: Vec<Region<D>> = split(&world.target, 1, standoff);
    drop(world);
    info!("{} regions: {:?}", regions.len(), regions.iter().map(|r| r.points.len()).collect::<Vec<_>>());
    let (mut link, mut events) = FleetLink::open(&config.zenoh, fleet.clone(), id, Role::Coordinator).await?;
    link.announce().await?;
    let mut agents: BTreeMap<Name, Known<D>> = BTreeMap::new();
    let mut done: BTreeSet<u32> = BTreeSet::new();
    let mut epoch = 0u64;
    tokio::pin!(shutdown);
    loop {
        let event = tokio::select! {
            _ = &mut shutdown => break,
            e = events.recv() => match e { Some(e) => e, None => break },
        };
        let who = match event {
            FleetEvent::Message(Message::State(s)) => {
                done.extend(s.finished.iter().copied());
                let k = agents.entry(s.agent.clone()).or_default();
                k.position = Some(Vector::<D>::from_fn(|a, _| s.position.get(a).copied().unwrap_or(0.0)));
                if k.holds.is_some_and(|h| done.contains(&h)) {
                    k.holds = None;
                }
                s.agent
            }
            FleetEvent::Lost(who) => {
                if let Some(k) = agents.get_mut(&who) {
                    if let Some(r) = k.holds.take() {
                        info!("{who} lost: region {r} is open again");
                    }
                    k.position = None;
                }
                continue;
            }
            _ => continue,
        };
        let Some(k) = agents.get(&who) else { continue };
        let (Some(position), None) = (k.position, k.holds) else { continue };
        let held: BTreeSet<u32> = agents.values().filter_map(|a| a.holds).collect();
        let open: Vec<&Region<D>> = regions.iter().filter(|r| !done.contains(&r.id) && !held.contains(&r.id)).collect();
        let choice = assign(&[(0, position)], &open).first().map(|&(_, r)| r);
        let k = agents.get_mut(&who).expect("just seen");
        if choice.is_none() && k.told_none {
            continue;
        }
        epoch += 1;
        let region = choice.map(|r| {
            let region = &regions[r as usize];
            bestshot_proto::Region {
                id: region.id,
                target_indices: region.points.clone(),
                centroid: region.centroid.iter().copied().collect(),
            }
        });
        match choice {
            Some(r) => info!("epoch {epoch}: region {r} to {who}"),
            None => info!("epoch {epoch}: no open region for {who}"),
        }
        k.holds = choice;
        k.told_none = choice.is_none();
        link.publish(&Message::Assignment(Assignment { agent: who, epoch, region })).await?;
    }
    link.close().await?;
    Ok(())
}
