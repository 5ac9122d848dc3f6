# Shared by sweep.sh and sweep_slurm.sh (sourced, not run): their common flags and the sweep's grid.
# shellcheck shell=bash

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(dirname "$HERE")"
PY="${PYTHON:-python}"

ALGOS="" ENVS="" SEEDS="" OUTPUT_DIR="runs" DRY_RUN=0 EXTRA=()

COMMON_FLAGS_HELP='  --algos "A B ..."   algorithm scripts, without .py (required), e.g. "ppo_trajkl spo"
  --envs "E F ..."    env ids (required), e.g. "cheetah-run walker-walk", or `paper` for the 13 tasks
  --seeds S           a count (10 = seeds 1..10, the scripts'"'"' default seed being 1), an inclusive
                      range (0-9) or a list ("1 2 3" or 1,2,3) (required)
  --output-dir DIR    sweep folder; run folders are DIR/{env}__{algo}__{seed} (default: runs)'
# After each launcher's own flags: `--` takes everything after it, so it is listed last.
COMMON_TAIL_HELP='  -h, --help          this text
  -- ARGS...          passed to every run (after the defaults, so they can override them; not --seed,
                      --env-id, --output-dir, --run-name, --resume or --overwrite: the sweep sets those)'

die() { echo "$(basename "$0"): error: $*" >&2; exit 2; }

# parse_common_flag "$@": sets the variable of a common flag, leaves in SHIFT how many words it used
# (0: not a common flag). `--` takes everything after it as EXTRA.
parse_common_flag() {
    SHIFT=2
    case "$1" in
        --algos|--envs|--seeds|--output-dir)
            [[ $# -ge 2 && -n "$2" && "$2" != --* ]] || die "$1 needs a value"
            case "$1" in
                --algos) ALGOS="$2" ;; --envs) ENVS="$2" ;; --seeds) SEEDS="$2" ;; --output-dir) OUTPUT_DIR="$2" ;;
            esac ;;
        --algos=*|--envs=*|--seeds=*|--output-dir=*)
            local flag="${1%%=*}" value="${1#*=}"
            [[ -n "$value" ]] || die "$flag needs a value"
            parse_common_flag "$flag" "$value"
            SHIFT=1 ;;
        --dry-run) DRY_RUN=1; SHIFT=1 ;;
        --) shift; EXTRA=("$@"); SHIFT=$(($# + 1)) ;;
        *) SHIFT=0 ;;
    esac
}

# require_positive_int FLAG VALUE
require_positive_int() { [[ "$2" =~ ^[1-9][0-9]*$ ]] || die "$1 must be a positive integer, got '$2'"; }

# make_grid: checks --algos, --envs, --seeds and the -- ARGS; sets GRID (tab-separated lines: algo env
# seed run_name) and makes OUTPUT_DIR absolute.
make_grid() {
    [[ -n "$ALGOS" ]] || die "--algos is required (e.g. --algos \"ppo_trajkl spo\")"
    [[ -n "$ENVS" ]] || die "--envs is required (e.g. --envs cheetah-run, or --envs paper)"
    [[ -n "$SEEDS" ]] || die "--seeds is required (e.g. --seeds 10)"
    command -v "$PY" >/dev/null || die "no '$PY' on PATH (activate the project's venv, or set PYTHON)"
    # run_one.sh refuses them too, but only once the runs start: refused here, before anything is launched
    "$PY" "$HERE/sweep_state.py" extra-args "$(basename "$0")" ${EXTRA[@]+"${EXTRA[@]}"} \
        || die "-- ARGS holds flags the sweep sets itself"
    GRID="$("$PY" "$HERE/sweep_state.py" grid --algos "$ALGOS" --envs "$ENVS" --seeds "$SEEDS")" || exit 2
    OUTPUT_DIR="$(realpath -m "$OUTPUT_DIR")"
}

# pending_runs: sets TODO (the grid lines neither completed nor running) and N_TOTAL N_DONE N_RUNNING.
pending_runs() {
    local counts
    counts="$(mktemp)"
    TODO="$("$PY" "$HERE/sweep_state.py" pending "$OUTPUT_DIR" <<<"$GRID" 2>"$counts")"
    read -r N_TOTAL N_DONE N_RUNNING <"$counts"
    rm -f "$counts"
}

# quoted WORDS...: the words as one shell-quoted string, to print a copy-pasteable command.
quoted() { local out="" w; for w in "$@"; do out+=" $(printf '%q' "$w")"; done; echo "${out# }"; }
