#!/bin/bash
# Pattern (b), part 1: the long-lived coordinator job. Submit it with submit-campaign.sh (which
# also submits the worker array with --dependency=after:THIS_JOB), or by hand:
#   sbatch --export=ALL,SHEARFARM_RUN_DIR=/scratch/me/run1,SHEARFARM_DEPLOY=$PWD/deploy/slurm \
#          deploy/slurm/coordinator.sbatch
# The state lives in $SHEARFARM_RUN_DIR/state on shared storage: a requeued or resubmitted job
# reopens it and resumes the campaign; the address file gets a new epoch and workers follow it.
#SBATCH --job-name=shearfarm-coord
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=2
#SBATCH --mem-per-cpu=4G
#SBATCH --time=2-00:00:00
#SBATCH --requeue
#SBATCH --signal=B:TERM@120
#SBATCH --open-mode=append
set -euo pipefail
# shellcheck source=deploy/slurm/lib.sh
source "${SHEARFARM_DEPLOY:-${SLURM_SUBMIT_DIR:-.}/deploy/slurm}/lib.sh"
sf_init

cancel_workers() {
    # The worker jobs submitted for this run (one id per line, written by submit-campaign.sh):
    # pending elements would otherwise start after the campaign finished, only to exit.
    if [[ -f $SF_RUN/worker-jobs ]]; then
        while read -r id; do
            [[ -n $id ]] && scancel --state=PENDING "$id" 2>/dev/null || true
        done < "$SF_RUN/worker-jobs"
    fi
}

if sf_finished; then
    sf_log "campaign already finished ($SF_RUN/out/summary.json); nothing to serve"
    cancel_workers
    exit 0
fi
sf_serve_cmd
sf_log "coordinator job ${SLURM_JOB_ID:-?} (restart ${SLURM_RESTART_COUNT:-0}) on $(hostname), port $(sf_port), state $SF_RUN/state"
rc=0
sf_run_forwarding_term "${SF_SERVE_CMD[@]}" 2>> "$SF_RUN/logs/coordinator-${SLURM_JOB_ID:-local}.log" || rc=$?

if sf_finished; then
    sf_log "campaign finished: $SF_RUN/out/summary.md"
    cancel_workers
    exit 0
fi
if ((SF_GOT_TERM)) && [[ ${SHEARFARM_SELF_REQUEUE:-1} == 1 && -n ${SLURM_JOB_ID:-} ]]; then
    # Stopped by the walltime warning (or a preemption) before the campaign finished: go back
    # to the queue; the next start resumes from the same state directory.
    sf_log "stopped before the campaign finished (exit $rc): requeueing job $SLURM_JOB_ID"
    scontrol requeue "$SLURM_JOB_ID" || sf_log "scontrol requeue failed; resubmit this script to resume"
    exit 0
fi
sf_log "coordinator exited with status $rc before the campaign finished; see $SF_RUN/logs"
exit "$rc"
