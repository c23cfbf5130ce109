#!/usr/bin/env bash
# Submits a shearfarm campaign to Slurm and prints what it submitted and how to watch it.
#
# Usage: deploy/slurm/submit-campaign.sh [options] CAMPAIGN.toml
#   -w, --workers N        workers: array elements (pattern array) or tasks of het group 1 [4]
#   -p, --partition P      partition of every job [the cluster default]
#   -t, --time T           walltime of the worker jobs (and of the whole het job) [04:00:00]
#       --coord-time T     walltime of the coordinator job (pattern array) [2-00:00:00]
#   -c, --cpus N           CPUs per worker [8]
#       --mem-per-cpu M    memory per worker CPU, e.g. 1G [site default]
#       --throttle K       at most K array elements at once (pattern array) [all]
#       --pattern P        array: coordinator job + worker array (default); het: one het job
#   -r, --run-dir DIR      run directory on shared storage [$SCRATCH/shearfarm/NAME, else ./shearfarm-NAME]
#       --bin-dir DIR      directory of shearfarm-coordinator and shearfarm-worker [from $PATH]
#       --sbatch-arg ARG   extra argument for every sbatch call (repeatable), e.g. --account=x
#   -n, --dry-run          print the sbatch commands without submitting
#   -h, --help
# Submitting again with the same run directory resumes the campaign from its state (the
# campaign file must be unchanged; the copy in the run directory is the one used).
set -euo pipefail
HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)

usage() { sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed '$d; s/^# \{0,1\}//'; }
die() {
    echo "submit-campaign: $*" >&2
    exit 2
}

WORKERS=4 PARTITION="" TIME=04:00:00 COORD_TIME=2-00:00:00 CPUS=8 MEM_PER_CPU="" THROTTLE=""
PATTERN=array RUN_DIR="" BIN_DIR=${SHEARFARM_BIN_DIR:-} DRY=0 CAMPAIGN="" EXTRA=()
while (($#)); do
    case $1 in
        -w | --workers) WORKERS=$2; shift 2 ;;
        -p | --partition) PARTITION=$2; shift 2 ;;
        -t | --time) TIME=$2; shift 2 ;;
        --coord-time) COORD_TIME=$2; shift 2 ;;
        -c | --cpus) CPUS=$2; shift 2 ;;
        --mem-per-cpu) MEM_PER_CPU=$2; shift 2 ;;
        --throttle) THROTTLE=$2; shift 2 ;;
        --pattern) PATTERN=$2; shift 2 ;;
        -r | --run-dir) RUN_DIR=$2; shift 2 ;;
        --bin-dir) BIN_DIR=$2; shift 2 ;;
        --sbatch-arg) EXTRA+=("$2"); shift 2 ;;
        -n | --dry-run) DRY=1; shift ;;
        -h | --help) usage; exit 0 ;;
        -*) die "unknown option $1 (see --help)" ;;
        *) [[ -z $CAMPAIGN ]] || die "one campaign file only"; CAMPAIGN=$1; shift ;;
    esac
done
[[ -n $CAMPAIGN ]] || { usage >&2; exit 2; }
[[ -f $CAMPAIGN ]] || die "no campaign file $CAMPAIGN (make one: shearfarm-coordinator campaign --out DIR > campaign.toml)"
[[ $WORKERS =~ ^[1-9][0-9]*$ ]] || die "--workers must be a positive integer"
[[ $CPUS =~ ^[1-9][0-9]*$ ]] || die "--cpus must be a positive integer"
[[ $PATTERN == array || $PATTERN == het ]] || die "--pattern is array or het"

if [[ -n $BIN_DIR ]]; then
    BIN_DIR=$(cd "$BIN_DIR" && pwd)
    COORD=$BIN_DIR/shearfarm-coordinator
else
    COORD=$(command -v shearfarm-coordinator) || die "shearfarm-coordinator not on PATH (use --bin-dir)"
fi
[[ -x $COORD ]] || die "$COORD is not executable"

NAME=$(sed -n 's/^name[[:space:]]*=[[:space:]]*"\([^"]*\)".*/\1/p' "$CAMPAIGN" | head -n1)
NAME=${NAME:-campaign}
if [[ -z $RUN_DIR ]]; then
    if [[ -n ${SCRATCH:-} ]]; then RUN_DIR=$SCRATCH/shearfarm/$NAME; else RUN_DIR=$PWD/shearfarm-$NAME; fi
