//! One set of Zenoh flags (`cli::ZenohArgs`) for every role, turned into the run's keys
//! and a `zenoh::Config`. The world embeds the router; everyone else is a client of it
//! (peers would form a full mesh). It opens no session.

use std::path::PathBuf;

use anyhow::{Context, Result};
use nodswarm_protocol::keys::{Keys, RunName};

use crate::cli::ZenohArgs;
use nodswarm_lab::UsageError;

/// Where the world listens and everyone else connects when no endpoint is given.
pub(crate) const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// What the session is for; decides mode and the role-specific settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Role {
    /// The world: a router that every other process connects to.
    World,
    /// An agent client; `lease_ms` bounds how long a hung agent stays "alive".
    Agent { lease_ms: u64 },
    /// The monitor, or any other client (the launcher's progress view).
    Client,
}

/// The run's keys; a run name that could widen a key is a usage error.
pub(crate) fn keys(args: &ZenohArgs) -> Result<Keys> {
    let run = RunName::new(&args.run).map_err(|e| UsageError(format!("--run: {e}")))?;
    Ok(Keys::new(&run))
}

/// The session configuration of `role`: the `--config` file as the base, the flags on it.
pub(crate) fn config(args: &ZenohArgs, role: Role) -> Result<zenoh::Config> {
    let mut c = match &args.config {
        Some(path) => {
            // Zenoh reads the file whole: refuse a FIFO, a device or a huge file first.
            nodswarm_lab::input::read_bounded(path)
                .map_err(|why| UsageError(format!("--config {}: {why}", path.display())))?;
            zenoh::Config::from_file(path).map_err(|e| {
                UsageError(format!(
                    "--config {}: {}",
                    path.display(),
                    zenoh_message(&e)
                ))
            })?
        }
        None => zenoh::Config::default(),
    };
    let mut set = |key: &str, value: String| -> Result<()> {
        c.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("{}", zenoh_message(&e)))
            .with_context(|| format!("setting Zenoh option {key} = {value}"))
    };
    // The role's own side (the world listens, clients connect) defaults to the loopback
    // endpoint unless a file is the base; the other side is set only when given.
    let (own, own_key, other, other_key) = match role {
        Role::World => (
            &args.listen,
            "listen/endpoints",
            &args.connect,
            "connect/endpoints",
        ),
        Role::Agent { .. } | Role::Client => (
            &args.connect,
            "connect/endpoints",
            &args.listen,
            "listen/endpoints",
        ),
    };
    set("scouting/multicast/enabled", "false".into())?;
    set(
        "mode",
        if role == Role::World {
            "\"router\""
        } else {
            "\"client\""
        }
        .into(),
    )?;
    if !own.is_empty() || args.config.is_none() {
        let own = if own.is_empty() {
            vec![DEFAULT_ENDPOINT.to_owned()]
        } else {
            own.clone()
        };
        set(own_key, endpoint_list(&own))?;
    }
    if !other.is_empty() {
        set(other_key, endpoint_list(other))?;
    }
    match role {
        Role::World => {
            // Hundreds to thousands of agent sessions, many joining at once.
            set("transport/unicast/max_sessions", "20000".into())?;
            set("transport/unicast/accept_pending", "5000".into())?;
        }
        Role::Agent { .. } | Role::Client => {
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

/// The keys and the client configuration of the launcher's own view of a run it started:
/// connected to `endpoint`, on `config_file` (the operator's, with `--secure`).
pub(crate) fn observer(
    endpoint: &str,
    run: &RunName,
    config_file: Option<PathBuf>,
) -> Result<(Keys, zenoh::Config)> {
    let args = ZenohArgs {
        connect: vec![endpoint.to_owned()],
        run: run.to_string(),
        config: config_file,
        ..ZenohArgs::default()
    };
    Ok((keys(&args)?, config(&args, Role::Client)?))
}

/// A Zenoh error as a user reads it. Zenoh's errors end each cause with the place in
/// Zenoh's source that raised it (`... at /home/u/.cargo/registry/src/.../lib.rs:123.`)
/// and join causes with ` - Caused by `: the places are dropped, and the causes joined
/// by `: ` as an error chain is.
pub(crate) fn zenoh_message(e: &dyn std::fmt::Display) -> String {
    let mut text = e.to_string();
    // A refused option comes as the JSON5 parser's debug form: `Json5Err(Message { msg:
    // "...", location: ... })`; its message is what it says.
    if let Some((_, rest)) = text.split_once("msg: \"") {
        if let Some((msg, _)) = rest.split_once("\", location") {
            text = msg.to_owned();
        }
    }
    let mut out = String::with_capacity(text.len());
    let mut rest = text.as_str();
    while let Some(i) = rest.find(" at ") {
        let after = &rest[i + 4..];
        // ` at PATH.rs:LINE` and an optional `.`: a place in a source file.
        let place = after
            .find(".rs:")
            .filter(|&j| !after[..j].contains(char::is_whitespace))
            .map(|j| {
                let digits = after[j + 4..]
                    .bytes()
                    .take_while(u8::is_ascii_digit)
                    .count();
                (j + 4 + digits, digits)
            })
            .filter(|&(_, digits)| digits > 0)
            .map(|(end, _)| end + usize::from(after[end..].starts_with('.')));
        match place {
            Some(end) => {
                out.push_str(&rest[..i]);
                rest = &after[end..];
            }
            None => {
                out.push_str(&rest[..i + 4]);
                rest = after;
            }
        }
    }
    out.push_str(rest);
    out.replace(" - Caused by ", ": ").trim().to_owned()
}

#[cfg(test)]
mod message_tests {
    #[test]
    fn a_zenoh_message_keeps_its_words_and_drops_the_places_in_zenohs_source() {
        let raw = "Json5Err(Message { msg: \"Endpoints must be of the form <protocol>/<address>: \
                   garbage at /root/.cargo/registry/src/i-1/zenoh-protocol-1.10.2/src/core/\
                   endpoint.rs:615.\", location: Some(Location { line: 1, column: 1 }) })";
        assert_eq!(
            super::zenoh_message(&raw),
            "Endpoints must be of the form <protocol>/<address>: garbage"
        );
        let chained = "Can not create a new TCP listener bound to tcp/10.0.0.5:7447 at \
                       /home/u/.cargo/registry/src/a/zenoh-link-tcp-1.10.2/src/unicast.rs:340. \
                       - Caused by Cannot assign requested address at src/lib.rs:12.";
        assert_eq!(
            super::zenoh_message(&chained),
            "Can not create a new TCP listener bound to tcp/10.0.0.5:7447: Cannot assign \
             requested address"
        );
        assert_eq!(
            super::zenoh_message(&"kill world at 8 s"),
            "kill world at 8 s"
        );
    }
}

/// Whether Zenoh was built to close a TCP or TLS link at once (`SO_LINGER` 0) rather
/// than after up to 10 s. Zenoh 1.10 closes a link on one of the two threads that receive
/// for every session; when the peer vanished without a word (a cut link, a host powered
/// off) its socket still holds unsent bytes, and a lingering close holds that thread until
/// they drain or 10 s pass. Two such closes stop the router: no session is read, and the
/// leases of the other vanished peers are not checked. Zenoh reads both values when it is
/// compiled; the repository's `.cargo/config.toml` sets them, which `cargo build` in the
/// checkout applies and `cargo install` does not.
pub(crate) fn closes_dead_links_at_once() -> bool {
    option_env!("TCP_LINGER_TIMEOUT") == Some("0") && option_env!("TLS_LINGER_TIMEOUT") == Some("0")
}

/// A JSON list of endpoints.
fn endpoint_list(endpoints: &[String]) -> String {
    serde_json::Value::from(endpoints.to_vec()).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped(name: &str) -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("zenoh")
            .join(name)
    }

    fn get(c: &zenoh::Config, key: &str) -> String {
        c.get_json(key).expect("key exists")
    }

    #[test]
    fn endpoint_lists_are_json() {
        let list = vec!["tcp/10.0.0.5:7447".to_owned(), "tls/[::1]:7447".to_owned()];
        assert_eq!(
            endpoint_list(&list),
            serde_json::to_string(&list).expect("strings serialize")
        );
    }

    #[test]
    fn roles_get_their_mode_and_scouting_is_always_off() {
        let args = ZenohArgs::default();
        let world = config(&args, Role::World).expect("world config");
        assert_eq!(get(&world, "mode"), "\"router\"");
        assert_eq!(
            get(&world, "listen/endpoints"),
            format!("[\"{DEFAULT_ENDPOINT}\"]")
        );
        assert_eq!(get(&world, "scouting/multicast/enabled"), "false");
        let agent = config(&args, Role::Agent { lease_ms: 1500 }).expect("agent config");
        assert_eq!(get(&agent, "mode"), "\"client\"");
        assert_eq!(get(&agent, "connect/timeout_ms"), "-1");
        assert_eq!(get(&agent, "transport/link/tx/lease"), "1500");
        assert_eq!(get(&agent, "scouting/multicast/enabled"), "false");
    }

    #[test]
    fn the_shipped_files_are_the_base_and_flags_override_them() {
        let args = ZenohArgs {
            config: Some(shipped("world-router.json5")),
            ..ZenohArgs::default()
        };
        let world = config(&args, Role::World).expect("world config");
        assert_eq!(get(&world, "listen/endpoints"), "[\"tcp/0.0.0.0:7447\"]");
        let args = ZenohArgs {
            config: Some(shipped("agent-client.json5")),
            connect: vec!["tcp/10.1.2.3:7447".into()],
            ..ZenohArgs::default()
        };
        let agent = config(&args, Role::Agent { lease_ms: 3000 }).expect("agent config");
        assert_eq!(get(&agent, "connect/endpoints"), "[\"tcp/10.1.2.3:7447\"]");
    }

    #[test]
    fn a_bad_config_file_or_run_name_is_a_usage_error() {
        let args = ZenohArgs {
            config: Some(PathBuf::from("/nonexistent/z.json5")),
            ..ZenohArgs::default()
        };
        let e = config(&args, Role::Client).expect_err("missing file accepted");
        assert!(e.downcast_ref::<UsageError>().is_some(), "{e:#}");
        let args = ZenohArgs {
            run: "a*".into(),
            ..ZenohArgs::default()
        };
        let e = keys(&args).expect_err("wildcard run name accepted");
        assert!(e.to_string().contains("--run"), "{e:#}");
    }

    /// The build this test runs in is the one the repository ships: without it a cut
    /// link stalls the world's router (tests/it/multihost.rs shows the stall).
    #[test]
    fn zenoh_is_built_to_close_a_dead_link_at_once() {
        assert!(
            closes_dead_links_at_once(),
            "TCP_LINGER_TIMEOUT and TLS_LINGER_TIMEOUT are not 0 in .cargo/config.toml"
        );
    }
}
