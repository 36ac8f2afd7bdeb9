//! The children's command lines, built from the run's configuration in one place as typed
//! values (`WorldLine`, `MonitorLine`, `AgentLine`, and `Bus` for the flags every role
//! takes, `--config` among them), and `Children`, which starts each child with its line
//! (the world until it listens, in the one retry loop for it). It decides no policy: when
//! to start or restart a child is the caller's.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context, Result};
use nodswarm_protocol::keys::RunName;

use super::proc::{Kind, Proc};
use crate::cli::{flag, Transport};
use crate::config::{ClockConfig, RunConfig};

/// How a child reaches the bus: `--listen` (the world) or `--connect` the endpoint, the
/// run's name, and its own Zenoh configuration file with `--secure`.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Bus<'a> {
    pub listen: bool,
    pub endpoint: &'a str,
    /// A second endpoint the world listens on, before `endpoint`: the run's unix socket
    /// with `--transport unix`.
    pub also_listen: Option<&'a str>,
    pub run: &'a RunName,
    pub config: Option<PathBuf>,
}

impl Bus<'_> {
    fn push_to(&self, a: &mut Vec<String>) {
        // The unix socket first: Zenoh opens the listeners in order, so once the world's
        // TCP port answers (what the launcher waits for) its socket is bound as well.
        if let Some(socket) = self.also_listen.filter(|_| self.listen) {
            a.push(flag("--listen", socket));
        }
        let side = if self.listen { "--listen" } else { "--connect" };
        a.push(flag(side, self.endpoint));
        a.push(flag("--run", self.run));
        if let Some(file) = &self.config {
            a.push(flag("--config", file.display()));
        }
    }
}

/// How the world child starts.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum WorldStart<'a> {
    Fresh {
        scenario: &'a Path,
        state_dir: Option<&'a Path>,
    },
    Resume(&'a Path),
}

/// `nodswarm world ...` as the launcher runs it: always `--wait-monitor`.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct WorldLine<'a> {
    pub start: WorldStart<'a>,
    pub clock: ClockConfig,
    pub resume_grace_s: f64,
    /// A resumed world's `--await-fault-report`: the id of the report of its restart.
    pub await_fault_report: Option<u64>,
    pub durable: bool,
    /// With the realtime clock: where the world writes its ticks' lateness at the end
    /// (`realtime.json` in the run's folder).
    pub realtime_report: Option<PathBuf>,
    pub bus: Bus<'a>,
}

impl WorldLine<'_> {
    pub fn args(&self) -> Vec<String> {
        let mut a = vec!["world".to_owned()];
        match self.start {
            WorldStart::Resume(dir) => a.push(flag("--resume", dir.display())),
            WorldStart::Fresh {
                scenario,
                state_dir,
            } => {
                a.push(flag("--scenario", scenario.display()));
                if let Some(dir) = state_dir {
                    a.push(flag("--state-dir", dir.display()));
                }
            }
        }
        a.extend([
            "--wait-monitor".into(),
            flag("--deadline-ms", self.clock.deadline_ms),
            flag("--join-timeout-s", self.clock.join_timeout_s),
            flag("--resume-grace-s", self.resume_grace_s),
        ]);
        if let Some(id) = self.await_fault_report {
            a.extend(["--await-fault-report".into(), id.to_string()]);
        }
        if self.clock.realtime {
            a.push("--realtime".into());
        }
        if let Some(file) = &self.realtime_report {
            a.push(flag("--realtime-report", file.display()));
        }
        if self.durable {
            a.push("--durable".into());
        }
        self.bus.push_to(&mut a);
        a
    }
}

/// `nodswarm monitor ...` as the launcher runs it.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct MonitorLine<'a> {
    pub out: &'a Path,
    pub trajectory_every: u64,
    pub resume: bool,
    pub http: Option<&'a crate::config::HttpConfig>,
    pub bus: Bus<'a>,
}

impl MonitorLine<'_> {
    pub fn args(&self) -> Vec<String> {
        let mut a = vec![
            "monitor".to_owned(),
            flag("--out", self.out.display()),
            flag("--trajectory-every", self.trajectory_every),
        ];
        if self.resume {
            a.push("--resume".into());
        }
        if let Some(h) = self.http {
            a.extend([
                flag("--http", h.addr),
                flag("--http-linger-s", h.linger.as_secs_f64()),
            ]);
        }
        self.bus.push_to(&mut a);
        a
    }
}

/// `nodswarm agent ...` as the launcher runs it: `--id N` for a process of one agent,
/// `--ids A..B` for one that hosts several.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct AgentLine<'a> {
    /// The robots the process hosts, never empty.
    pub ids: Range<u32>,
    pub lease_ms: u64,
    pub state_dir: Option<&'a Path>,
    pub null: bool,
    pub bus: Bus<'a>,
}

