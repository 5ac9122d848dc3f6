#!/usr/bin/env bash
# Copy the small files of a sweep's run folders into a results folder that can be committed. See --help.
set -euo pipefail

usage() {
    cat <<EOF
usage: scripts/collect_results.sh RUNS_DIR RESULTS_DIR

Copies config.json, result.json and metrics.csv of every run folder below RUNS_DIR (a folder holding
config.json) to RESULTS_DIR/runs/<run folder name>/: no checkpoints, event files or logs. A run still in
progress is copied as it stands (no result.json yet: aggregate.py leaves it out and says so). Then
regenerates the tables and figures from the copies alone (needs pip install -e ".[analysis]"):

  \${PYTHON:-python} scripts/aggregate.py RESULTS_DIR/runs --out RESULTS_DIR/analysis

  -h, --help          this text

Re-running it refreshes the copies. Exit status: aggregate.py's, or 2 on bad arguments.
EOF
}

[[ "${1:-}" == -h || "${1:-}" == --help ]] && { usage; exit 0; }
[[ $# -eq 2 ]] || { usage >&2; exit 2; }
RUNS="$1" RESULTS="$2"
[[ -d "$RUNS" ]] || { echo "error: RUNS_DIR '$RUNS' is not a folder" >&2; exit 2; }

count=0
while IFS= read -r -d '' config; do
    run="$(dirname "$config")"
    dest="$RESULTS/runs/$(basename "$run")"
    mkdir -p "$dest"
    for f in config.json result.json metrics.csv; do
        if [[ -f "$run/$f" ]]; then cp "$run/$f" "$dest/$f"; else rm -f "$dest/$f"; fi
    done
    count=$((count + 1))
done < <(find "$RUNS" -name config.json -not -path "*/analysis/*" -print0 | sort -z)
echo "copied $count run folder(s) from $RUNS to $RESULTS/runs"
exec "${PYTHON:-python}" "$(dirname "${BASH_SOURCE[0]}")/aggregate.py" "$RESULTS/runs" --out "$RESULTS/analysis"
