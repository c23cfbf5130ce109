#!/bin/bash
# Batch-native mode, last step: submitted by submit.sh with --dependency=afterany:<array jobs>,
# so it runs once every element has ended, whatever its state. Verifies every row file (digest,
# key, build, schema, campaign seed), lists missing and corrupt or foreign files with the
# command that recomputes each, folds the verified ones and writes out/summary.json,
# summary.md and campaign.json exactly as a coordinator would. Exit 0: the summary is final;
# exit 3 (job FAILED): some jobs must be rerun — their `sbatch --array=...` line is in the log,
# and this script can simply be submitted again afterwards.
#SBATCH --job-name=shearfarm-finalize
#SBATCH --ntasks=1
#SBATCH --cpus-per-task=1
#SBATCH --mem=4G
#SBATCH --time=01:00:00
#SBATCH --open-mode=append
set -euo pipefail
: "${SHEARFARM_RUN_DIR:?SHEARFARM_RUN_DIR is not set (submit with deploy/slurm/array/submit.sh)}"
RUN=$SHEARFARM_RUN_DIR
if [[ -n ${SHEARFARM_BIN_DIR:-} ]]; then
    COORD=$SHEARFARM_BIN_DIR/shearfarm-coordinator
else
    COORD=$(command -v shearfarm-coordinator) || { echo "shearfarm-coordinator not on PATH (set SHEARFARM_BIN_DIR)" >&2; exit 2; }
fi
mkdir -p "$RUN/logs"
exec "$COORD" finalize --campaign "$RUN/campaign.toml" --out "$RUN/out" 2>> "$RUN/logs/finalize.log"
