//! Robot-steps per second of the environment against the one-process loop, on the
//! default scenario (12 robots), with the loops of `nodswarm_lab::env::measure`: the sim
//! loop on one core and on every core, `Env` stepped by NOD's `PolicyAgent`s on one core,
//! and `VecEnv` at 1, 64 and 1 024 worlds on fixed actions (the environment's cost alone,
//! as under a learned policy evaluated elsewhere). Run it in release:
//! `cargo run --release -p nodswarm-lab --example env_bench`. The Python package's
//! `python -m nodswarm.bench` times the same loops and the Python side beside them.

use anyhow::Result;
use nodswarm_lab::env::measure::{self, Rate};
use nodswarm_lab::env::Control;
use nodswarm_protocol::Policy;
use nodswarm_world_core::Scenario;

fn report(what: &str, rate: Rate) {
    println!(
        "{what:<44} {:>12.0} robot-steps/s  ({:.3} us per robot-step, {} in {:.2} s)",
        rate.per_second(),
        rate.us_per_robot_step(),
        rate.robot_steps,
        rate.seconds
    );
}

fn main() -> Result<()> {
    let s = Scenario::default_scenario();
    let threads = rayon::current_num_threads();
    println!(
        "scenario {:?}: {} robots, {} ticks; {threads} threads",
        s.name,
        s.robots.count,
        s.ticks()
    );
    let runs = 10;
    report("sim loop, 1 core", measure::sim_loop(&s, runs, 1)?);
    report(
        &format!("sim loop, {threads} worlds at once"),
        measure::sim_loop(&s, runs * threads as u64, threads)?,
    );
    report(
        "Env + NOD PolicyAgents, 1 core",
        measure::env_with_agents(&s, runs, Some(Policy::Nod))?,
    );
    for num_envs in [1usize, 64, 1024] {
        // About 3 million robot-steps each (autoresets included where episodes end).
        let steps = 3_000_000 / (num_envs as u64 * u64::from(s.robots.count));
        report(
            &format!("VecEnv, {num_envs} worlds, fixed actions"),
            measure::vec_env(&s, Control::Velocity, num_envs, steps)?,
        );
    }
    let steps = 3_000_000 / (1024 * u64::from(s.robots.count));
    report(
        "VecEnv, 1024 worlds, patch control",
        measure::vec_env(&s, Control::Patch, 1024, steps)?,
    );
    Ok(())
}
