# shellcheck shell=bash
# Helpers sourced by the shearfarm Slurm batch scripts (farm-hetjob.sbatch, coordinator.sbatch,
# workers-array.sbatch). Not a program: `source` it.
#
# The run directory ($SHEARFARM_RUN_DIR, on a file system every node sees) holds everything a
# resubmitted job needs to resume:
#   campaign.toml      the campaign (copied there by submit-campaign.sh)
#   token              the bearer token (mode 600)
#   state/             the coordinator's sled state: a resubmitted coordinator reopens it
#   out/               row files, summary.json, summary.md
#   coordinator.json   the address file: {"url", "epoch", "pid", "started"}, written atomically
#                      (temp + rename) by `serve --address-file`; workers read it (re-read on
#                      every reconnect), so a coordinator requeued onto another node is found
#   logs/              coordinator and worker logs
#
# Environment (all optional except SHEARFARM_RUN_DIR):
#   SHEARFARM_RUN_DIR      the run directory (required)
#   SHEARFARM_BIN_DIR      directory of shearfarm-coordinator / shearfarm-worker (else $PATH)
#   SHEARFARM_PORT         coordinator port (default 20000 + job id mod 20000)
#   SHEARFARM_LISTEN_HOST  address the coordinator binds (default 0.0.0.0)
#   SHEARFARM_ADVERTISE    HOST[:PORT] workers should use (default: the node's hostname)
#   SHEARFARM_METRICS_PORT Prometheus port (default coordinator port + 20000, else + 1; 0: off)
#   SHEARFARM_DRAIN_GRACE  seconds a worker may finish its job after SIGTERM (default 60)
#   SHEARFARM_THREADS      compute threads per worker (default: the CPUs Slurm gave the task)
#   SHEARFARM_WAIT_ADDR    seconds a worker waits for the address file (default 600); longer
#                          while the coordinator job is still queued (see sf_coordinator_queued)
#   SHEARFARM_GIVE_UP_AFTER seconds a worker process tolerates an unreachable coordinator
#                          (default 900; the array script then waits again if the coordinator
#                          job is still queued)
#   SHEARFARM_COORD_JOB    the coordinator's job id (default: the last line of $RUN/jobs)

sf_die() {
    echo "shearfarm: $*" >&2
    exit 2
}

sf_log() { echo "shearfarm[$(date -u +%H:%M:%S)]: $*" >&2; }

# Resolves the binaries and checks the run directory. Sets SF_RUN, SF_COORD, SF_WORKER,
# SF_ADDR_FILE, SF_TOKEN.
sf_init() {
    [[ -n ${SHEARFARM_RUN_DIR:-} ]] || sf_die "SHEARFARM_RUN_DIR is not set (submit with submit-campaign.sh)"
    SF_RUN=$SHEARFARM_RUN_DIR
    [[ -d $SF_RUN ]] || sf_die "run directory $SF_RUN does not exist"
    [[ -f $SF_RUN/campaign.toml ]] || sf_die "$SF_RUN/campaign.toml is missing"
    if [[ -n ${SHEARFARM_BIN_DIR:-} ]]; then
        SF_COORD=$SHEARFARM_BIN_DIR/shearfarm-coordinator
        SF_WORKER=$SHEARFARM_BIN_DIR/shearfarm-worker
    else
        SF_COORD=$(command -v shearfarm-coordinator) || sf_die "shearfarm-coordinator not on PATH (set SHEARFARM_BIN_DIR)"
        SF_WORKER=$(command -v shearfarm-worker) || sf_die "shearfarm-worker not on PATH (set SHEARFARM_BIN_DIR)"
    fi
    SF_ADDR_FILE=$SF_RUN/coordinator.json
    SF_TOKEN=$SF_RUN/token
    mkdir -p "$SF_RUN/logs" "$SF_RUN/out"
    if [[ ! -s $SF_TOKEN ]]; then
        (umask 077 && head -c 32 /dev/urandom | base64 > "$SF_TOKEN.tmp.$$" && mv "$SF_TOKEN.tmp.$$" "$SF_TOKEN")
    fi
}

# The coordinator port of this job: stable across requeues (same job id).
sf_port() {
    local id=${SLURM_HET_JOB_ID:-${SLURM_JOB_ID:-$$}}
    echo "${SHEARFARM_PORT:-$((20000 + id % 20000))}"
}

