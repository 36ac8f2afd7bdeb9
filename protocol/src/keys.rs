//! The key space. Every key lives under `nodswarm/<run>/`; these functions are the only
//! place that spells a key (the access-control patterns of `secure init` included), so that
//! the key table of `docs/running.md` and the code cannot drift apart.

use std::fmt;

/// A validated run name: the namespace segment of every key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunName(String);

/// Why a run name was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("run name {name:?} is invalid: {reason}")]
pub struct RunNameError {
    pub name: String,
    pub reason: &'static str,
}

impl RunName {
    /// A run name must be one non-empty key segment of `[A-Za-z0-9_-]`, at most 64 bytes,
    /// so that it can never widen a key expression (`*`, `$`, `/`) or collide with another run.
    pub fn new(name: &str) -> Result<Self, RunNameError> {
        let err = |reason| RunNameError {
            name: name.to_owned(),
            reason,
        };
        if name.is_empty() {
            return Err(err("it is empty"));
        }
        if name.len() > 64 {
            return Err(err("it is longer than 64 bytes"));
        }
        if !name
            .bytes()
            .all(|c| c.is_ascii_alphanumeric() || c == b'-' || c == b'_')
        {
            return Err(err("only ASCII letters, digits, '-' and '_' are allowed"));
        }
        Ok(Self(name.to_owned()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for RunName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Robots per group in per-agent keys: robot `id` is named `<id / 100>/<id>`
/// (`agent/17/1742/cmd`), so that no node of the key tree has more than about a hundred
/// children. Zenoh's router walks every child of a node to match a key against it (when
/// it routes a key for the first time, and again after any declaration anywhere), so flat
/// keys made every agent's first message and every join cost O(N), and a swarm of
/// thousands stalled the router past the agents' leases.
pub const GROUP: u32 = 100;

/// Builds every key of one run.
#[derive(Debug, Clone)]
pub struct Keys {
    root: String,
}

impl Keys {
    pub fn new(run: &RunName) -> Self {
        Self {
            root: format!("nodswarm/{run}"),
        }
    }

    /// The same keys as patterns under any run name (`nodswarm/*/agent/3/cmd`), for
    /// access-control rules that hold for every run. Never for publishing or subscribing.
    pub fn any_run() -> Self {
        Self {
            root: "nodswarm/*".to_owned(),
        }
    }

    /// World to agent `id`: the observation of one tick (bincode).
    pub fn observation(&self, id: u32) -> String {
        format!("{}/agent/{}/obs", self.root, robot(id))
    }
    /// Agent `id` to world: its velocity command for one tick (bincode).
    pub fn command(&self, id: u32) -> String {
        format!("{}/agent/{}/cmd", self.root, robot(id))
    }
    /// Every agent's command key, for the world's one subscriber.
    pub fn commands_all(&self) -> String {
        format!("{}/agent/*/*/cmd", self.root)
    }
    /// Agent `id` to monitor: its internal state (bincode).
    pub fn telemetry(&self, id: u32) -> String {
        format!("{}/agent/{}/telemetry", self.root, robot(id))
    }
    pub fn telemetry_all(&self) -> String {
        format!("{}/agent/*/*/telemetry", self.root)
    }
    /// Queryable of the world through which agent `id` joins.
    pub fn join(&self, id: u32) -> String {
        format!("{}/world/join/{}", self.root, robot(id))
    }
    pub fn join_all(&self) -> String {
        format!("{}/world/join/*/*", self.root)
    }
    /// The world's authoritative snapshot, once per tick (bincode).
    pub fn world_state(&self) -> String {
        format!("{}/world/state", self.root)
    }
    /// Queryable: the world's recent states, ticks `?from=<tick>&to=<tick>` (exclusive),
    /// in chunks (bincode `StateChunk`): what a stalled or restarted monitor missed.
    pub fn world_state_ring(&self) -> String {
        format!("{}/world/states", self.root)
    }
    /// The world's events: joins, deaths, pickups, trash added, start, finish (bincode).
    pub fn world_events(&self) -> String {
        format!("{}/world/events", self.root)
    }
    /// Queryable: the world's event log from `?from=<seq>` on, in chunks (bincode).
    pub fn world_event_log(&self) -> String {
        format!("{}/world/events/log", self.root)
    }
    /// Queryable: an injector reports a fault; the world logs it as an event (bincode).
    pub fn world_fault(&self) -> String {
        format!("{}/world/fault", self.root)
    }
    /// The monitor's aggregated statistics (JSON, for any Zenoh client).
    pub fn monitor_stats(&self) -> String {
        format!("{}/monitor/stats", self.root)
    }
    pub fn alive_world(&self) -> String {
        format!("{}/alive/world", self.root)
    }
    pub fn alive_monitor(&self) -> String {
        format!("{}/alive/monitor", self.root)
    }
    /// The liveliness token of one agent process: robot `id`, and the process's public
    /// `instance` (random per process), so that the world can tell a robot's current
    /// agent from another process claiming the same robot.
    pub fn alive_agent(&self, id: u32, instance: u64) -> String {
        format!("{}/alive/agent/{}/{instance:016x}", self.root, robot(id))
    }
    /// The liveliness tokens of every process of robot `id`, for access-control rules.
    pub fn alive_agent_any(&self, id: u32) -> String {
        format!("{}/alive/agent/{}/*", self.root, robot(id))
    }
    pub fn alive_agents_all(&self) -> String {
        format!("{}/alive/agent/*/*/*", self.root)
    }
    /// Every key of the run, at any depth.
    pub fn everything(&self) -> String {
        format!("{}/**", self.root)
    }

    /// The agent id in a per-agent key (`.../agent/<group>/<id>/...`,
    /// `.../alive/agent/<group>/<id>/...`, `.../world/join/<group>/<id>`), or `None` for a
    /// key that is not one of this run's (a group that is not the id's included).
    pub fn agent_id_of(&self, key: &str) -> Option<u32> {
        let rest = key.strip_prefix(&self.root)?.strip_prefix('/')?;
        let mut parts = rest.split('/');
        match (parts.next()?, parts.next()?) {
            ("agent", group) => parse_robot(group, parts.next()?),
            ("alive", "agent") | ("world", "join") => parse_robot(parts.next()?, parts.next()?),
            _ => None,
        }
    }

    /// The robot id and process instance of an agent's liveliness token key, or `None`
    /// for any other key.
    pub fn agent_token_of(&self, key: &str) -> Option<(u32, u64)> {
        let rest = key
            .strip_prefix(&self.root)?
            .strip_prefix("/alive/agent/")?;
        let mut parts = rest.split('/');
        let id = parse_robot(parts.next()?, parts.next()?)?;
        let instance = parts.next()?;
        if instance.len() != 16 || parts.next().is_some() {
            return None;
        }
        Some((id, u64::from_str_radix(instance, 16).ok()?))
    }
}

/// Robot `id` in a key: its group, then itself.
fn robot(id: u32) -> String {
    format!("{}/{id}", id / GROUP)
}

/// The robot named by `group/id` in a key, if the group is the id's.
fn parse_robot(group: &str, id: &str) -> Option<u32> {
    let id: u32 = id.parse().ok()?;
    (group.parse::<u32>().ok()? == id / GROUP).then_some(id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_names_that_could_widen_a_key_are_refused() {
        for bad in ["", "a/b", "*", "**", "a$b", "é", &"x".repeat(65)] {
            assert!(RunName::new(bad).is_err(), "{bad:?} accepted");
        }
        assert!(RunName::new("fig5_seed-3").is_ok());
    }

    #[test]
    fn agent_ids_are_recovered_from_every_per_agent_key() {
        let keys = Keys::new(&RunName::new("r1").expect("valid"));
        assert_eq!(keys.agent_id_of(&keys.command(17)), Some(17));
        assert_eq!(keys.agent_id_of(&keys.telemetry(3)), Some(3));
        assert_eq!(keys.agent_id_of(&keys.alive_agent(999, 5)), Some(999));
        assert_eq!(keys.agent_id_of(&keys.join(5)), Some(5));
        assert_eq!(keys.command(1742), "nodswarm/r1/agent/17/1742/cmd");
        assert_eq!(keys.agent_id_of(&keys.command(1742)), Some(1742));
        assert_eq!(keys.agent_id_of("nodswarm/r1/agent/0/x/cmd"), None);
        assert_eq!(keys.agent_id_of("nodswarm/r2/agent/0/1/cmd"), None);
        // A group that is not the id's names no robot: keys are one name per robot.
        assert_eq!(keys.agent_id_of("nodswarm/r1/agent/3/1742/cmd"), None);
        assert_eq!(keys.agent_id_of("nodswarm/r1/agent/1/cmd"), None);
        assert_eq!(keys.agent_id_of(&keys.world_state()), None);
    }

    #[test]
    fn a_liveliness_key_names_its_robot_and_process() {
        let keys = Keys::new(&RunName::new("r1").expect("valid"));
        let key = keys.alive_agent(42, 0xdead_beef_0000_0001);
        assert_eq!(keys.agent_token_of(&key), Some((42, 0xdead_beef_0000_0001)));
        assert_eq!(
            keys.agent_token_of(&keys.alive_agent(0, u64::MAX)),
            Some((0, u64::MAX))
        );
        for bad in [
            "nodswarm/r1/alive/agent/0/42",
            "nodswarm/r1/alive/agent/0/42/xyz",
            "nodswarm/r1/alive/agent/0/42/00000000000000001",
            "nodswarm/r1/alive/agent/0/x/0000000000000001",
            "nodswarm/r1/alive/agent/42/0000000000000001",
            "nodswarm/r1/alive/agent/1/42/0000000000000001",
            "nodswarm/r1/alive/agent/0/42/0000000000000001/x",
            "nodswarm/r2/alive/agent/0/1/0000000000000001",
            "nodswarm/r1/alive/monitor",
        ] {
            assert_eq!(keys.agent_token_of(bad), None, "{bad}");
        }
    }

    #[test]
    fn access_control_patterns_are_the_same_keys_under_any_run_name() {
        let any = Keys::any_run();
        assert_eq!(any.command(3), "nodswarm/*/agent/0/3/cmd");
        assert_eq!(any.commands_all(), "nodswarm/*/agent/*/*/cmd");
        assert_eq!(any.join(205), "nodswarm/*/world/join/2/205");
        assert_eq!(any.alive_monitor(), "nodswarm/*/alive/monitor");
        assert_eq!(any.alive_agent_any(4), "nodswarm/*/alive/agent/0/4/*");
        assert_eq!(any.everything(), "nodswarm/*/**");
        let one = Keys::new(&RunName::new("r1").expect("valid"));
        assert_eq!(
            one.observation(2).replacen("/r1/", "/*/", 1),
            any.observation(2)
        );
    }
}
