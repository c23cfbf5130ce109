#!/usr/bin/env bash
# The real Slurm test: a private Slurm cluster on this machine (munged, slurmctld and three
# `slurmd -N` virtual nodes, loopback only, their own ports, spool directories and pid files),
# then a tiny campaign through pattern (a) (het job) and pattern (b) (coordinator job + worker
# array, one worker preempted mid-job with `scancel --signal=TERM`), each checked through its
# summary.json (jobs_done = jobs_total, jobs_failed = 0) and the Slurm job states, then a resubmitted
# coordinator that resumes the finished campaign from its state, then the batch-native mode
# (deploy/slurm/array: one run-job element per job, one requeued mid-job, a dependent
# finalize) whose summary.json, summary.md and campaign.json must equal pattern (a)'s byte for
# byte.
#
# Needs root (the daemons run as root) and the Debian packages slurm-wlm and munge (installed
# with apt-get when missing). Where it cannot run it prints "SKIP: ..." and exits 0.
# Run by .ci/run after the README's test command; by hand: sudo deploy/slurm/test/slurm-e2e.sh
#
# Env: BIN_DIR (binaries to test; default: `cargo build` of the dev profile, target/debug),
#      KEEP=1 (keep the temporary directory), SF_E2E_TIMEOUT (seconds per campaign, default 600),
#      SHEARFARM_SLURM_E2E=0 (skip).
set -euo pipefail
REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/../../.." && pwd)
DEPLOY=$REPO/deploy/slurm
TIMEOUT=${SF_E2E_TIMEOUT:-600}

skip() {
    echo "SKIP: slurm-e2e: $*"
    exit 0
}
say() { echo "slurm-e2e[$(date -u +%H:%M:%S)]: $*"; }

[[ ${SHEARFARM_SLURM_E2E:-1} != 0 ]] || skip "disabled by SHEARFARM_SLURM_E2E=0"
[[ $(id -u) == 0 ]] || skip "needs root to run slurmctld/slurmd/munged (run it with sudo)"
if ! command -v slurmctld > /dev/null || ! command -v slurmd > /dev/null || ! command -v munged > /dev/null; then
    command -v apt-get > /dev/null || skip "slurm-wlm/munge are not installed and there is no apt-get"
    say "installing slurm-wlm and munge from the Debian packages"
    if ! DEBIAN_FRONTEND=noninteractive timeout 900 apt-get install -y -q slurm-wlm munge > /tmp/slurm-e2e-apt.$$.log 2>&1; then
        tail -n 20 /tmp/slurm-e2e-apt.$$.log
        rm -f /tmp/slurm-e2e-apt.$$.log
        skip "apt-get install slurm-wlm munge failed (no network or no package)"
    fi
    rm -f /tmp/slurm-e2e-apt.$$.log
fi
for c in slurmctld slurmd munged sbatch squeue scontrol scancel sinfo; do
    command -v "$c" > /dev/null || skip "$c missing after installing slurm-wlm and munge"
done

# --- the binaries under test -------------------------------------------------------------
if [[ -z ${BIN_DIR:-} ]]; then
    say "building the coordinator and worker (dev profile)"
    (cd "$REPO" && timeout 1800 cargo build -q -p shearfarm-coordinator -p shearfarm-worker)
    BIN_DIR=$REPO/target/debug
fi
BIN_DIR=$(cd "$BIN_DIR" && pwd)
for b in shearfarm-coordinator shearfarm-worker; do
    [[ -x $BIN_DIR/$b ]] || { echo "FAIL: $BIN_DIR/$b missing"; exit 1; }
done

# --- temporary cluster ------------------------------------------------------------------
T=$(mktemp -d /tmp/sf-slurm-e2e.XXXXXX)
chmod 755 "$T"
mkdir -p "$T/munge" "$T/ctld" "$T/log" "$T/spool" "$T/runs"
chmod 700 "$T/munge"
HOST=$(hostname -s)
NODES=(sfn1 sfn2 sfn3)
export SLURM_CONF=$T/slurm.conf
# Keep the jobs' Slurm environment ours only.
unset SLURM_JOB_ID SLURM_JOBID SBATCH_PARTITION SLURM_PARTITION SBATCH_ACCOUNT SLURM_ACCOUNT

