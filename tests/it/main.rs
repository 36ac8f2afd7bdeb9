//! Integration tests: each starts real `nodswarm` processes (world, monitor, one process
//! per agent) talking over Zenoh on a free loopback port, and checks what a user of the
//! swarm cares about: allocations, conservation of trash, determinism, recovery.

mod bench;
mod bus;
mod chaos;
mod cli;
mod disk;
mod docs;
mod faults;
mod forged_monitor;
mod harness;
mod hostile;
mod lifecycle;
mod links;
mod messages;
mod multi;
mod multihost;
mod prometheus;
mod random_chaos;
mod secure;
mod storm;
mod swarm;
mod sweep;
mod web;
