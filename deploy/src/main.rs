//! `nodswarm`: parse flags, set up logging and the async runtime, hand the command to
//! `nodswarm::dispatch`, report an error on one line (exit code 2 for bad input, 3 for an
//! agent process whose model diverged). No command logic lives here.

use std::io::IsTerminal;
use std::process::ExitCode;

use clap::Parser;
use nodswarm::cli::bench::BenchCommand;
use nodswarm::cli::{Cli, Command};
use nodswarm::{Diverged, Interrupted, UsageError, DIVERGED_EXIT};

/// Tokio worker threads of an agent process of one agent: one, since a second only adds
/// wake-ups (measured: 3.3 against 4.3 context switches per agent-step at 100 agents,
/// `docs/performance.md`).
const AGENT_WORKER_THREADS: usize = 1;
/// ... and of a process hosting many agents (`--ids`), whose agents may run on both cores.
const HOST_WORKER_THREADS: usize = 2;

fn main() -> ExitCode {
    let cli = Cli::parse();
    // A role started by `nodswarm run` ends with its launcher: decided before any thread
    // exists, and before the role does anything.
    let role = matches!(
        cli.command,
        Command::World(_) | Command::Agent(_) | Command::Monitor(_)
    );
    // So does a run started by `nodswarm chaos`, and its own children with it, and the
    // echo process of `bench scale`, started the same way.
    let echo = matches!(
        cli.command,
        Command::Bench(BenchCommand::Echo(_) | BenchCommand::EchoAgent(_))
    );
    if role || echo || matches!(cli.command, Command::Run(_)) {
        if let Err(e) = nodswarm::end_with_launcher() {
            say(&format!("nodswarm: {e:#}"));
            return ExitCode::FAILURE;
        }
    }
    if matches!(
        cli.command,
        Command::Sim(_) | Command::Analyze(_) | Command::Experiment(_) | Command::Sweep(_)
    ) {
        end_on_closed_stdout();
    }
    // Zenoh's unix-socket link warns of every connection attempt that fails, which a
    // client retries (the TCP link does not warn of them): while the world starts or
    // after it ended, that is noise; a world that is never there fails the run anyway.
    let default_filter = match cli.command {
        Command::Run(_)
        | Command::Chaos(_)
        | Command::Analyze(_)
        | Command::Sim(_)
        | Command::Experiment(_)
        | Command::Sweep(_)
        | Command::Secure(_) => "warn,nodswarm=info,zenoh_link_unixsock_stream=error",
        // Benchmarks print their own figures; the swarms they run log only trouble.
        Command::Bench(_) => "warn,zenoh_link_unixsock_stream=error",
        _ => "warn,nodswarm=info,nodswarm_world_bus=info,nodswarm_agent_bus=info,nodswarm_monitor_bus=info,zenoh_link_unixsock_stream=error",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    // A log line that cannot be written (stderr on a full disk) is lost, not reported on
    // stderr again, which would panic and end the process.
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .log_internal_errors(false)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();

    let mut builder = tokio::runtime::Builder::new_multi_thread();
    if let Command::Agent(a) = &cli.command {
        // An agent process, of one agent or of many (`--ids`), is mostly waiting: a small
        // runtime whatever the machine's size (Zenoh's own runtimes are apart:
        // `ZENOH_RUNTIME`).
        builder.worker_threads(if a.ids.is_some() {
            HOST_WORKER_THREADS
        } else {
            AGENT_WORKER_THREADS
        });
    }
    if let Command::Bench(BenchCommand::EchoAgent(_)) = &cli.command {
        // The echo floor's agents run as a single-agent process does.
        builder.worker_threads(AGENT_WORKER_THREADS);
    }
    let runtime = match builder.enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            say(&format!("nodswarm: cannot start the async runtime: {e}"));
            return ExitCode::FAILURE;
        }
    };
    let result = runtime.block_on(nodswarm::dispatch(cli.command));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let line = format!("nodswarm: {e:#}");
            say(&line);
            if role {
                nodswarm::last_words(&line);
            }
            if let Some(stop) = e.downcast_ref::<Interrupted>() {
                ExitCode::from(stop.exit_code())
            } else if e.downcast_ref::<UsageError>().is_some() {
                ExitCode::from(2)
            } else if e.downcast_ref::<Diverged>().is_some() {
                ExitCode::from(DIVERGED_EXIT)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// Prints `line` on stderr, which may be a closed terminal by now (SIGHUP stops a run
/// whose terminal went away): `eprintln!` would then panic.
fn say(line: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "{line}");
}

/// The offline commands print tables and plans that users pipe into `head`, `grep -m` and
/// the like: a reader that closes the pipe early ends the command as it ends any Unix
/// filter (SIGPIPE's default), instead of a panic in the next `println!` (Rust ignores
/// SIGPIPE). Only for commands that open no socket, whose writes to a closed peer must
/// stay errors.
#[allow(unsafe_code)]
fn end_on_closed_stdout() {
    use nix::sys::signal::{signal, SigHandler, Signal};
    // SAFETY: called from `main` before any other thread exists, and SIG_DFL installs no
    // handler code, so no async-signal-safety question arises.
    // It fails only for an invalid signal number; SIGPIPE is not one.
    let _ = unsafe { signal(Signal::SIGPIPE, SigHandler::SigDfl) };
}