free_port_base() {
    # A block of 16 free TCP ports on loopback: slurmctld, slurmd x 3, coordinators.
    local base p busy
    for base in $(seq 27100 20 27900) $(seq 37100 20 37900); do
        busy=0
        for p in $(seq "$base" $((base + 15))); do
            if (exec 3<> "/dev/tcp/127.0.0.1/$p") 2> /dev/null; then busy=1; break; fi
        done
        ((busy)) || { echo "$base"; return 0; }
    done
    return 1
}
BASE=$(free_port_base) || skip "no free port block on 127.0.0.1"
CTLD_PORT=$BASE

DAEMON_PIDFILES=()
FAILED=0
dump_logs() {
    echo "----- logs ($T) -----"
    for f in "$T"/log/*.log "$T"/runs/*/logs/* "$T"/munge/munged.log; do
        [[ -f $f ]] || continue
        echo "===== $f (last 60 lines)"
        tail -n 60 "$f" | sed 's/\x1b\[[0-9;]*m//g'
    done
    squeue -a -o '%.18i %.9P %.20j %.8T %.10M %R' 2> /dev/null || true
}
cleanup() {
    local rc=$?
    set +e
    if ((rc != 0 || FAILED)); then dump_logs; fi
    if [[ -f $T/slurmctld.pid ]]; then
        timeout 20 scancel --full --signal=KILL --user=root > /dev/null 2>&1
        timeout 20 scancel --user=root > /dev/null 2>&1
        for _ in $(seq 1 30); do
            [[ -z $(timeout 5 squeue -h -o %i 2> /dev/null) ]] && break
            sleep 1
        done
        # Job processes slurmd still knows about (all jobs were cancelled above).
        timeout 5 scontrol listpids 2> /dev/null | awk 'NR > 1 && $1 ~ /^[0-9]+$/ {print $1}' |
            while read -r p; do kill -KILL "$p" 2> /dev/null; done
    fi
    # The daemons this script started, by pid: slurmd first, then slurmctld, then munged.
    local f p
    for f in "${DAEMON_PIDFILES[@]}"; do
        [[ -f $f ]] || continue
        p=$(cat "$f")
        [[ -n $p ]] && kill -TERM "$p" 2> /dev/null
        for _ in $(seq 1 50); do kill -0 "$p" 2> /dev/null || break; sleep 0.2; done
        kill -0 "$p" 2> /dev/null && kill -KILL "$p" 2> /dev/null
    done
    if [[ ${KEEP:-0} == 1 ]]; then echo "kept $T"; else rm -rf "$T"; fi
    exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

fail() {
    FAILED=1
    echo "FAIL: slurm-e2e: $*"
    exit 1
}

# Waits until "$2..." succeeds, at most $1 seconds.
wait_for() {
    local limit=$1 t0=$SECONDS
    shift
    while ((SECONDS - t0 < limit)); do
        if "$@"; then return 0; fi
        sleep 1
    done
    return 1
}

# munge with its own key, socket and pid file.
dd if=/dev/urandom of="$T/munge/munge.key" bs=1024 count=1 status=none
chmod 400 "$T/munge/munge.key"
DAEMON_PIDFILES=("$T/munge/munged.pid")
munged -f --key-file="$T/munge/munge.key" --socket="$T/munge/munge.sock" \
    --pid-file="$T/munge/munged.pid" --log-file="$T/munge/munged.log" \
    --seed-file="$T/munge/munged.seed" || fail "munged did not start"
wait_for 20 test -S "$T/munge/munge.sock" || fail "munged socket missing"

{
    cat << CONF
ClusterName=sfe2e
SlurmctldHost=$HOST(127.0.0.1)
SlurmctldPort=$CTLD_PORT
SlurmdPort=$((BASE + 1))
AuthType=auth/munge
AuthInfo=socket=$T/munge/munge.sock
CredType=cred/munge
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$T/ctld
SlurmdSpoolDir=$T/spool/%n
SlurmctldPidFile=$T/slurmctld.pid
SlurmdPidFile=$T/slurmd-%n.pid
SlurmctldLogFile=$T/log/slurmctld.log
SlurmdLogFile=$T/log/slurmd-%n.log
SlurmctldDebug=info
SlurmdDebug=info
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
MpiDefault=none
ReturnToService=2
SlurmdParameters=config_overrides
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
JobAcctGatherType=jobacct_gather/none
MinJobAge=3600
KillWait=30
InactiveLimit=0
SlurmctldTimeout=30
SlurmdTimeout=60
MaxJobCount=1000
CONF
    i=2
    for n in "${NODES[@]}"; do
        echo "NodeName=$n NodeHostname=$HOST NodeAddr=127.0.0.1 Port=$((BASE + i)) CPUs=4 RealMemory=64000 State=UNKNOWN"
        i=$((i + 1))
    done
    echo "PartitionName=e2e Nodes=$(IFS=,; echo "${NODES[*]}") Default=YES MaxTime=INFINITE State=UP"
} > "$SLURM_CONF"

say "starting slurmctld on 127.0.0.1:$CTLD_PORT and slurmd ${NODES[*]} (ports $((BASE + 2))-$((BASE + 1 + ${#NODES[@]})))"
DAEMON_PIDFILES=("$T/slurmctld.pid" "${DAEMON_PIDFILES[@]}")
slurmctld -f "$SLURM_CONF" -i || fail "slurmctld did not start"
wait_for 30 scontrol ping > /dev/null 2>&1 || fail "slurmctld does not answer"
for n in "${NODES[@]}"; do
    mkdir -p "$T/spool/$n"
    DAEMON_PIDFILES=("$T/slurmd-$n.pid" "${DAEMON_PIDFILES[@]}")
    slurmd -f "$SLURM_CONF" -N "$n" || fail "slurmd -N $n did not start"
done
nodes_idle() { [[ $(sinfo -h -N -t idle -o %N 2> /dev/null | sort -u | wc -l) -ge ${#NODES[@]} ]]; }
wait_for 60 nodes_idle || { sinfo -N -l; fail "the nodes did not become idle"; }
say "cluster up: $(sinfo -h -o '%P %D %t %N' | tr '\n' ' ')"

# --- the campaign -------------------------------------------------------------------------
# 2 regions x 4 realisations = 8 jobs of 250 objects: a few seconds each, long enough to
# preempt a worker in the middle of one.
make_campaign() {
    "$BIN_DIR/shearfarm-coordinator" campaign --regions 2 --objects-per-region 250 --out "$T/unused" |
        sed -e 's/^name = .*/name = "slurm-e2e"/' \
            -e 's/^bootstrap_replicates = .*/bootstrap_replicates = 50/' \
            -e 's/^ttl_s = .*/ttl_s = 15.0/' \
            -e 's/^heartbeat_s = .*/heartbeat_s = 2.0/' \
            -e 's/^restart_grace_s = .*/restart_grace_s = 5.0/' > "$1"
    grep -q '^ttl_s = 15.0' "$1" || fail "campaign template changed: cannot set the lease TTL"
}
make_campaign "$T/campaign.toml"

