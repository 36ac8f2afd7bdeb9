//! One set of Zenoh flags for every role, turned into a `zenoh::Config`. The world embeds
//! the router; everyone else is a client of it (peers would form a full mesh).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use nodswarm_protocol::keys::{Keys, RunName};

/// Where the world listens and everyone else connects when no endpoint is given.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

#[derive(Args, Debug, Clone, Default)]
pub struct ZenohArgs {
    /// Zenoh endpoint to connect to (repeatable), e.g. tcp/10.0.0.5:7447.
    /// Default for agents and the monitor: tcp/127.0.0.1:7447.
    #[arg(long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable). Default for the world: tcp/127.0.0.1:7447
    /// (loopback only; name an interface's address to accept other machines).
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// A Zenoh JSON5 configuration file, the base on which these flags are applied.
    #[arg(long = "config", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// The run's name: every key lives under nodswarm/<run>/.
    #[arg(long = "run", value_name = "NAME", default_value = "default")]
    pub run: String,
}

/// What the session is for; decides mode and the role-specific settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The world: a router that every other process connects to.
    World,
    /// An agent client; `lease_ms` bounds how long a hung agent stays "alive".
    Agent { lease_ms: u64 },
    /// The monitor, or any other client (the launcher's progress view).
    Client,
}

impl ZenohArgs {
    pub fn keys(&self) -> Result<Keys> {
        let run = RunName::new(&self.run).map_err(|e| crate::UsageError(format!("--run: {e}")))?;
        Ok(Keys::new(&run))
    }

    pub fn config(&self, role: Role) -> Result<zenoh::Config> {
        let mut c = match &self.config {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| crate::UsageError(format!("--config {}: {e}", path.display())))?,
            None => zenoh::Config::default(),
        };
        let mut set = |key: &str, value: String| -> Result<()> {
            c.insert_json5(key, &value)
                .map_err(|e| anyhow::anyhow!("{e}"))
                .with_context(|| format!("setting Zenoh option {key} = {value}"))
        };
        let list = |v: &[String]| serde_json::to_string(v).expect("strings serialize");
        set("scouting/multicast/enabled", "false".into())?;
        match role {
            Role::World => {
                set("mode", "\"router\"".into())?;
                if !self.listen.is_empty() || self.config.is_none() {
                    let listen = if self.listen.is_empty() {
                        vec![DEFAULT_ENDPOINT.to_owned()]
                    } else {
                        self.listen.clone()
                    };
                    set("listen/endpoints", list(&listen))?;
                }
                if !self.connect.is_empty() {
                    set("connect/endpoints", list(&self.connect))?;
                }
                // Hundreds to thousands of agent sessions, many joining at once.
                set("transport/unicast/max_sessions", "20000".into())?;
                set("transport/unicast/accept_pending", "5000".into())?;
            }
            Role::Agent { .. } | Role::Client => {
                set("mode", "\"client\"".into())?;
                if !self.connect.is_empty() || self.config.is_none() {
                    let connect = if self.connect.is_empty() {
                        vec![DEFAULT_ENDPOINT.to_owned()]
                    } else {
                        self.connect.clone()
                    };
                    set("connect/endpoints", list(&connect))?;
                }
                if !self.listen.is_empty() {
                    set("listen/endpoints", list(&self.listen))?;
                }
                // Retry until the router is there: one attempt fails under start-up storms.
                set("connect/timeout_ms", "-1".into())?;
                // After losing the router (a world restart), try again soon: the resumed
                // world waits for every live agent to be back.
                set(
                    "connect/retry",
                    "{period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2}".into(),
                )?;
                if let Role::Agent { lease_ms } = role {
                    set("transport/link/tx/lease", lease_ms.to_string())?;
                }
            }
        }
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("deploy/zenoh")
            .join(name)
    }

    fn get(c: &zenoh::Config, key: &str) -> String {
        c.get_json(key).expect("key exists")
    }

    #[test]
    fn roles_get_their_mode_and_scouting_is_always_off() {
        let args = ZenohArgs::default();
        let world = args.config(Role::World).expect("world config");
        assert_eq!(get(&world, "mode"), "\"router\"");
        assert_eq!(
            get(&world, "listen/endpoints"),
            format!("[\"{DEFAULT_ENDPOINT}\"]")
        );
        assert_eq!(get(&world, "scouting/multicast/enabled"), "false");
        let agent = args
            .config(Role::Agent { lease_ms: 1500 })
            .expect("agent config");
        assert_eq!(get(&agent, "mode"), "\"client\"");
        assert_eq!(get(&agent, "connect/timeout_ms"), "-1");
        assert_eq!(get(&agent, "transport/link/tx/lease"), "1500");
        assert_eq!(get(&agent, "scouting/multicast/enabled"), "false");
    }

    #[test]
    fn the_shipped_files_are_the_base_and_flags_override_them() {
        let world = ZenohArgs {
            config: Some(shipped("world-router.json5")),
            ..ZenohArgs::default()
        }
        .config(Role::World)
        .expect("world config");
        assert_eq!(get(&world, "listen/endpoints"), "[\"tcp/0.0.0.0:7447\"]");
        let agent = ZenohArgs {
            config: Some(shipped("agent-client.json5")),
            connect: vec!["tcp/10.1.2.3:7447".into()],
            ..ZenohArgs::default()
        }
        .config(Role::Agent { lease_ms: 3000 })
        .expect("agent config");
        assert_eq!(get(&agent, "connect/endpoints"), "[\"tcp/10.1.2.3:7447\"]");
    }

    #[test]
    fn a_bad_config_file_or_run_name_is_a_usage_error() {
        let e = ZenohArgs {
            config: Some(PathBuf::from("/nonexistent/z.json5")),
            ..ZenohArgs::default()
        }
        .config(Role::Client)
        .expect_err("missing file accepted");
        assert!(e.downcast_ref::<crate::UsageError>().is_some(), "{e:#}");
        let e = ZenohArgs {
            run: "a*".into(),
            ..ZenohArgs::default()
        }
        .keys()
        .expect_err("wildcard run name accepted");
        assert!(e.to_string().contains("--run"), "{e:#}");
    }
}
