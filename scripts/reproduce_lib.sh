# Shared by scripts/reproduce_*.sh (sourced, not run): their common flags, one sweep, the analysis step.
# shellcheck shell=bash

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(dirname "$HERE")"
PY="${PYTHON:-python}"

# Six of the paper's tasks for the experiments it runs "over six environments" without naming them
# (Figure 1, the scaling law): our choice, the cheaper tasks of Table 2. Override with --envs.
SIX_TASKS="ball_in_cup-catch cartpole-balance cheetah-run reacher-easy walker-stand walker-walk"

SEEDS=10 ITERATIONS="" ENVS="" OUTPUT_DIR="" JOBS="" SLURM=0 SLURM_ARGS="" DRY_RUN=0 NO_ANALYSIS=0 EXTRA=()
TOTAL_RUNS=0 N_SWEEPS=0 FAILED_SWEEPS=0

REPRO_FLAGS_HELP='  --seeds S           seeds per (task, config): a count (10 = seeds 1..10), a range (0-9) or a
                      list ("1 2 3") (default 10, as the paper)
  --iterations I      shrink the budget: I iterations (batches of --num-envs episodes) per run instead
                      of the scripts'"'"' 400 (the defaults have no learning-rate warm-up; a run given one with
                      -- --lr-warmup-iterations W keeps W). Use a new --output-dir when you change it:
                      completed runs are skipped whatever their budget
  --envs "E F ..."    tasks (`paper` = the 13 of Table 2)
  --output-dir DIR    where the run folders go
  --jobs N            local: runs at a time (default: the number of cores)
  --slurm             submit SLURM job arrays (scripts/sweep_slurm.sh) instead of running here; the
                      analysis is then printed, to run once the jobs are done
  --slurm-args "..."  options for sweep_slurm.sh, e.g. "--partition cpu --time 12:00:00 --mem 4G
                      --max-concurrent 200"
  --dry-run           print the launcher commands and every run they would start; run nothing
  --no-analysis       run the sweeps only
  -h, --help          this text
  -- ARGS...          passed to every run, after the experiment'"'"'s own (so they override them), e.g.
                      -- --num-envs 4'

die() { echo "$(basename "$0"): error: $*" >&2; exit 2; }

# quoted WORDS...: the words as one shell-quoted string, to print a copy-pasteable command.
quoted() { local out="" w; for w in "$@"; do out+=" $(printf '%q' "$w")"; done; echo "${out# }"; }

# parse_repro_flag "$@": sets the variable of a common flag, leaves in SHIFT how many words it used
# (0: not a common flag, for the script's own flags). `--` takes everything after it as EXTRA.
parse_repro_flag() {
    SHIFT=2
    case "$1" in
        --seeds|--iterations|--envs|--output-dir|--jobs|--slurm-args)
            [[ $# -ge 2 && -n "$2" ]] || die "$1 needs a value"
            case "$1" in
                --seeds) SEEDS="$2" ;; --iterations) ITERATIONS="$2" ;; --envs) ENVS="$2" ;;
                --output-dir) OUTPUT_DIR="$2" ;; --jobs) JOBS="$2" ;; --slurm-args) SLURM_ARGS="$2" ;;
            esac ;;
        --slurm) SLURM=1; SHIFT=1 ;;
        --dry-run) DRY_RUN=1; SHIFT=1 ;;
        --no-analysis) NO_ANALYSIS=1; SHIFT=1 ;;
        --) shift; EXTRA=("$@"); SHIFT=$(($# + 1)) ;;
        *) SHIFT=0 ;;
    esac
}

require_positive_int() { [[ "$2" =~ ^[1-9][0-9]*$ ]] || die "$1 must be a positive integer, got '$2'"; }

# require_numbers FLAG "LIST": every word of LIST is a number (as 1e-5, 0.05 or 16).
require_numbers() {
    local w
    [[ -n "${2// /}" ]] || die "$1 is empty"
    for w in $2; do
        [[ "$w" =~ ^[0-9]*\.?[0-9]+([eE][-+]?[0-9]+)?$ ]] || die "$1: '$w' is not a number"
    done
}