# True while this run's coordinator job is still in the Slurm queue (pending, e.g. after a
# requeue, or running). False when it is unknown, gone, or squeue is unavailable.
sf_coordinator_queued() {
    local id=${SHEARFARM_COORD_JOB:-} st
    if [[ -z $id && -f $SF_RUN/jobs ]]; then id=$(tail -n1 "$SF_RUN/jobs"); fi
    [[ -n $id ]] || return 1
    st=$(squeue -h -j "$id" -o %T 2> /dev/null | head -n1) || return 1
    [[ -n $st ]]
}

# True when the campaign already has its final summary (nothing left to do).
sf_finished() {
    [[ -f $SF_RUN/out/summary.json ]] && grep -q '"is_final": *true' "$SF_RUN/out/summary.json"
}

# The coordinator command line (an array in SF_SERVE_CMD) for this run.
sf_serve_cmd() {
    local port mport
    port=$(sf_port)
    mport=${SHEARFARM_METRICS_PORT:-$((port + 20000 <= 65535 ? port + 20000 : port + 1))}
    SF_SERVE_CMD=("$SF_COORD" serve
        --campaign "$SF_RUN/campaign.toml"
        --state "$SF_RUN/state"
        --out "$SF_RUN/out"
        --listen "${SHEARFARM_LISTEN_HOST:-0.0.0.0}:$port"
        --token-file "$SF_TOKEN"
        --address-file "$SF_ADDR_FILE"
        --port-fallback
        --exit-when-finished)
    # The host written into the address file (default: this node's hostname).
    if [[ -n ${SHEARFARM_ADVERTISE:-} ]]; then SF_SERVE_CMD+=(--advertise "$SHEARFARM_ADVERTISE"); fi
    if [[ $mport != 0 ]]; then
        SF_SERVE_CMD+=(--metrics-listen "${SHEARFARM_LISTEN_HOST:-0.0.0.0}:$mport")
    fi
}

# The worker command line (an array in SF_WORKER_CMD). The worker reads the coordinator's URL
# from the address file (again on every reconnect) and knows the job's end time from Slurm.
sf_worker_cmd() {
    SF_WORKER_CMD=("$SF_WORKER"
        --coordinator-file "$SF_ADDR_FILE"
        --token-file "$SF_TOKEN"
        --exit-when-idle
        --drain-grace "${SHEARFARM_DRAIN_GRACE:-60}"
        --give-up-after "${SHEARFARM_GIVE_UP_AFTER:-900}")
    local threads=${SHEARFARM_THREADS:-${SLURM_CPUS_PER_TASK:-}}
    if [[ -n $threads ]]; then SF_WORKER_CMD+=(--threads "$threads"); fi
}

# The URL in the address file (empty if there is none yet).
sf_addr_url() {
    [[ -f $SF_ADDR_FILE ]] || return 0
    sed -n 's/.*"url"[[:space:]]*:[[:space:]]*"\([^"]*\)".*/\1/p' "$SF_ADDR_FILE" | head -n1
}

# Waits (at most $1 seconds) until the address file exists and names a coordinator that
# reports SERVING; prints its URL. Returns 1 on timeout or when the campaign finished meanwhile.
sf_wait_coordinator() {
    local limit=$1 t0=$SECONDS url
    while ((SECONDS - t0 < limit)); do
        if sf_finished; then return 1; fi
        url=$(sf_addr_url)
        if [[ -n $url ]] && "$SF_COORD" health --addr "$url" --wait 10s > /dev/null 2>&1; then
            echo "$url"
            return 0
        fi
        sleep 3
    done
    return 1
}

# Waits for the background process $1 and returns its exit status, also when trapped signals
# interrupt `wait` (which then returns > 128 while the process keeps running).
sf_wait_pid() {
    local pid=$1 rc again
    while true; do
        rc=0
        wait "$pid" || rc=$?
        if kill -0 "$pid" 2>/dev/null; then continue; fi
        if ((rc > 128)); then
            again=0
            wait "$pid" 2>/dev/null || again=$?
            if ((again != 127)); then rc=$again; fi
        fi
        return "$rc"
    done
}

# Runs "$@" in the background and waits for it; the first SIGTERM to this shell is forwarded
# (Slurm's `--signal=B:TERM@secs` reaches only the batch shell) and sets SF_GOT_TERM=1; later
# ones are ignored (the program drains on the first; a second would make it exit at once).
# Returns the program's exit status.
sf_run_forwarding_term() {
    SF_GOT_TERM=0
    "$@" &
    local pid=$! rc=0
    # shellcheck disable=SC2064
    trap "SF_GOT_TERM=1; sf_log 'SIGTERM: forwarding to pid $pid'; kill -TERM $pid 2>/dev/null || true; trap : TERM" TERM
    sf_wait_pid "$pid" || rc=$?
    trap - TERM
    return "$rc"
}
