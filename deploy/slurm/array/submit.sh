#!/usr/bin/env bash
# Submits a campaign in batch-native mode: a job array with one element per job of the campaign
# (no coordinator, no port, no token) and a finalize job that runs once every element has ended.
#
# Usage: deploy/slurm/array/submit.sh [options] CAMPAIGN.toml
#   -p, --partition P      partition of every job [the cluster default]
#   -t, --time T           walltime of one element (one job of the campaign) [01:00:00]
#   -c, --cpus N           CPUs per element [4]
#       --mem-per-cpu M    memory per CPU, e.g. 1G [1G]
#       --throttle K       at most K elements running at once (`--array=0-N%K`) [all]
#       --indices LIST     submit only these job indices, e.g. 3,7,9-10 (rerun; from finalize)
#   -r, --run-dir DIR      run directory on shared storage [$SCRATCH/shearfarm/NAME, else ./shearfarm-NAME]
#       --bin-dir DIR      directory of shearfarm-coordinator and shearfarm-worker [from $PATH]
#       --sbatch-arg ARG   extra argument for every sbatch call (repeatable), e.g. --account=x
#   -n, --dry-run          print the sbatch commands without submitting
#   -h, --help
# The run directory holds campaign.toml (a copy; a run directory belongs to one campaign),
# out/rows/ (one row file per job), out/summary.json, summary.md, campaign.json, and logs/.
# Submitting again with the same run directory reruns only what is needed: elements whose
# row file is committed and verified exit at once.
set -euo pipefail
HERE=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)

usage() { sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed '$d; s/^# \{0,1\}//'; }
die() {
    echo "submit(array): $*" >&2
    exit 2
}

PARTITION="" TIME=01:00:00 CPUS=4 MEM_PER_CPU=1G THROTTLE="" INDICES="" RUN_DIR=""
BIN_DIR=${SHEARFARM_BIN_DIR:-} DRY=0 CAMPAIGN="" EXTRA=()
while (($#)); do
    case $1 in
        -p | --partition) PARTITION=$2; shift 2 ;;
        -t | --time) TIME=$2; shift 2 ;;
        -c | --cpus) CPUS=$2; shift 2 ;;
        --mem-per-cpu) MEM_PER_CPU=$2; shift 2 ;;
        --throttle) THROTTLE=$2; shift 2 ;;
        --indices) INDICES=$2; shift 2 ;;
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
[[ $CPUS =~ ^[1-9][0-9]*$ ]] || die "--cpus must be a positive integer"
[[ -z $THROTTLE || $THROTTLE =~ ^[1-9][0-9]*$ ]] || die "--throttle must be a positive integer"
[[ -z $INDICES || $INDICES =~ ^[0-9]+(-[0-9]+)?(,[0-9]+(-[0-9]+)?)*$ ]] || die "--indices takes a list like 3,7,9-10"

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
    SRC=$CAMPAIGN
else
    mkdir -p "$RUN_DIR/logs"
    RUN_DIR=$(cd "$RUN_DIR" && pwd)
    if [[ -f $RUN_DIR/campaign.toml ]]; then
        cmp -s "$CAMPAIGN" "$RUN_DIR/campaign.toml" ||
            die "$RUN_DIR/campaign.toml differs from $CAMPAIGN: a run directory belongs to one campaign (use another --run-dir)"
    else
        cp "$CAMPAIGN" "$RUN_DIR/campaign.toml.tmp.$$" && mv "$RUN_DIR/campaign.toml.tmp.$$" "$RUN_DIR/campaign.toml"
    fi
    SRC=$RUN_DIR/campaign.toml
fi
# The job list: validates the campaign, prepares out/ (rows/, a copy of the campaign for
# `status --out`), and gives the array range 0-N.
if ((DRY)); then
    RANGE=$("$COORD" plan --campaign "$SRC" --array-only) || die "plan failed: the campaign file is not valid"
