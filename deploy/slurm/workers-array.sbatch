#!/bin/bash
# Pattern (b), part 2: a worker job array attached to the coordinator job. submit-campaign.sh
# submits it as
#   sbatch --array=1-N%K --dependency=after:COORD_JOB workers-array.sbatch
# (`after:` = start once the coordinator job has begun). Each element is one worker process on
# --cpus-per-task CPUs. Elements may be preempted and requeued at any time: workers are stateless.
#
# Signals: `--signal=TERM@120` goes to the job *steps* (the worker), as do preemption and
# `scancel --signal=TERM`; the worker then stops leasing, finishes or hands back its job without
# charge and exits 0, so the element ends COMPLETED, never FAILED. The batch shell only notes it.
#SBATCH --job-name=shearfarm-worker
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=8
#SBATCH --mem-per-cpu=1G
#SBATCH --time=04:00:00
#SBATCH --requeue
#SBATCH --signal=TERM@120
#SBATCH --open-mode=append
set -euo pipefail
# shellcheck source=deploy/slurm/lib.sh
source "${SHEARFARM_DEPLOY:-${SLURM_SUBMIT_DIR:-.}/deploy/slurm}/lib.sh"
sf_init
ME=${SLURM_ARRAY_JOB_ID:-${SLURM_JOB_ID:-local}}_${SLURM_ARRAY_TASK_ID:-0}

if sf_finished; then
    sf_log "campaign already finished; worker $ME has nothing to do"
    exit 0
fi
# A coordinator requeued by Slurm (walltime, preemption, node failure) may wait in the queue
# longer than a worker's --give-up-after: a worker that gave up (exit 3), or an element that
# found no serving coordinator, waits on the address file again for as long as the
# coordinator job is still in the queue (sf_coordinator_queued), within this element's own
# walltime. Without a coordinator job in the queue it ends with an error, as before.
WAIT=${SHEARFARM_WAIT_ADDR:-600}
trap 'sf_log "SIGTERM reached the batch shell (the worker step is signalled by Slurm itself)"; SF_GOT_TERM=1' TERM
SF_GOT_TERM=0
while true; do
    if ! url=$(sf_wait_coordinator "$WAIT"); then
        if sf_finished; then exit 0; fi
        if ((!SF_GOT_TERM)) && sf_coordinator_queued; then
            sf_log "worker $ME: no serving coordinator after $WAIT s, but its job is still queued: waiting on"
            continue
        fi
        sf_die "no serving coordinator in $SF_ADDR_FILE after $WAIT s (and no coordinator job in the queue)"
    fi
    sf_worker_cmd
    sf_log "worker $ME (restart ${SLURM_RESTART_COUNT:-0}) on $(hostname) -> $url"
    srun --ntasks=1 --kill-on-bad-exit=1 "${SF_WORKER_CMD[@]}" 2>> "$SF_RUN/logs/worker-$ME.log" &
    rc=0
    sf_wait_pid $! || rc=$?
    sf_log "worker $ME exited with status $rc"
    if ((rc == 3)) && ((!SF_GOT_TERM)) && ! sf_finished && sf_coordinator_queued; then
        sf_log "worker $ME gave up on an unreachable coordinator whose job is still queued: waiting for it again"
        continue
    fi
    exit "$rc"
done