impl AgentLine<'_> {
    pub fn args(&self) -> Vec<String> {
        let ids = if self.ids.len() == 1 {
            flag("--id", self.ids.start)
        } else {
            flag(
                "--ids",
                format_args!("{}..{}", self.ids.start, self.ids.end),
            )
        };
        let mut a = vec!["agent".to_owned(), ids, flag("--lease-ms", self.lease_ms)];
        if let Some(dir) = self.state_dir {
            a.push(flag("--state-dir", dir.display()));
        }
        if self.null {
            a.push("--null".into());
        }
        self.bus.push_to(&mut a);
        a
    }
}

/// Starts the run's processes as children of this executable, each logging to its own
/// file (appended to on a restart).
pub(super) struct Children<'a> {
    cfg: &'a RunConfig,
    exe: PathBuf,
    scenario_file: PathBuf,
    world_state: Option<PathBuf>,
    agent_state: Option<PathBuf>,
    /// The world's loopback port, and the endpoint on it.
    pub port: u16,
    pub endpoint: String,
    /// The world's unix socket with `--transport unix` (its file, and its endpoint),
    /// which the monitor, the agents and the launcher connect to instead.
    socket: Option<(PathBuf, String)>,
}

impl<'a> Children<'a> {
    pub fn new(cfg: &'a RunConfig) -> Result<Self> {
        Ok(Self {
            cfg,
            exe: std::env::current_exe().context("locating the nodswarm executable")?,
            scenario_file: cfg.scenario_file(),
            world_state: cfg.world_state(),
            agent_state: cfg.agent_state_dir(),
            port: 0,
            endpoint: String::new(),
            socket: None,
        })
    }

    /// Moves the world to loopback `port` (TLS with `--secure`).
    pub fn set_port(&mut self, port: u16) {
        let link = if self.cfg.secure.is_some() {
            "tls"
        } else {
            "tcp"
        };
        self.port = port;
        self.endpoint = format!("{link}/127.0.0.1:{port}");
        self.remove_socket();
        self.socket = (self.cfg.transport == Transport::Unix).then(|| {
            let file = self.cfg.socket_path(port);
            let endpoint = format!("unixsock-stream/{}", file.display());
            (file, endpoint)
        });
    }

    /// The endpoint the monitor, the agents and the launcher connect to: the world's
    /// unix socket with `--transport unix`, else its loopback port.
    pub fn client_endpoint(&self) -> &str {
        self.socket
            .as_ref()
            .map_or(self.endpoint.as_str(), |(_, endpoint)| endpoint.as_str())
    }

    /// Removes the world's unix socket and Zenoh's lock file beside it, which a world
    /// that was killed leaves behind (one that ends cleanly removes both itself).
    pub fn remove_socket(&self) {
        if let Some((file, _)) = &self.socket {
            let _ = std::fs::remove_file(file);
            let mut lock = file.clone().into_os_string();
            lock.push(".lock");
            let _ = std::fs::remove_file(lock);
        }
    }

    /// The agent processes the run starts, each as the robots it hosts, in id order.
    pub fn agent_hosts(&self) -> Vec<Range<u32>> {
        self.cfg.agent_hosts()
    }

    /// The world's state folder, unless `--no-checkpoint`.
    pub fn world_state(&self) -> Option<&Path> {
        self.world_state.as_deref()
    }