fi
if ((DRY)); then
    [[ $RUN_DIR == /* ]] || RUN_DIR=$PWD/$RUN_DIR
    echo "dry run: nothing is written or submitted"
else
    mkdir -p "$RUN_DIR/logs"
    RUN_DIR=$(cd "$RUN_DIR" && pwd)
fi
if ((DRY)); then
    :
elif [[ -f $RUN_DIR/campaign.toml ]]; then
    cmp -s "$CAMPAIGN" "$RUN_DIR/campaign.toml" ||
        die "$RUN_DIR/campaign.toml differs from $CAMPAIGN: a run directory belongs to one campaign (use another --run-dir)"
    echo "resuming the campaign in $RUN_DIR"
else
    cp "$CAMPAIGN" "$RUN_DIR/campaign.toml"
fi
if ((!DRY)) && [[ ! -s $RUN_DIR/token ]]; then
    (umask 077 && head -c 32 /dev/urandom | base64 > "$RUN_DIR/token")
fi

EXPORT="ALL,SHEARFARM_RUN_DIR=$RUN_DIR,SHEARFARM_DEPLOY=$HERE"
[[ -z $BIN_DIR ]] || EXPORT+=",SHEARFARM_BIN_DIR=$BIN_DIR"
COMMON=(--export="$EXPORT" "${EXTRA[@]}")
[[ -z $PARTITION ]] || COMMON+=(--partition="$PARTITION")
WORKER_RES=(--cpus-per-task="$CPUS")
[[ -z $MEM_PER_CPU ]] || WORKER_RES+=(--mem-per-cpu="$MEM_PER_CPU")

VERB=submitted
((!DRY)) || VERB="would submit"
run() {
    echo "+ $*" >&2
    if ((DRY)); then echo "DRY$RANDOM"; else "$@"; fi
}

if [[ $PATTERN == het ]]; then
    # Command-line het components (separated by ':') override the script's per component.
    COORD_OPTS=("${COMMON[@]}" --time="$TIME" --output="$RUN_DIR/logs/slurm-%j.out")
    WORK_OPTS=(--time="$TIME" --ntasks="$WORKERS" "${WORKER_RES[@]}")
    [[ -z $PARTITION ]] || WORK_OPTS+=(--partition="$PARTITION")
    JOB=$(run sbatch --parsable "${COORD_OPTS[@]}" : "${WORK_OPTS[@]}" "$HERE/farm-hetjob.sbatch")
    JOB=${JOB%%;*}
    ((DRY)) || echo "$JOB" >> "$RUN_DIR/jobs"
    echo "$VERB het job $JOB: coordinator (group 0) + $WORKERS workers × $CPUS CPUs (group 1)"
    WATCH="squeue -j $JOB"
else
    COORD_JOB=$(run sbatch --parsable "${COMMON[@]}" --time="$COORD_TIME" \
        --output="$RUN_DIR/logs/slurm-coordinator-%j.out" "$HERE/coordinator.sbatch")
    COORD_JOB=${COORD_JOB%%;*}
    ARRAY="1-$WORKERS"
    [[ -z $THROTTLE ]] || ARRAY+="%$THROTTLE"
    ARRAY_JOB=$(run sbatch --parsable "${COMMON[@]}" --time="$TIME" "${WORKER_RES[@]}" \
        --array="$ARRAY" --dependency="after:$COORD_JOB" \
        --output="$RUN_DIR/logs/slurm-worker-%A_%a.out" "$HERE/workers-array.sbatch")
    ARRAY_JOB=${ARRAY_JOB%%;*}
    if ((!DRY)); then
        echo "$COORD_JOB" >> "$RUN_DIR/jobs"
        echo "$ARRAY_JOB" >> "$RUN_DIR/worker-jobs"
    fi
    echo "$VERB coordinator job $COORD_JOB and worker array $ARRAY_JOB ($ARRAY, $CPUS CPUs each)"
    WATCH="squeue -j $COORD_JOB,$ARRAY_JOB"
fi
cat <<MSG
run directory: $RUN_DIR (state/, out/, logs/, coordinator.json, token)
watch:
  $WATCH
  $HERE/status.sh $RUN_DIR            # progress bar until the campaign finishes
  $HERE/status.sh $RUN_DIR jobs       # the job table (also: summary)
result: $RUN_DIR/out/summary.md and summary.json once the campaign finished
more workers later: sbatch --array=1-8 --export=$EXPORT $HERE/workers-array.sbatch
MSG
