#!/usr/bin/env bash
# A nodswarm sweep as a SLURM job array: task I of N runs part I of the sweep
# (`nodswarm sweep SPEC --shard I/N`) into its own folder; a second job, started once
# every task has ended well, joins the parts and writes the report. Submit from a shared
# folder (every node must see RESULTS), with nodswarm on every node's PATH:
#
#   jid=$(sbatch --parsable --array=0-7 deploy/slurm/sweep.sbatch deploy/sweeps/compare.toml results)
#   sbatch --dependency=afterok:$jid --wrap \
#     'nodswarm sweep --merge results/part-* --out results/all --report'
#
# A task that was cut short (time limit, preemption) resumes where it stopped when
# resubmitted (`sbatch --array=3 ...`): finished runs are kept in its runs.csv.
#SBATCH --job-name=nodswarm-sweep
#SBATCH --cpus-per-task=8
#SBATCH --time=02:00:00
#SBATCH --output=nodswarm-sweep-%A_%a.log
set -euo pipefail
spec="${1:?usage: sweep.sbatch SPEC RESULTS_DIR}"
results="${2:?usage: sweep.sbatch SPEC RESULTS_DIR}"
: "${SLURM_ARRAY_TASK_ID:?submit as a job array: sbatch --array=0-(N-1) ...}"
: "${SLURM_ARRAY_TASK_COUNT:?submit as a job array: sbatch --array=0-(N-1) ...}"
# Arrays must start at 0 and have no gaps, so that the task ids are the parts 0 to N-1.
if [ "${SLURM_ARRAY_TASK_MIN:-0}" != 0 ] || \
   [ "${SLURM_ARRAY_TASK_MAX:-$((SLURM_ARRAY_TASK_COUNT - 1))}" != "$((SLURM_ARRAY_TASK_COUNT - 1))" ]; then
    echo "sweep.sbatch: the array must be 0-(N-1) without gaps" >&2
    exit 2
fi
exec nodswarm sweep "$spec" \
    --shard "$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT" \
    --out "$results/part-$SLURM_ARRAY_TASK_ID" \
    --jobs "${SLURM_CPUS_PER_TASK:-1}"
