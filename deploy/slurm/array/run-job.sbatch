#!/bin/bash
# Batch-native mode: one array element = one job of the campaign, no coordinator, no port, no
# state but the row files. submit.sh submits it as
#   sbatch --array=0-N%K run-job.sbatch            (N + 1 = `shearfarm-coordinator plan --array-only`)
# Element i runs `shearfarm-worker run-job --index $((SHEARFARM_INDEX_OFFSET + i))`, which computes
# job i exactly as a leased job is computed and commits DIR/out/rows/job-<region>-<r>.rows
# atomically (temporary file, fsync, rename, directory fsync). The element may be preempted,
# killed or requeued at any moment: a killed run leaves only a `.tmp-` file, which no reader
# lists and the next run of the same element removes; a requeued element whose file is already
# committed and verified exits 0 at once.
#
# --requeue: Slurm puts the element back in the queue on preemption (PreemptMode=REQUEUE) or
# node failure instead of failing it; `scontrol requeue JOB_i` does the same by hand.
#
# Environment: SHEARFARM_RUN_DIR (required; holds campaign.toml and out/), SHEARFARM_BIN_DIR
# (else $PATH), SHEARFARM_INDEX_OFFSET (added to the array index: arrays larger than the site's
# MaxArraySize are submitted in chunks), SHEARFARM_THREADS (default: the CPUs of the element).
#SBATCH --job-name=shearfarm-job
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=4
#SBATCH --mem-per-cpu=1G
#SBATCH --time=01:00:00
#SBATCH --requeue
#SBATCH --open-mode=append
set -euo pipefail
: "${SHEARFARM_RUN_DIR:?SHEARFARM_RUN_DIR is not set (submit with deploy/slurm/array/submit.sh)}"
RUN=$SHEARFARM_RUN_DIR
if [[ -n ${SHEARFARM_BIN_DIR:-} ]]; then
    WORKER=$SHEARFARM_BIN_DIR/shearfarm-worker
else
    WORKER=$(command -v shearfarm-worker) || { echo "shearfarm-worker not on PATH (set SHEARFARM_BIN_DIR)" >&2; exit 2; }
fi
[[ -n ${SLURM_ARRAY_TASK_ID:-} ]] || { echo "not an array element (submit with --array=0-N)" >&2; exit 2; }
INDEX=$((${SHEARFARM_INDEX_OFFSET:-0} + SLURM_ARRAY_TASK_ID))
THREADS=${SHEARFARM_THREADS:-${SLURM_CPUS_PER_TASK:-1}}
mkdir -p "$RUN/logs"
echo "shearfarm[$(date -u +%H:%M:%S)]: job index $INDEX (element ${SLURM_ARRAY_JOB_ID:-?}_${SLURM_ARRAY_TASK_ID}, restart ${SLURM_RESTART_COUNT:-0}) on $(hostname), $THREADS threads" >&2
exec "$WORKER" run-job --campaign "$RUN/campaign.toml" --out "$RUN/out" --index "$INDEX" \
    --threads "$THREADS" 2>> "$RUN/logs/job-$INDEX.log"
