# What the launchers and run_one.sh share (sourced): paths, flags, the grid (rows of algo, env, seed, run name).
# shellcheck shell=bash
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(dirname "$HERE")"
PY="${PYTHON:-python}"

ALGOS="" ENVS="" SEEDS="" OUTPUT_DIR="runs" DRY_RUN=0 EXTRA=()
# flag -> the variable it sets (VAR=1: a flag without a value); each launcher adds its own
declare -A FLAGS=([--algos]=ALGOS [--envs]=ENVS [--seeds]=SEEDS [--output-dir]=OUTPUT_DIR [--dry-run]=DRY_RUN=1)
COMMON_FLAGS_HELP='  --algos "A B ..."   algorithm scripts, without .py (required), e.g. "ppo_trajkl spo"
  --envs "E F ..."    env ids (required), e.g. "cheetah-run walker-walk", or `paper` for the 13 tasks
  --seeds S           a count (10 = seeds 1..10), an inclusive range (0-9) or a list ("1 2 3" or 1,2,3)
  --output-dir DIR    sweep folder; run folders are DIR/{env}__{algo}__{seed} (default: runs)'
COMMON_TAIL_HELP='  -h, --help          this text
  -- ARGS...          passed to every run, after the defaults (so they override them); not --seed, --env-id,
                      --output-dir, --run-name, --resume or --overwrite, which the sweep sets'

die() { echo "$(basename "$0"): error: $*" >&2; exit 2; }
quoted() { local out="" w; for w in "$@"; do out+=" $(printf '%q' "$w")"; done; echo "${out# }"; }  # copy-pasteable
require_positive_int() { [[ "$2" =~ ^[1-9][0-9]*$ ]] || die "$1 must be a positive integer, got '$2'"; }

# parse_flags "$@": sets the variable of each flag in FLAGS (--flag VALUE or --flag=VALUE, not a flag as VALUE), the
# rest after `--` as EXTRA; another --flag is an error, or in a tool that declares PASS_ON, its callee's (sbatch's).
unset PASS_ON  # (not from the environment)
parse_flags() {
    local var
    while [[ $# -gt 0 ]]; do
        case "$1" in
            -h|--help) usage; exit 0 ;;
            --) shift; EXTRA=("$@"); return ;;
        esac
        var="${FLAGS[${1%%=*}]:-}"
        if [[ -z "$var" && "$1" == --?* ]] && declare -p PASS_ON &>/dev/null; then  # --nice=-5 and --nice -5 too
            [[ "$1" == *=* || $# -lt 2 || "$2" == --* ]] || { PASS_ON+=("$1=$2"); shift 2; continue; }
            PASS_ON+=("$1"); shift; continue
        fi
        [[ "$1" != --*=* ]] || set -- "${1%%=*}" "${1#*=}" "${@:2}"
        [[ -n "$var" ]] || die "unknown flag '$1' (see --help; arguments for the runs go after --)"
        if [[ "$var" == *=* ]]; then printf -v "${var%=*}" %s "${var#*=}"; shift; continue; fi
        [[ $# -ge 2 && -n "$2" && "$2" != --* ]] || die "$1 needs a value"
        printf -v "$var" %s "$2"
        shift 2
    done
}

# make_grid: checks the grid and the -- ARGS before anything is launched; sets GRID, makes OUTPUT_DIR absolute.
make_grid() {
    command -v "$PY" >/dev/null || die "no '$PY' on PATH (activate the project's venv, or set PYTHON)"
    GRID="$("$PY" "$HERE/sweep_state.py" grid --algos "$ALGOS" --envs "$ENVS" --seeds "$SEEDS" \
        --tool "$(basename "$0")" -- ${EXTRA[@]+"${EXTRA[@]}"})" || exit 2
    OUTPUT_DIR="$(realpath -m "$OUTPUT_DIR")"
}
# pending WHAT: sets TODO (the rows neither completed nor running), N_TODO and NOTE, and records the grid (not in a
# dry run). With nothing to do, says so (nothing to WHAT) and exits with the status of the report.
pending() {
    { IFS=$'\t' read -r N_TODO NOTE; TODO="$(cat)"; } < <("$PY" "$HERE/sweep_state.py" pending "$OUTPUT_DIR" \
        $([[ $DRY_RUN -eq 1 ]] || echo --record) <<<"$GRID")
    [[ $N_TODO -eq 0 ]] || return 0
    echo "$(basename "$0" .sh): $NOTE: nothing to $1"
    [[ $DRY_RUN -eq 1 ]] || report
    exit
}
report() { "$PY" "$HERE/sweep_state.py" report "$OUTPUT_DIR" --grid - <<<"$GRID"; }
