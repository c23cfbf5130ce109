#!/usr/bin/env bash
# Watches a shearfarm campaign submitted with submit-campaign.sh, using the address file.
#
# Usage: deploy/slurm/status.sh RUN_DIR [status|jobs|summary] [extra flags]
#   status (default) follows the progress bar until the campaign finishes.
# Env: SHEARFARM_BIN_DIR (else shearfarm-coordinator from $PATH).
set -euo pipefail
RUN=${1:?usage: status.sh RUN_DIR [status|jobs|summary]}
WHAT=${2:-status}
shift $(($# < 2 ? $# : 2))
COORD=${SHEARFARM_BIN_DIR:+$SHEARFARM_BIN_DIR/}shearfarm-coordinator
if [[ -f $RUN/out/summary.json ]] && grep -q '"is_final": *true' "$RUN/out/summary.json" && [[ $WHAT != jobs ]]; then
    echo "campaign finished:"
    cat "$RUN/out/summary.md"
    exit 0
fi
[[ -f $RUN/coordinator.json ]] || { echo "no $RUN/coordinator.json yet: is the coordinator job running? (squeue -u \$USER)" >&2; exit 1; }
URL=$(sed -n 's/.*"url"[[:space:]]*:[[:space:]]*"\([^"]*\)".*/\1/p' "$RUN/coordinator.json" | head -n1)
ARGS=(--addr "$URL" --token-file "$RUN/token")
[[ $WHAT != status ]] || ARGS+=(--watch)
exec "$COORD" "$WHAT" "${ARGS[@]}" "$@"
