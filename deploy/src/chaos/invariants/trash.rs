//! `trash-conserved` and `trash-ledger`: no piece of trash appears or vanishes, in the
//! summary, in the world's checkpoint and in `trash.csv`.

use nodswarm_monitor_core::ledger::Piece;
use nodswarm_protocol::PatchId;

use super::{Record, Violations};

/// initial + added = collected + remaining for each `(name, initial, added, collected,
/// remaining)`.
fn balance(v: &mut Violations, rows: impl IntoIterator<Item = (String, [u64; 4])>) {
    for (name, [initial, added, collected, remaining]) in rows {
        if initial + added != collected + remaining {
            v.push(
                "trash-conserved",
                format!(
                    "{name}: initial {initial} + added {added} != collected {collected} + \
                     remaining {remaining}"
                ),
            );
        }
    }
}

pub(super) fn trash_conserved(r: &Record, v: &mut Violations) {
    let s = &r.summary;
    balance(
        v,
        [(
            "summary.json totals".to_owned(),
            [
                s.trash_initial_total,
                s.trash_added_total,
                s.trash_collected_total,
                s.trash_remaining_total,
            ],
        )],
    );
    balance(
        v,
        s.patches.iter().map(|p| {
            (
                format!("summary.json patch {}", p.id),
                [p.initial, p.added, p.collected, p.remaining],
            )
        }),
    );
    balance(
        v,
        PatchId::ALL.iter().map(|&id| {
            let p = r.world.patches[id.index()];
            (
                format!("the world's patch {}", id.number()),
                [p.initial, p.added, p.collected, p.remaining],
            )
        }),
    );
}

pub(super) fn trash_ledger(r: &Record, v: &mut Violations) {
    for &id in &PatchId::ALL {
        let p = r.world.patches[id.index()];
        let pieces: Vec<&Piece> = r.trash.iter().filter(|t| t.patch == id).collect();
        let picked = pieces.iter().filter(|t| t.picked.is_some()).count() as u64;
        if pieces.len() as u64 != p.initial + p.added || picked != p.collected {
            v.push(
                "trash-ledger",
                format!(
                    "patch {}: trash.csv has {} pieces ({picked} picked), the world placed {} \
                     and collected {}",
                    id.number(),
                    pieces.len(),
                    p.initial + p.added,
                    p.collected
                ),
            );
        }
    }
}
