#!/bin/bash
# Pattern (a): one heterogeneous job. Het group 0 runs the coordinator, het group 1 the workers
# (one per task); both share the walltime. Submit with
#   deploy/slurm/submit-campaign.sh --pattern het campaign.toml
# or by hand (the run directory must hold campaign.toml):
#   sbatch --export=ALL,SHEARFARM_RUN_DIR=/scratch/me/run1,SHEARFARM_DEPLOY=$PWD/deploy/slurm \
#          deploy/slurm/farm-hetjob.sbatch
# Resubmitting the same script with the same run directory resumes the campaign.
#SBATCH --job-name=shearfarm
#SBATCH --time=12:00:00
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --ntasks=1 --cpus-per-task=2 --mem-per-cpu=4G
#SBATCH hetjob
#SBATCH --time=12:00:00
#SBATCH --ntasks=4 --cpus-per-task=16 --mem-per-cpu=1G
set -euo pipefail
# shellcheck source=deploy/slurm/lib.sh
source "${SHEARFARM_DEPLOY:-${SLURM_SUBMIT_DIR:-.}/deploy/slurm}/lib.sh"
sf_init
JOB=${SLURM_HET_JOB_ID:-${SLURM_JOB_ID:-local}}

if sf_finished; then
    sf_log "campaign already finished ($SF_RUN/out/summary.json)"
    exit 0
fi
sf_serve_cmd
sf_log "het job $JOB (restart ${SLURM_RESTART_COUNT:-0}): coordinator on ${SLURM_JOB_NODELIST_HET_GROUP_0:-?}, workers on ${SLURM_JOB_NODELIST_HET_GROUP_1:-?}"
srun --het-group=0 --ntasks=1 --kill-on-bad-exit=1 "${SF_SERVE_CMD[@]}" \
    2>> "$SF_RUN/logs/coordinator-$JOB.log" &
COORD_STEP=$!
if ! url=$(sf_wait_coordinator "${SHEARFARM_WAIT_ADDR:-300}"); then
    if sf_finished; then exit 0; fi
    kill -TERM "$COORD_STEP" 2>/dev/null || true
    sf_die "the coordinator did not become SERVING; see $SF_RUN/logs/coordinator-$JOB.log"
fi

# The batch shell's SLURM_CPUS_PER_TASK is group 0's; the workers get group 1's.
SHEARFARM_THREADS=${SHEARFARM_THREADS:-${SLURM_CPUS_PER_TASK_HET_GROUP_1:-}}
sf_worker_cmd
sf_log "coordinator $url is serving; starting the workers"
# --signal=TERM@120 on the worker step only: workers stop leasing and hand back their jobs
# two minutes before the walltime while the coordinator keeps running to the end.
srun --het-group=1 --signal=TERM@120 --kill-on-bad-exit=0 "${SF_WORKER_CMD[@]}" \
    2>> "$SF_RUN/logs/workers-$JOB.log" &
WORK_STEP=$!
trap 'sf_log "SIGTERM reached the batch shell (the steps are signalled by Slurm itself)"' TERM

rc=0
sf_wait_pid "$COORD_STEP" || rc=$?
sf_log "coordinator step exited with status $rc"
wrc=0
sf_wait_pid "$WORK_STEP" || wrc=$?
sf_log "worker step exited with status $wrc"
if sf_finished; then
    sf_log "campaign finished: $SF_RUN/out/summary.md"
    exit 0
fi
sf_log "stopped before the campaign finished; resubmit this script with the same SHEARFARM_RUN_DIR to resume"
exit $((rc ? rc : 1))