# check_common: after parsing; fills in the defaults the script chose before parsing.
check_common() {
    [[ -z "$ITERATIONS" ]] || require_positive_int --iterations "$ITERATIONS"
    [[ -z "$JOBS" ]] || require_positive_int --jobs "$JOBS"
    [[ $SLURM -eq 0 || -z "$JOBS" ]] || die "--jobs is for local sweeps; with --slurm use --slurm-args \"--max-concurrent K\""
    [[ $SLURM -eq 1 || -z "$SLURM_ARGS" ]] || die "--slurm-args needs --slurm"
    [[ -n "$ENVS" ]] || die "--envs is empty"
    [[ -n "$OUTPUT_DIR" ]] || die "--output-dir is empty"
    command -v "$PY" >/dev/null || die "no '$PY' on PATH (activate the project's venv, or set PYTHON)"
    count_seeds >/dev/null
}

# count_seeds: how many seeds --seeds names (scripts/sweep_state.py parses them, for every tool).
count_seeds() {
    local seeds
    seeds="$("$PY" "$HERE/sweep_state.py" seeds "$SEEDS")" || exit 2
    wc -l <<<"$seeds" | tr -d ' '
}

count_envs() { [[ "$ENVS" == paper ]] && echo 13 || wc -w <<<"${ENVS//,/ }" | tr -d ' '; }

# sweep SUBDIR "ALGOS" [ARGS FOR EVERY RUN...]: one sweep of ALGOS x ENVS x SEEDS into OUTPUT_DIR/SUBDIR
# (OUTPUT_DIR itself when SUBDIR is empty), through sweep.sh or sweep_slurm.sh. Run names hold no
# hyperparameter ({env}__{algo}__{seed}), so each configuration gets its own folder.
sweep() {
    local dir="$OUTPUT_DIR${1:+/$1}" algos="$2" n status
    shift 2
    local run_args=("$@")
    if [[ -n "$ITERATIONS" ]]; then
        run_args+=(--num-iterations "$ITERATIONS")  # no warm-up to shrink: the defaults have none
    fi
    run_args+=(${EXTRA[@]+"${EXTRA[@]}"})
    n=$(($(wc -w <<<"$algos") * $(count_envs) * $(count_seeds)))
    TOTAL_RUNS=$((TOTAL_RUNS + n))
    N_SWEEPS=$((N_SWEEPS + 1))
    local cmd
    if [[ $SLURM -eq 1 ]]; then
        # shellcheck disable=SC2206  # --slurm-args is split into words on purpose
        cmd=("$HERE/sweep_slurm.sh" $SLURM_ARGS)
    else
        cmd=("$HERE/sweep.sh" ${JOBS:+--jobs "$JOBS"})
    fi
    cmd+=(--algos "$algos" --envs "$ENVS" --seeds "$SEEDS" --output-dir "$dir")
    [[ $DRY_RUN -eq 1 ]] && cmd+=(--dry-run)
    cmd+=(-- ${run_args[@]+"${run_args[@]}"})
    echo "## sweep $N_SWEEPS: $n runs: $(quoted "${cmd[@]}")"
    set +e
    "${cmd[@]}"
    status=$?
    set -e
    case $status in
        0) ;;
        1) FAILED_SWEEPS=$((FAILED_SWEEPS + 1)) ;;  # a run failed: go on, the analysis lists it
        130) echo "$(basename "$0"): interrupted" >&2; exit 130 ;;
        *) echo "$(basename "$0"): the launcher failed (exit $status)" >&2; exit "$status" ;;
    esac
}

# analysis CMD...: after the sweeps, run the analysis command (or print it: dry run, SLURM, --no-analysis)
# and exit: 0 when every sweep completed, 1 when some run failed.
analysis() {
    local what="$N_SWEEPS sweep(s), $TOTAL_RUNS runs"
    if [[ $DRY_RUN -eq 1 ]]; then
        echo "# total: $what (dry run: nothing started)"
        echo "# then: $(quoted "$@")"
        exit 0
    fi
    if [[ $SLURM -eq 1 ]]; then
        echo "# submitted: $what. Progress: scripts/sweep_status.sh DIR for each sweep folder above."
        echo "# when every job is done: $(quoted "$@")"
        exit 0
    fi
    echo "# done: $what, $FAILED_SWEEPS sweep(s) with failed runs"
    if [[ $NO_ANALYSIS -eq 1 ]]; then
        echo "# analysis: $(quoted "$@")"
    else
        echo "## analysis: $(quoted "$@")"
        "$@"
    fi
    [[ $FAILED_SWEEPS -eq 0 ]] || exit 1
    exit 0
}