# The deploy scripts need the batch CLI (health, --address-file, --metrics-listen,
# --coordinator-file): binaries without it are an error, not something to work around.
SUBMIT_BIN=$BIN_DIR
if ! "$BIN_DIR/shearfarm-coordinator" serve --help | grep -q -- --address-file ||
    ! "$BIN_DIR/shearfarm-worker" --help | grep -q -- --coordinator-file ||
    ! "$BIN_DIR/shearfarm-coordinator" health --help > /dev/null 2>&1; then
    fail "the binaries in $BIN_DIR lack health/--address-file/--coordinator-file"
fi
export SHEARFARM_LISTEN_HOST=127.0.0.1

# summary.json of run $1 is final and every variant has jobs_done = jobs_total = 8 and
# jobs_failed = 0 (summary.json has one "key": value per line).
check_summary() {
    local f=$1/out/summary.json n
    [[ -f $f ]] || fail "$f missing"
    grep -q '"is_final": true' "$f" || fail "$f is not final"
    n=$(grep -c '"jobs_total":' "$f")
    ((n >= 1)) || fail "$f has no variants"
    [[ $(grep -c '"jobs_total": 8,' "$f") == "$n" ]] || fail "$f: jobs_total is not 8: $(grep '"jobs_' "$f" | tr -d ' \n')"
    [[ $(grep -c '"jobs_done": 8,' "$f") == "$n" ]] || fail "$f: jobs_done != jobs_total: $(grep '"jobs_' "$f" | tr -d ' \n')"
    [[ $(grep -c '"jobs_failed": 0,' "$f") == "$n" ]] || fail "$f: failed jobs: $(grep '"jobs_' "$f" | tr -d ' \n')"
    [[ $(grep -c '"n_objects": 500,' "$f") == "$n" ]] || fail "$f: n_objects is not 2 x 250"
    if grep -E '"(m1|m2|c1|c2)": null' "$f"; then fail "$f: an estimate is missing"; fi
    say "summary ok: $n variant(s), 8/8 jobs, 0 failed, $(grep -m1 '"m1":' "$f" | tr -d ' ,')"
}

