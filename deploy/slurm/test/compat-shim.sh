#!/usr/bin/env bash
# TEST-ONLY compatibility shim, used by slurm-e2e.sh only when the binaries under test predate
# the CLI the deploy files use (`shearfarm-coordinator health`, `serve --address-file`,
# `serve --metrics-listen`, `shearfarm-worker --coordinator-file`). It emulates them in shell
# (a TCP connect instead of grpc.health.v1, the address file written after the port opens, the
# URL read once at start) so the deploy scripts can be exercised unchanged. Once the binaries
# have those flags, slurm-e2e.sh does not use it and it can be deleted.
#
# Usage: compat-shim.sh BIN_DIR shearfarm-coordinator|shearfarm-worker ARGS...
set -euo pipefail
BIN=$1 NAME=$2
shift 2
REAL=$BIN/$NAME

hostport() { local u=${1#*://}; echo "${u%%/*}"; }
port_open() { local hp; hp=$(hostport "$1"); (exec 3<> "/dev/tcp/${hp%:*}/${hp##*:}") 2> /dev/null; }

if [[ $NAME == shearfarm-worker ]]; then
    args=()
    while (($#)); do
        if [[ $1 == --coordinator-file ]]; then
            url=$(sed -n 's/.*"url"[[:space:]]*:[[:space:]]*"\([^"]*\)".*/\1/p' "$2" | head -n1)
            args+=(--coordinator "$url")
            shift 2
        else
            args+=("$1")
            shift
        fi
    done
    exec "$REAL" "${args[@]}"
fi

case ${1:-} in
    health)
        shift
        addr="" wait=0
        while (($#)); do
            case $1 in
                --addr) addr=$2; shift 2 ;;
                --wait) wait=${2%s}; shift 2 ;;
                --help) echo "shim: health --addr URL [--wait SECS]"; exit 0 ;;
                *) shift ;;
            esac
        done
        t0=$SECONDS
        while true; do
            port_open "$addr" && exit 0
            ((SECONDS - t0 < wait)) || exit 1
            sleep 0.5
        done
        ;;
    serve)
        shift
        args=() addr_file="" listen=""
        while (($#)); do
            case $1 in
                --address-file) addr_file=$2; shift 2 ;;
                --metrics-listen) shift 2 ;;
                --listen) listen=$2; args+=("$1" "$2"); shift 2 ;;
                *) args+=("$1"); shift ;;
            esac
        done
        "$REAL" serve "${args[@]}" &
        pid=$!
        trap 'kill -TERM $pid 2> /dev/null || true' TERM INT
        if [[ -n $addr_file ]]; then
            url="http://$(hostname):${listen##*:}"
            for _ in $(seq 1 600); do
                port_open "$url" && break
                kill -0 "$pid" 2> /dev/null || break
                sleep 0.2
            done
            epoch=$(sed -n 's/.*"epoch"[[:space:]]*:[[:space:]]*\([0-9]*\).*/\1/p' "$addr_file" 2> /dev/null || true)
            epoch=$((${epoch:-0} + 1))
            printf '{"url": "%s", "epoch": %d, "pid": %d, "started": "%s"}\n' "$url" "$epoch" "$pid" \
                "$(date -u +%Y-%m-%dT%H:%M:%SZ)" > "$addr_file.tmp.$$"
            mv "$addr_file.tmp.$$" "$addr_file"
        fi
        rc=0
        while true; do
            wait "$pid" && rc=0 || rc=$?
            kill -0 "$pid" 2> /dev/null || break
        done
        exit "$rc"
        ;;
    *) exec "$REAL" "$@" ;;
esac