    fn bus(&self, listen: bool, config: impl Fn(&Path) -> PathBuf) -> Bus<'_> {
        let socket = self.socket.as_ref().map(|(_, endpoint)| endpoint.as_str());
        Bus {
            listen,
            endpoint: if listen {
                &self.endpoint
            } else {
                self.client_endpoint()
            },
            also_listen: socket.filter(|_| listen),
            run: &self.cfg.run_name,
            config: self.cfg.secure.as_deref().map(config),
        }
    }

    /// The world's line; a resumed one waits for the fault report `after_report` (the
    /// report of its restart) before it logs `resumed`.
    pub fn world_line(&self, resume: bool, after_report: Option<u64>) -> Result<WorldLine<'_>> {
        let start = match (self.world_state(), resume) {
            (Some(dir), true) => WorldStart::Resume(dir),
            (None, true) => bail!("cannot resume a world run with --no-checkpoint"),
            (state_dir, false) => WorldStart::Fresh {
                scenario: self.scenario_file.as_path(),
                state_dir,
            },
        };
        Ok(WorldLine {
            start,
            clock: self.cfg.clock,
            resume_grace_s: self.cfg.resume_grace_s,
            await_fault_report: after_report.filter(|_| resume),
            durable: self.cfg.durable,
            realtime_report: self
                .cfg
                .clock
                .realtime
                .then(|| self.cfg.out.join(crate::realtime_report::FILE)),
            bus: self.bus(true, crate::secure::layout::world_config),
        })
    }

    pub fn monitor_line(&self, resume: bool) -> MonitorLine<'_> {
        MonitorLine {
            out: &self.cfg.out,
            trajectory_every: self.cfg.trajectory_every,
            resume,
            http: self.cfg.http.as_ref(),
            bus: self.bus(false, crate::secure::layout::monitor_config),
        }
    }

    /// The line of the process hosting robots `ids`. (With `--secure` a process hosts one
    /// agent, `config/run.rs` sees to it, and takes that agent's user.)
    pub fn agent_line(&self, ids: Range<u32>) -> AgentLine<'_> {
        let first = ids.start;
        AgentLine {
            ids,
            lease_ms: self.cfg.lease_ms,
            state_dir: self.agent_state.as_deref(),
            null: self.cfg.null_agents,
            bus: self.bus(false, |dir| crate::secure::layout::agent_config(dir, first)),
        }
    }

    fn log(&self, name: &str) -> PathBuf {
        self.cfg.logs().join(format!("{name}.log"))
    }

    /// Starts the world, resuming its state folder when `resume` (waiting for the fault
    /// report `after_report` before it logs `resumed`).
    fn world(&self, resume: bool, after_report: Option<u64>) -> Result<Proc> {
        let args = self.world_line(resume, after_report)?.args();
        Proc::spawn(
            &self.exe,
            "world".into(),
            &args,
            self.log("world"),
            Kind::Role,
            resume,
        )
    }

    /// Starts the world and waits until it listens on the run's port: the one retry loop
    /// for the world. A fresh world (`after_report` None) goes to a free loopback port,
    /// and to another if a process takes the port between the probe and the world's bind:
    /// 3 attempts of 60 s. A world restarted after a kill resumes its state folder on the
    /// run's port, which may be briefly unavailable after the kill, and waits for the
    /// fault report `after_report` (its restart's) before it logs `resumed`: 10 attempts
    /// of 10 s, 200 ms apart. A world that does not listen in time is stopped, and the
    /// last one's log is in the error.
    pub async fn start_world(&mut self, after_report: Option<u64>) -> Result<Proc> {
        let resume = after_report.is_some();
        let (attempts, within, apart) = if resume {
            (
                10,
                Duration::from_secs(10),
                Some(Duration::from_millis(200)),
            )
        } else {
            (3, Duration::from_secs(60), None)
        };
        let mut attempt = 0;
        loop {
            attempt += 1;
            if !resume {
                self.set_port(free_loopback_port()?);
                if let Some(dir) = self.world_state() {
                    let _ = std::fs::remove_dir_all(dir);
                }
            }
            let mut proc = self.world(resume, after_report)?;
            if proc.listening(self.port, within).await {
                return Ok(proc);
            }
            proc.stop(Duration::from_secs(2)).await;
            if attempt == attempts {
                let on = if resume {
                    "the restarted world did not come up".to_owned()
                } else {
                    format!("the world did not come up on {}", self.endpoint)
                };
                bail!(
                    "{on}; last lines of {}:\n{}",
                    proc.log.display(),
                    proc.tail(15)
                );
            }
            if let Some(pause) = apart {
                tokio::time::sleep(pause).await;
            }
        }
    }

    /// Starts the monitor, resuming from its snapshot when `resume`.
    pub fn monitor(&self, resume: bool) -> Result<Proc> {
        let args = self.monitor_line(resume).args();
        Proc::spawn(
            &self.exe,
            "monitor".into(),
            &args,
            self.log("monitor"),
            Kind::Role,
            resume,
        )
    }

    /// Starts the process hosting robots `ids`; a restart appends to its log,
    /// `agent-N.log` for a process of one agent, `agents-A..B.log` for several.
    pub fn agent(&self, ids: Range<u32>, restart: bool) -> Result<Proc> {
        let (name, log) = host_names(&ids);
        let args = self.agent_line(ids).args();
        let kind = Kind::Agent {
            nice: self.cfg.agent_nice,
        };
        Proc::spawn(&self.exe, name, &args, self.log(&log), kind, restart)
    }
}