# The Slurm state of a job (array element / het component), "" once gone.
job_state() { scontrol show job "$1" 2> /dev/null | sed -n 's/.*JobState=\([A-Z_]*\).*/\1/p' | head -n1; }
all_done() {
    local id st
    for id in "$@"; do
        st=$(squeue -h -j "$id" -o %T 2> /dev/null | head -n1)
        [[ -z $st ]] || return 1
    done
}
# Every job record in `scontrol show job $1` (all elements/components) ended COMPLETED.
all_completed() {
    local states
    states=$(scontrol show job "$1" 2> /dev/null | sed -n 's/.*JobState=\([A-Z_]*\).*/\1/p' | sort | uniq -c | tr '\n' ' ')
    say "job $1 states: $states"
    [[ -n $states && $(scontrol show job "$1" | grep -c 'JobState=' ) -eq $(scontrol show job "$1" | grep -c 'JobState=COMPLETED') ]]
}
SUBMIT=("$DEPLOY/submit-campaign.sh" --bin-dir "$SUBMIT_BIN" --partition e2e --cpus 1 --time 00:15:00)

# --- pattern (a): one het job -------------------------------------------------------------
say "pattern (a): het job, coordinator + 2 workers"
RUN_A=$T/runs/a
export SHEARFARM_PORT=$((BASE + 8)) SHEARFARM_METRICS_PORT=$((BASE + 9))
out=$("${SUBMIT[@]}" --pattern het --workers 2 --run-dir "$RUN_A" "$T/campaign.toml") || fail "submit (het) failed"
echo "$out"
HET=$(head -n1 "$RUN_A/jobs")
[[ $HET =~ ^[0-9]+$ ]] || fail "no het job id"
wait_for "$TIMEOUT" all_done "$HET" || fail "het job $HET did not finish within $TIMEOUT s"
check_summary "$RUN_A"
all_completed "$HET" || fail "het job $HET did not end COMPLETED"
[[ $(scontrol show job "$HET" | grep -c 'JobState=COMPLETED') == 2 ]] || fail "het job $HET: not two components"
say "pattern (a) ok (het components on: $(scontrol show job "$HET" | sed -n 's/^ *NodeList=//p' | tr '\n' ' '))"

