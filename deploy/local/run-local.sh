#!/usr/bin/env bash
# A coordinator and N workers as plain processes on 127.0.0.1, with a bearer token and a fresh
# state directory: the manual version of `shearfarm-coordinator run`, handy for trying the
# cluster commands (status, jobs, SIGTERM on a worker, killing the coordinator) on one machine.
#
# Usage: deploy/local/run-local.sh [WORKERS] [REGIONS] [OBJECTS_PER_REGION]
# Env:   BIN_DIR (default target/release), OUT (default a new temp dir), PORT (default 50551),
#        PRESET (default basic-0.02), THREADS (per worker, default 1).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."

WORKERS=${1:-2}
REGIONS=${2:-8}
OBJECTS=${3:-100}
BIN_DIR=${BIN_DIR:-target/release}
PORT=${PORT:-50551}
PRESET=${PRESET:-basic-0.02}
THREADS=${THREADS:-1}
OUT=${OUT:-$(mktemp -d -t shearfarm-local.XXXXXX)}
COORD="$BIN_DIR/shearfarm-coordinator"
WORKER="$BIN_DIR/shearfarm-worker"
for b in "$COORD" "$WORKER"; do
    [[ -x "$b" ]] || { echo "missing $b: run cargo build --release --workspace" >&2; exit 1; }
done

mkdir -p "$OUT/logs"
umask 077
head -c 32 /dev/urandom | base64 > "$OUT/token"
"$COORD" campaign --preset "$PRESET" --regions "$REGIONS" --objects-per-region "$OBJECTS" --out "$OUT/out" > "$OUT/campaign.toml"

"$COORD" serve --campaign "$OUT/campaign.toml" --state "$OUT/state" --listen "127.0.0.1:$PORT" \
    --token-file "$OUT/token" --exit-when-finished > "$OUT/logs/coordinator.out" 2> "$OUT/logs/coordinator.log" &
COORD_PID=$!
PIDS=()
cleanup() { kill "${PIDS[@]}" "$COORD_PID" 2>/dev/null || true; }
trap cleanup EXIT INT TERM

ADDR="http://127.0.0.1:$PORT"
for i in $(seq 1 "$WORKERS"); do
    "$WORKER" --coordinator "$ADDR" --token-file "$OUT/token" --threads "$THREADS" --exit-when-idle \
        2> "$OUT/logs/worker-$i.log" &
    PIDS+=($!)
done
echo "coordinator $ADDR (pid $COORD_PID), $WORKERS workers, outputs in $OUT" >&2

# Follow the progress until the campaign finishes (retry while the coordinator starts).
for _ in $(seq 1 50); do
    if "$COORD" status --addr "$ADDR" --token-file "$OUT/token" --watch 2>/dev/null; then break; fi
    sleep 0.2
done
wait "$COORD_PID"
trap - EXIT
wait "${PIDS[@]}" 2>/dev/null || true
cat "$OUT/logs/coordinator.out"
echo "outputs: $OUT/out (summary.json, summary.md, rows/); logs: $OUT/logs" >&2