else
    RANGE=$("$COORD" plan --campaign "$SRC" --out "$RUN_DIR/out" --array-only) || die "plan failed: the campaign file is not valid"
fi
LAST=${RANGE#0-}
JOBS=$((LAST + 1))

# Sites cap the array size (MaxArraySize, default 1001: indices 0-1000): submit in chunks,
# each with SHEARFARM_INDEX_OFFSET so that element i of a chunk runs job OFFSET + i.
MAX_ARRAY=$(scontrol show config 2> /dev/null | sed -n 's/^MaxArraySize *= *\([0-9]*\).*/\1/p' | head -n1)
MAX_ARRAY=${MAX_ARRAY:-1001}
CHUNK=$MAX_ARRAY

EXPORT="ALL,SHEARFARM_RUN_DIR=$RUN_DIR,SHEARFARM_BIN_DIR=$BIN_DIR"
COMMON=(--parsable)
[[ -n $PARTITION ]] && COMMON+=(--partition "$PARTITION")
COMMON+=("${EXTRA[@]}")
K=${THROTTLE:+%$THROTTLE}

submit() {
    if ((DRY)); then
        { printf 'sbatch'; printf ' %q' "$@"; echo; } >&2
        echo "DRY$RANDOM"
    else
        sbatch "$@"
    fi
}

# Chunks: (offset, element list) pairs covering the wanted indices.
CHUNKS=()
if [[ -z $INDICES ]]; then
    for ((off = 0; off < JOBS; off += CHUNK)); do
        end=$((off + CHUNK - 1 < LAST ? off + CHUNK - 1 : LAST))
        CHUNKS+=("$off:0-$((end - off))")
    done
else
    ((LAST < CHUNK)) || die "--indices needs all indices in one array (MaxArraySize $MAX_ARRAY < $JOBS jobs); submit by hand with SHEARFARM_INDEX_OFFSET"
    IFS=, read -r -a parts <<< "$INDICES"
    for p in "${parts[@]}"; do
        hi=${p#*-}
        ((hi <= LAST)) || die "--indices: $hi is past the last job index $LAST"
    done
    CHUNKS+=("0:$INDICES")
fi

ARRAY_IDS=()
for c in "${CHUNKS[@]}"; do
    off=${c%%:*}
    list=${c#*:}
    id=$(submit "${COMMON[@]}" --export="$EXPORT,SHEARFARM_INDEX_OFFSET=$off" \
        --array="$list$K" --cpus-per-task "$CPUS" --mem-per-cpu "$MEM_PER_CPU" --time "$TIME" \
        --output="$RUN_DIR/logs/slurm-%A_%a.out" "$HERE/run-job.sbatch" | tail -n1) || die "sbatch (array) failed"
    ARRAY_IDS+=("${id%%;*}")
done
DEP=$(IFS=:; echo "${ARRAY_IDS[*]}")
FIN=$(submit "${COMMON[@]}" --export="$EXPORT" --dependency="afterany:$DEP" --output="$RUN_DIR/logs/slurm-finalize-%j.out" \
    "$HERE/finalize.sbatch" | tail -n1) || die "sbatch (finalize) failed"
FIN=${FIN%%;*}
if ((!DRY)); then
    printf '%s\n' "${ARRAY_IDS[@]}" > "$RUN_DIR/array-jobs"
    echo "$FIN" > "$RUN_DIR/finalize-job"
fi
cat << EOF
submitted $JOBS job(s) of campaign $NAME as array job(s) ${ARRAY_IDS[*]}${THROTTLE:+ (at most $THROTTLE at once)}, finalize job $FIN (afterany)
run directory: $RUN_DIR
watch:   $COORD status --out $RUN_DIR/out
         squeue -j $DEP,$FIN
result:  $RUN_DIR/out/summary.json and summary.md once job $FIN has run (exit 3: rerun the jobs it lists)
EOF