# --- pattern (b): coordinator job + worker array, one worker preempted --------------------
say "pattern (b): coordinator job + array of 3 workers, worker 1 preempted mid-job"
RUN_B=$T/runs/b
export SHEARFARM_PORT=$((BASE + 10)) SHEARFARM_METRICS_PORT=$((BASE + 11))
# No drain grace: the preempted worker hands its job back at once instead of finishing it.
out=$(SHEARFARM_DRAIN_GRACE=0 "${SUBMIT[@]}" --pattern array --workers 3 --coord-time 00:20:00 \
    --run-dir "$RUN_B" "$T/campaign.toml") || fail "submit (array) failed"
echo "$out"
CJOB=$(head -n1 "$RUN_B/jobs")
AJOB=$(head -n1 "$RUN_B/worker-jobs")
[[ $CJOB =~ ^[0-9]+$ && $AJOB =~ ^[0-9]+$ ]] || fail "no job ids"

# Worker K is in the middle of a job once its log shows more jobs started than finished.
mid_job() {
    local log=$RUN_B/logs/worker-${AJOB}_$1.log started ended
    [[ -f $log ]] || return 1
    started=$(grep -c 'job started' "$log" || true)
    ended=$(grep -c -E 'job (committed|duplicate|failed|lost|abandoned)' "$log" || true)
    ((started > ended))
}
PREEMPTED=""
for k in 1 2; do
    wait_for 300 mid_job "$k" || fail "worker ${AJOB}_$k never started a job"
    say "worker ${AJOB}_$k is mid-job: scancel --signal=TERM ${AJOB}_$k"
    scancel --signal=TERM "${AJOB}_$k" || fail "scancel --signal=TERM failed"
    wait_for 120 all_done "${AJOB}_$k" || fail "the preempted worker ${AJOB}_$k did not exit"
    st=$(job_state "${AJOB}_$k")
    [[ $st == COMPLETED ]] || fail "the preempted worker ${AJOB}_$k ended $st, not COMPLETED (exit 0)"
    log=$RUN_B/logs/worker-${AJOB}_$k.log
    grep -q 'jobs_failed: 0' "$log" || fail "the preempted worker reports failed jobs"
    if grep -q 'jobs_abandoned: 1' "$log"; then
        PREEMPTED=${AJOB}_$k
        break
    fi
    say "worker ${AJOB}_$k had committed its job before the signal arrived; preempting the next one"
done
[[ -n $PREEMPTED ]] || fail "no preempted worker handed a job back"
say "preempted worker $PREEMPTED exited 0 (COMPLETED) and handed its job back"

wait_for "$TIMEOUT" all_done "$CJOB" "$AJOB" || fail "pattern (b) did not finish within $TIMEOUT s"
check_summary "$RUN_B"
all_completed "$CJOB" || fail "coordinator job $CJOB did not end COMPLETED"
all_completed "$AJOB" || fail "a worker element did not end COMPLETED"
grep -q 'job abandoned' "$RUN_B"/logs/coordinator-*.log || fail "the coordinator log does not show the hand-back"
if grep -q 'job failed' "$RUN_B"/logs/coordinator-*.log; then
    grep 'job failed' "$RUN_B"/logs/coordinator-*.log | head
    fail "the coordinator charged a job as failed"
fi
say "pattern (b) ok"

# --- resubmission resumes from the shared state --------------------------------------------
say "resubmitting the coordinator of run (b): it must reopen the state, not measure again"
rm -f "$RUN_B/out/summary.json"
cp "$RUN_B/coordinator.json" "$T/addr-before.json"
export SHEARFARM_PORT=$((BASE + 12)) SHEARFARM_METRICS_PORT=$((BASE + 13))
R=$(sbatch --parsable --partition e2e --time 00:05:00 \
    --export="ALL,SHEARFARM_RUN_DIR=$RUN_B,SHEARFARM_DEPLOY=$DEPLOY,SHEARFARM_BIN_DIR=$SUBMIT_BIN" \
    --output="$RUN_B/logs/slurm-resume-%j.out" "$DEPLOY/coordinator.sbatch") || fail "resubmission failed"
