//! Fault injection (`bestshot sim --fault ACTION:ID@WHEN`, `WHEN` a
//! simulated time or a photo count) and the signals that stop the fleet's
//! processes.

use super::*;

/// What a [`Fault`] does to a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultAction {
    /// SIGKILL: the process dies; its Zenoh link drops at once.
    Kill,
    /// SIGSTOP: the process hangs; only its lease expiry tells the fleet.
    Stop,
    /// SIGKILL, then start the process again: the coordinator, or (with
    /// `--free-running`, where the vehicle lives on) an agent, which
    /// resumes from its state file.
    Restart,
    /// The robot's vehicle stops moving (a stuck wheel); its agent lives on
    /// and only the coordinator's stall detection notices (agents only).
    Freeze,
}

/// When a [`Fault`] strikes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FaultAt {
    /// At this simulated time, in seconds (`@40`).
    Seconds(f64),
    /// As soon as the judge has this many photos from the target robot, or
    /// from the whole fleet when the target is the coordinator
    /// (`@photos=2`): a point in the mission that does not move with how
    /// fast the machine computes.
    Photos(usize),
}

/// A fault injected into the simulation: `ACTION:ID@WHEN`, e.g.
/// `kill:r1@20`, `stop:r0@15`, `freeze:r2@10`, `restart:coordinator@30`
/// (simulated time), `restart:r0@photos=1` (once r0's first photo is in).
#[derive(Debug, Clone, PartialEq)]
pub struct Fault {
    /// What to do.
    pub action: FaultAction,
    /// `coordinator` or an agent id (`r0`, `r1`, ...).
    pub target: String,
    /// When.
    pub at: FaultAt,
}

impl Fault {
    /// Whether the fault is due at simulated time `t`, given the photos
    /// judged so far of each of `robots`.
    fn due<const D: usize>(&self, t: f64, robots: &[SimRobot<D>]) -> bool {
        match self.at {
            FaultAt::Seconds(at_s) => at_s <= t,
            FaultAt::Photos(n) if self.target == "coordinator" => robots.iter().map(|r| r.photos).sum::<usize>() >= n,
            FaultAt::Photos(n) => robots.iter().any(|r| r.id.as_str() == self.target && r.photos >= n),
        }
    }
}

impl std::str::FromStr for Fault {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let form = "expected ACTION:ID@SECONDS or ACTION:ID@photos=N, e.g. kill:r1@20 or restart:r0@photos=1 \
                    (actions: kill, stop, freeze, restart)";
        let (action, rest) = s.split_once(':').ok_or_else(|| format!("{s:?}: {form}"))?;
        let (target, at) = rest.split_once('@').ok_or_else(|| format!("{s:?}: {form}"))?;
        let action = match action {
            "kill" => FaultAction::Kill,
            "stop" => FaultAction::Stop,
            "restart" => FaultAction::Restart,
            "freeze" => FaultAction::Freeze,
            other => return Err(format!("{s:?}: unknown action {other:?}; {form}")),
        };
        let at = match at.strip_prefix("photos=") {
            Some(n) => match n.parse::<usize>() {
                Ok(n) if n >= 1 => FaultAt::Photos(n),
                _ => return Err(format!("{s:?}: photos={n:?} is not a whole number of photos of at least 1")),
            },
            None => {
                let at_s: f64 = at.parse().map_err(|_| format!("{s:?}: {at:?} is not a number of seconds; {form}"))?;
                if !at_s.is_finite() || at_s < 0.0 {
                    return Err(format!("{s:?}: the time must be a non-negative number of seconds"));
                }
                FaultAt::Seconds(at_s)
            }
        };
        Name::new("fault target", target).map_err(|e| format!("{s:?}: {e}"))?;
        if action == FaultAction::Freeze && target == "coordinator" {
            return Err(format!("{s:?}: only a robot can be frozen"));
        }
        Ok(Fault { action, target: target.to_string(), at })
    }
}

/// Sends `signal` to a child process.
#[allow(unsafe_code)]
pub(super) fn signal(child: &Child, signal: libc::c_int) {
    let Ok(pid) = libc::pid_t::try_from(child.id()) else { return };
    // SAFETY: kill(2) on a pid we spawned and have not yet reaped.
    unsafe {
        libc::kill(pid, signal);
    }
}

/// Asks a child to shut down (SIGTERM, and SIGCONT in case it is
/// stopped), then kills it if it has not exited within `grace`.
pub(super) async fn shut_down(child: &mut Child, name: &str, grace: Duration) {
    if matches!(child.try_wait(), Ok(Some(_))) {
        return;
    }
    signal(child, libc::SIGTERM);
    signal(child, libc::SIGCONT);
    let until = Instant::now() + grace;
    while Instant::now() < until {
        if matches!(child.try_wait(), Ok(Some(_))) {
            return;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    warn!("{name} did not exit within {grace:?} of SIGTERM: killed");
    let _ = child.kill();
    let _ = child.wait();
}

impl Control<'_> {
    /// Injects the faults due at simulated time `t` (or by the photos
    /// judged so far).
    pub(super) async fn inject<const D: usize>(&mut self, t: f64, robots: &mut [SimRobot<D>]) -> anyhow::Result<()> {
        let (due, later): (Vec<Fault>, Vec<Fault>) =
            std::mem::take(&mut self.faults).into_iter().partition(|f| f.due(t, robots));
        self.faults = later;
        for f in due {
            warn!("t = {t:.1} s: fault {:?} on {}", f.action, f.target);
            if f.target == "coordinator" {
                match f.action {
                    FaultAction::Kill => {
                        let _ = self.coordinator.kill();
                        let _ = self.coordinator.wait();
                    }
                    FaultAction::Stop => signal(&self.coordinator, libc::SIGSTOP),
                    FaultAction::Restart => {
                        let _ = self.coordinator.kill();
                        let _ = self.coordinator.wait();
                        self.coordinator = self.launcher.spawn_coordinator()?;
                    }
                    FaultAction::Freeze => unreachable!("only robots freeze (checked when parsed)"),
                }
                continue;
            }
            let Some(r) = robots.iter_mut().find(|r| r.id.as_str() == f.target) else { continue };
            match f.action {
                FaultAction::Kill => {
                    if let Some(c) = r.child.as_mut() {
                        let _ = c.kill();
                        let _ = c.wait();
                    }
                }
                FaultAction::Stop => {
                    if let Some(c) = &r.child {
                        signal(c, libc::SIGSTOP);
                    }
                }
                FaultAction::Freeze => r.frozen = true,
                FaultAction::Restart => {
                    // Free-running only (checked at the start): the vehicle
                    // lives on, a new agent process takes it over.
                    if let Some(c) = r.child.as_mut() {
                        let _ = c.kill();
                        let _ = c.wait();
                    }
                    r.child = Some(self.launcher.spawn_agent(&r.id, r.agent_seed)?);
                }
            }
        }
        Ok(())
    }
}

/// The coordinator's process and the faults still to inject.
pub(super) struct Control<'a> {
    pub(super) launcher: Launcher<'a>,
    pub(super) coordinator: Child,
    pub(super) seed: u64,
    pub(super) faults: Vec<Fault>,
    /// Lockstep: how long the world waits for an agent's answer before it
    /// sends the agent's frame again.
    pub(super) resend_after: Duration,
}
