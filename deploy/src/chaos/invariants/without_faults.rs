//! `same-as-without-faults`: a plan that only kills and restarts the world ends with the
//! summary of the run without faults.

use nodswarm_monitor_core::Summary;
use nodswarm_protocol::DropKind;

use crate::chaos;

use super::{Expect, Record, Violations};

pub(super) fn same_as_without_faults(r: &Record, e: &Expect<'_>, v: &mut Violations) {
    let Some(reference) = e.without_faults else {
        return;
    };
    if !chaos::random::world_kills_only(e.faults) {
        return;
    }
    let world_kinds: Vec<&str> = DropKind::WORLD.iter().map(|k| k.summary_key()).collect();
    let comparable = |s: &Summary| {
        let mut value = serde_json::to_value(s).unwrap_or_default();
        if let Some(o) = value.as_object_mut() {
            o.remove("agent_pids");
            o.remove("wall");
            // The monitor's own rejections are not the run's outcome: a resumed world
            // publishes states again from its checkpoint's tick, which the monitor drops
            // as stale (three world kills within a second gave 9).
            if let Some(d) = o.get_mut("dropped").and_then(|d| d.as_object_mut()) {
                d.retain(|k, _| world_kinds.contains(&k.as_str()));
            }
        }
        value
    };
    let (a, b) = (comparable(&r.summary), comparable(reference));
    let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else {
        return;
    };
    let differ: Vec<String> = a
        .iter()
        .filter(|(k, x)| b.get(*k) != Some(*x))
        .map(|(k, x)| {
            format!(
                "{k}: {x} against {}",
                b.get(k).unwrap_or(&Default::default())
            )
        })
        .collect();
    if !differ.is_empty() {
        v.push("same-as-without-faults", differ.join("; "));
    }
}
