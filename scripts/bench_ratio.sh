#!/usr/bin/env bash
# Per-thread speed ratio of shearfarm against GalSim + ngmix on the same basic-0.02 objects
# (or another preset's, --preset),
# measured in one invocation: for each stamp size (64 then 128) it runs, alternately, our bench
# (`cargo bench -p shearfarm --bench object -- --stamp N`) and scripts/bench_galsim_ngmix.py
# (ours, python, ours, python, ... ROUNDS times each), then prints the thread-CPU ms of each
# part (render / metacal / fits / total) and the ratio python/ours, per round and pooled.
# The python side renders the objects our bench timed first (`--dump-objects`, written on the
# first round of each stamp), so both time the same galaxies (noise fields differ).
#
# Usage: scripts/bench_ratio.sh [--rounds R] [--stamps "64 128"] [--iters N] [--py-iters N]
#                              [--check K] [--preset NAME] [--out DIR]
#   --stamps     stamp sides, or "mix" for the stamps the preset's own rule draws (what a
#                basic-0.02 campaign measures), e.g. --stamps "mix 64 128" (default "64 128")
#   --rounds     runs of each side per stamp (default 2)
#   --iters      objects per part in our bench at a fixed stamp (default 300)
#   --py-iters   objects timed by the python script (default 100); on the mix our bench times
#                the same number, so that both sides time the same objects (the mix's mean
#                cost depends on which stamps it drew)
#   --check      also print ngmix vs ours g, R11, R22 on K noiseless objects (default 5)
#   --ngmix-tol  LM ftol = xtol of ngmix's galaxy fit (default ngmix's 1e-5; 1e-9 converged)
#   --preset     the objects of another preset (default basic-0.02), e.g. romanpsf-0.02: its
#                PSF image goes to the python side in a file beside the dumped objects
#   --out        keep the raw outputs here (default: a temporary directory, removed)
# Environment: NGMIX_PYTHON = a python with galsim and ngmix (default python3). ngmix is not
# on PyPI and is not installed by this repository (see the docstring of
# scripts/bench_galsim_ngmix.py). Exit 2 if it cannot be imported.
set -euo pipefail

ROUNDS=2
STAMPS="64 128"
ITERS=300
PY_ITERS=100
CHECK=5
NGMIX_TOL=""
PRESET=basic-0.02
OUT=""
while [ $# -gt 0 ]; do
    case "$1" in
        --rounds) ROUNDS=$2; shift 2 ;;
        --stamps) STAMPS=$2; shift 2 ;;
        --iters) ITERS=$2; shift 2 ;;
        --py-iters) PY_ITERS=$2; shift 2 ;;
        --check) CHECK=$2; shift 2 ;;
        --ngmix-tol) NGMIX_TOL=$2; shift 2 ;;
        --preset) PRESET=$2; shift 2 ;;
        --out) OUT=$2; shift 2 ;;
        -h|--help) sed -n '2,26p' "$0"; exit 0 ;;
        *) echo "bench_ratio.sh: unknown argument $1" >&2; exit 1 ;;
    esac
done

HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/.." && pwd)
PY=${NGMIX_PYTHON:-python3}

if ! "$PY" -c 'import ngmix, galsim, numba' >/dev/null 2>&1; then
    cat >&2 <<EOF
bench_ratio.sh: '$PY' cannot import ngmix (with galsim and numba).
ngmix is not on PyPI and this repository does not install it. Install it into a venv, e.g.
  git clone <ngmix repository (esheldon/ngmix)> ngmix-src
  python3 -m venv --system-site-packages ngmix-env
  ngmix-env/bin/pip install numba scipy ./ngmix-src
and run again with NGMIX_PYTHON=ngmix-env/bin/python.
EOF
    exit 2
fi

if [ -z "$OUT" ]; then
    OUT=$(mktemp -d)
    trap 'rm -rf "$OUT"' EXIT
else
    mkdir -p "$OUT"
fi

cd "$ROOT"
echo "== building our bench (cargo bench --no-run)"
cargo bench -q -p shearfarm --bench object --no-run 2>&1 | grep -v '^ *Executable' || true
ngmix_ver=$("$PY" -c 'import ngmix; print(ngmix.__version__)')
echo "== $(date -u +%FT%TZ) $(nproc) cores, ngmix $ngmix_ver, python $PY, preset $PRESET"

for stamp in $STAMPS; do
    # the objects (and our noiseless g, R on them) as our first round on this stamp saw them
    OBJECTS="$OUT/objects_$stamp.json"
    for r in $(seq 1 "$ROUNDS"); do
        dump=()
        # the mix: dump as many objects as python times, so that it sees the same stamps
        ndump=20; [ "$stamp" = mix ] && ndump=$PY_ITERS
        if [ "$r" = 1 ]; then dump=(--dump-objects "$OBJECTS" --dump-n "$ndump"); fi
        echo "== stamp $stamp round $r: ours   (load $(cut -d' ' -f1-3 /proc/loadavg))"
        oiters=$ITERS; [ "$stamp" = mix ] && oiters=$PY_ITERS
        cargo bench -q -p shearfarm --bench object -- --preset "$PRESET" --stamp "$stamp" \
            --iters "$oiters" "${dump[@]}" >"$OUT/ours_${stamp}_$r.txt"
        cat "$OUT/ours_${stamp}_$r.txt"
        echo "== stamp $stamp round $r: python (load $(cut -d' ' -f1-3 /proc/loadavg))"
        check=()
        if [ "$r" = 1 ] && [ "$CHECK" -gt 0 ]; then check=(--check "$CHECK"); fi
        if [ -n "$NGMIX_TOL" ]; then check+=(--ngmix-tol "$NGMIX_TOL"); fi
        pystamp=$stamp; [ "$stamp" = mix ] && pystamp=0
        "$PY" "$HERE/bench_galsim_ngmix.py" --objects "$OBJECTS" --stamp "$pystamp" \
            -n "$PY_ITERS" --json "$OUT/py_${stamp}_$r.json" "${check[@]}"
    done
done
echo "== done (load $(cut -d' ' -f1-3 /proc/loadavg))"

python3 - "$OUT" "$ROUNDS" $STAMPS <<'EOF'
import json, sys
out, rounds, stamps = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
parts = ["render", "metacal", "fits", "total"]

def ours(path):
    d = {}
    for line in open(path):
        f = line.split()
        if len(f) == 4 and f[0] in parts:
            d[f[0]] = float(f[3])  # thread-CPU ms
    return d

print()
print("thread-CPU ms per object-realisation (python = GalSim + ngmix, ours = shearfarm)")
for s in stamps:
    print(f"-- {s} stamps" if s == "mix" else f"-- {s}x{s} stamp")
    print(f"{'round':<7}{'part':<9}{'python ms':>11}{'ours ms':>10}{'ratio':>9}")
    tot_p = {p: 0.0 for p in parts}
    tot_o = {p: 0.0 for p in parts}
    for r in range(1, rounds + 1):
        o = ours(f"{out}/ours_{s}_{r}.txt")
        py = json.load(open(f"{out}/py_{s}_{r}.json"))["parts"]
        for p in parts:
            pc, oc = py[p]["cpu_ms"], o[p]
            tot_p[p] += pc
            tot_o[p] += oc
            print(f"{r:<7}{p:<9}{pc:>11.3f}{oc:>10.3f}{pc / oc:>8.1f}x")
    for p in parts:
        pc, oc = tot_p[p] / rounds, tot_o[p] / rounds
        print(f"{'mean':<7}{p:<9}{pc:>11.3f}{oc:>10.3f}{pc / oc:>8.1f}x")
EOF