wait_for 180 all_done "$R" || fail "the resubmitted coordinator did not finish"
all_completed "$R" || fail "the resubmitted coordinator did not end COMPLETED"
check_summary "$RUN_B"
e0=$(sed -n 's/.*"epoch"[[:space:]]*:[[:space:]]*\([0-9]*\).*/\1/p' "$T/addr-before.json")
e1=$(sed -n 's/.*"epoch"[[:space:]]*:[[:space:]]*\([0-9]*\).*/\1/p' "$RUN_B/coordinator.json")
[[ -n $e0 && -n $e1 && $e1 -gt $e0 ]] || fail "the address file epoch did not advance ($e0 -> $e1)"
say "resumed: summary rebuilt from the state, address file epoch $e0 -> $e1"

# --- batch-native mode: one array element per job, no coordinator ---------------------------
say "batch mode: array of 8 run-job elements (%2), one requeued mid-job, then finalize (afterany)"
RUN_C=$T/runs/c
out=$("$DEPLOY/array/submit.sh" --bin-dir "$SUBMIT_BIN" --partition e2e --cpus 1 --time 00:10:00 \
    --throttle 2 --run-dir "$RUN_C" "$T/campaign.toml") || fail "submit (batch mode) failed"
echo "$out"
XJOB=$(head -n1 "$RUN_C/array-jobs")
FJOB=$(cat "$RUN_C/finalize-job")
[[ $XJOB =~ ^[0-9]+$ && $FJOB =~ ^[0-9]+$ ]] || fail "no job ids (batch mode)"
scontrol show job "$FJOB" | grep -q "Dependency=afterany:$XJOB" || fail "finalize job $FJOB does not depend on $XJOB (afterany)"
# Element K is mid-job once its job log shows a computation started and not committed.
job_mid() {
    local log=$RUN_C/logs/job-$1.log
    [[ -f $log ]] && grep -q 'computing' "$log" && ! grep -q 'committed' "$log"
}
REQUEUED=""
find_mid() {
    local k
    for k in 0 1 2 3 4 5 6 7; do
        if job_mid "$k"; then REQUEUED=$k; return 0; fi
    done
    return 1
}
wait_for 300 find_mid || fail "no element was caught mid-job"
say "element ${XJOB}_$REQUEUED is mid-job: scontrol requeue ${XJOB}_$REQUEUED"
scontrol requeue "${XJOB}_$REQUEUED" || fail "scontrol requeue failed"
[[ -n $REQUEUED ]] || fail "no element was caught mid-job"
wait_for "$TIMEOUT" all_done "$XJOB" "$FJOB" || fail "batch mode did not finish within $TIMEOUT s"
scontrol show job "${XJOB}_$REQUEUED" | grep -q 'Restarts=[1-9]' || fail "element ${XJOB}_$REQUEUED was not requeued"
[[ $(grep -c 'computing' "$RUN_C/logs/job-$REQUEUED.log") -ge 2 ]] || fail "the requeued element did not run again"
all_completed "$XJOB" || fail "an array element did not end COMPLETED"
all_completed "$FJOB" || fail "the finalize job did not end COMPLETED (exit 3: missing or bad row files)"
if compgen -G "$RUN_C/out/rows/.tmp-*" > /dev/null; then fail "temporaries left in $RUN_C/out/rows"; fi
[[ $(find "$RUN_C/out/rows" -name 'job-*.rows' | wc -l) == 8 ]] || fail "not 8 row files"
check_summary "$RUN_C"
for f in summary.json summary.md campaign.json; do
    cmp "$RUN_A/out/$f" "$RUN_C/out/$f" || fail "$f of batch mode differs from the coordinator mode's (run a)"
done
"$BIN_DIR/shearfarm-coordinator" status --out "$RUN_C/out" | tee "$T/status-c.txt"
grep -q '8 jobs: 8 done, 0 missing, 0 corrupt' "$T/status-c.txt" || fail "status --out does not count 8 done"
say "batch mode ok: element ${XJOB}_$REQUEUED requeued and recomputed, summary identical to the coordinator mode's"

echo "PASS: slurm-e2e (pattern a, pattern b with a preempted worker, resubmission, batch mode with a requeued element)"
