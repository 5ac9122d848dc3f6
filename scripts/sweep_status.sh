#!/usr/bin/env bash
# Completed / running / failed / missing runs of a sweep folder, from the run folders. See --help.
set -euo pipefail
source "$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/sweep_lib.sh"

usage() {
    cat <<EOF
usage: scripts/sweep_status.sh DIR [--algos "A B" --envs "E F" --seeds S] [--all]

The state of every run of the sweep in DIR (by sweep.sh or sweep_slurm.sh), read from the run folders:
  completed  result.json says completed: true
  running    an attempt holds the run folder's .lock
  failed     result.json says completed: false, or the run exited non-zero before writing one (a bad
             argument), or it was killed; listed with the reason and the path of its run.log
  missing    no run folder yet (not started, or still queued)
The grid is the one the launchers recorded in DIR/sweep_runs.tsv, or the one given by --algos, --envs
and --seeds (as for the launchers). Re-running the launcher with the same grid runs what is not completed.

  --algos "A B ..."   algorithm scripts of the grid (instead of the recorded grid; as for the launchers)
  --envs "E F ..."    env ids of the grid, or \`paper\` for the 13 tasks
  --seeds S           seeds of the grid: a count (10 = seeds 1..10), a range (0-9) or a list ("1 2 3")
  --all               list every run (default: at most 20 of each state; failed runs are always all listed)
  -h, --help          this text

Exit status: 0 when every run is completed, 1 otherwise, 2 on bad arguments.
EOF
}

DIR="" ALL=()
while [[ $# -gt 0 ]]; do
    parse_common_flag "$@"
    if [[ $SHIFT -eq 0 ]]; then
        case "$1" in
            -h|--help) usage; exit 0 ;;
            --all) ALL=(--all) ;;
            -*) die "unknown flag '$1' (see --help)" ;;
            *) [[ -z "$DIR" ]] || die "one DIR only, got '$DIR' and '$1'"; DIR="$1" ;;
        esac
        SHIFT=1
    fi
    shift "$SHIFT"
done
[[ -n "$DIR" ]] || { usage >&2; die "DIR is required"; }
[[ $DRY_RUN -eq 0 && ${#EXTRA[@]} -eq 0 ]] || die "--dry-run and -- ARGS are launcher options"
[[ -d "$DIR" ]] || die "no such folder: $DIR"
if [[ -n "$ALGOS$ENVS$SEEDS" ]]; then
    make_grid
    exec "$PY" "$HERE/sweep_state.py" report "$DIR" --grid - ${ALL[@]+"${ALL[@]}"} <<<"$GRID"
fi
exec "$PY" "$HERE/sweep_state.py" report "$DIR" ${ALL[@]+"${ALL[@]}"}