/// The name of the process hosting `ids` (for the launcher's messages) and its log's
/// file stem: `agent 3`, `agent-3` alone, `agents 0..4`, `agents-0..4` for several.
pub(super) fn host_names(ids: &Range<u32>) -> (String, String) {
    if ids.len() == 1 {
        (
            format!("agent {}", ids.start),
            format!("agent-{}", ids.start),
        )
    } else {
        let range = format!("{}..{}", ids.start, ids.end);
        (format!("agents {range}"), format!("agents-{range}"))
    }
}

/// A loopback port no socket holds now (another process may take it before the world
/// binds it: `start_world` then tries another).
fn free_loopback_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free port")?;
    Ok(l.local_addr()?.port())
}

#[cfg(test)]
mod tests {
    use clap::Parser as _;

    use super::*;
    use crate::cli::{Cli, Command};

    fn config(flags: &[&str]) -> RunConfig {
        let argv = ["nodswarm", "run"].iter().chain(flags);
        let Command::Run(args) = Cli::try_parse_from(argv).expect("flags parse").command else {
            panic!("not a run");
        };
        RunConfig::from_args(args).expect("valid flags")
    }

    fn parse(args: Vec<String>) -> Command {
        Cli::try_parse_from(std::iter::once("nodswarm".to_owned()).chain(args))
            .expect("the launcher's child line parses")
            .command
    }

    #[test]
    fn every_child_line_parses_back_into_the_run_s_own_values() {
        let cfg = config(&[
            "--out",
            "some/run",
            "--run",
            "r7",
            "--agents",
            "3",
            "--deadline-ms",
            "900",
            "--join-timeout-s",
            "7.5",
            "--lease-ms",
            "1200",
            "--resume-grace-s",
            "4",
            "--trajectory-every",
            "10",
            "--agent-state",
            "--durable",
        ]);
        let mut children = Children::new(&cfg).expect("children");
        children.set_port(7500);
        let Command::World(w) = parse(children.world_line(false, None).expect("line").args())
        else {
            panic!("not a world line");
        };
        assert_eq!(
            w.scenario.file.scenario,
            Some(PathBuf::from("some/run/scenario.toml"))
        );
        assert_eq!(w.state_dir, Some(PathBuf::from("some/run/world-state")));
        assert_eq!(w.resume, None);
        assert_eq!(w.zenoh.listen, vec!["tcp/127.0.0.1:7500".to_owned()]);
        assert!(w.zenoh.connect.is_empty());
        assert_eq!(w.zenoh.run, "r7");
        assert_eq!(w.zenoh.config, None);
        assert!(w.wait_monitor && w.durable && !w.clock.realtime);
        assert_eq!((w.clock.deadline_ms, w.clock.join_timeout_s), (900, 7.5));
        // In lockstep the world measures no lateness, and writes no realtime.json.
        assert_eq!(w.realtime_report, None);
        assert_eq!(w.resume_grace_s, 4.0);
        let Command::World(w) = parse(children.world_line(true, Some(17)).expect("line").args())
        else {
            panic!("not a world line");
        };
        assert_eq!(w.resume, Some(PathBuf::from("some/run/world-state")));
        assert_eq!(w.await_fault_report, Some(17));
        assert_eq!(w.scenario.file.scenario, None);
        let Command::Monitor(m) = parse(children.monitor_line(true).args()) else {
            panic!("not a monitor line");
        };
        assert_eq!(m.out, PathBuf::from("some/run"));
        assert!(m.resume);
        assert_eq!(m.trajectory_every, 10);
        assert_eq!(m.zenoh.connect, vec!["tcp/127.0.0.1:7500".to_owned()]);
        assert_eq!(m.zenoh.run, "r7");
        let Command::Agent(a) = parse(children.agent_line(2..3).args()) else {
            panic!("not an agent line");
        };
        assert_eq!((a.id, a.ids.as_deref(), a.lease_ms), (Some(2), None, 1200));
        assert_eq!(a.state_dir, Some(PathBuf::from("some/run/agent-state")));
        assert_eq!(a.zenoh.connect, vec!["tcp/127.0.0.1:7500".to_owned()]);
        assert_eq!(a.zenoh.config, None);
    }

    #[test]
    fn a_value_that_starts_with_a_dash_is_never_read_as_a_flag_of_a_child() {
        // A run named `-x` (as a scenario named "-x" once made it) and a folder `-out`.
        let cfg = config(&["--out=-out/run", "--run=-x-1-2", "--agents", "2"]);
        let mut children = Children::new(&cfg).expect("children");
        children.set_port(7501);
        let world = children.world_line(false, None).expect("line").args();
        assert!(
            world.iter().skip(1).all(|a| a.starts_with("--")),
            "a value apart from its flag: {world:?}"
        );
        let Command::World(w) = parse(world) else {
            panic!("not a world line");
        };
        assert_eq!(w.zenoh.run, "-x-1-2");
        assert_eq!(
            w.scenario.file.scenario,
            Some(PathBuf::from("-out/run/scenario.toml"))
        );
        let Command::Monitor(m) = parse(children.monitor_line(false).args()) else {
            panic!("not a monitor line");
        };
        assert_eq!(
            (m.out, m.zenoh.run),
            (PathBuf::from("-out/run"), "-x-1-2".into())
        );
        let Command::Agent(a) = parse(children.agent_line(0..2).args()) else {
            panic!("not an agent line");
        };
        assert_eq!(
            (a.ids.as_deref(), a.zenoh.run.as_str()),
            (Some("0..2"), "-x-1-2")
        );
    }

    #[test]
    fn a_process_of_several_agents_gets_their_range_and_its_own_log() {
        let cfg = config(&["--out", "o", "--agents", "6", "--agents-per-process", "4"]);
        let children = Children::new(&cfg).expect("children");
        let lines: Vec<Command> = children
            .agent_hosts()
            .into_iter()
            .map(|ids| parse(children.agent_line(ids).args()))
            .collect();
        let [Command::Agent(a), Command::Agent(b)] = lines.as_slice() else {
            panic!("not two agent lines");
        };
        assert_eq!((a.id, a.ids.as_deref()), (None, Some("0..4")));
        assert_eq!((b.id, b.ids.as_deref()), (None, Some("4..6")));
        assert_eq!(
            host_names(&(0..4)),
            ("agents 0..4".to_owned(), "agents-0..4".to_owned())
        );
        assert_eq!(
            host_names(&(5..6)),
            ("agent 5".to_owned(), "agent-5".to_owned())
        );
    }

    #[test]
    fn without_a_checkpoint_the_world_starts_fresh_only() {
        let cfg = config(&["--out", "x", "--no-checkpoint", "--realtime"]);
        let children = Children::new(&cfg).expect("children");
        let line = children.world_line(false, None).expect("line");
        assert_eq!(
            line.start,
            WorldStart::Fresh {
                scenario: Path::new("x/scenario.toml"),
                state_dir: None
            }
        );
        assert!(line.args().contains(&"--realtime".to_owned()));
        // The realtime world writes its ticks' lateness in the run's folder.
        let Command::World(w) = parse(line.args()) else {
            panic!("not a world line");
        };
        assert_eq!(w.realtime_report, Some(PathBuf::from("x/realtime.json")));
        assert!(children.world_line(true, None).is_err());
    }

    #[test]
    fn over_a_unix_socket_the_world_listens_on_both_and_the_others_connect_to_it() {
        let cfg = config(&[
            "--out",
            "u",
            "--run",
            "ru",
            "--agents",
            "2",
            "--transport",
            "unix",
        ]);
        let mut children = Children::new(&cfg).expect("children");
        children.set_port(7502);
        let socket = format!(
            "unixsock-stream/{}",
            std::env::temp_dir().join("nodswarm-ru-7502.sock").display()
        );
        let Command::World(w) = parse(children.world_line(false, None).expect("line").args())
        else {
            panic!("not a world line");
        };
        assert_eq!(
            w.zenoh.listen,
            vec![socket.clone(), "tcp/127.0.0.1:7502".to_owned()]
        );
        let Command::Monitor(m) = parse(children.monitor_line(false).args()) else {
            panic!("not a monitor line");
        };
        assert_eq!(m.zenoh.connect, vec![socket.clone()]);
        let Command::Agent(a) = parse(children.agent_line(0..1).args()) else {
            panic!("not an agent line");
        };
        assert_eq!(a.zenoh.connect, vec![socket.clone()]);
        assert_eq!(children.client_endpoint(), socket);
    }

    #[test]
    fn each_child_gets_its_own_secure_configuration_once() {
        let secure = PathBuf::from("/s");
        let run = RunName::new("r").expect("valid");
        let bus = |config: Option<PathBuf>| Bus {
            listen: false,
            endpoint: "tls/127.0.0.1:1",
            also_listen: None,
            run: &run,
            config,
        };
        let line = AgentLine {
            ids: 4..5,
            lease_ms: 3000,
            state_dir: None,
            null: false,
            bus: bus(Some(crate::secure::layout::agent_config(&secure, 4))),
        };
        let args = line.args();
        assert_eq!(
            args.iter().filter(|a| a.starts_with("--config=")).count(),
            1
        );
        let Command::Agent(a) = parse(args) else {
            panic!("not an agent line");
        };
        assert_eq!(a.zenoh.config, Some(PathBuf::from("/s/agent-4.json5")));
    }
}
