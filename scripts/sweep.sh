#!/usr/bin/env bash
# A seed sweep on one machine: every (algo, env, seed) through scripts/run_one.sh, N at a time. See --help.
set -euo pipefail
source "$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/sweep_lib.sh"

usage() {
    cat <<EOF
usage: scripts/sweep.sh --algos "A B" --envs "E F" --seeds S [--jobs N] [--output-dir DIR] [--dry-run]
                        [-- EXTRA ARGS...]

Runs every (algo, env, seed) of the grid through scripts/run_one.sh, N runs at a time (xargs -P), each
with one torch thread and its log in DIR/{env}__{algo}__{seed}/run.log. Runs whose result.json says
completed: true are skipped, so re-running a sweep runs only what is left (after a crash, a failed run,
a Ctrl-C, or with more seeds). Prints progress as runs end, then a summary naming every failed run with
its log path.

$COMMON_FLAGS_HELP
  --jobs N            runs at a time (default: the number of cores, $(nproc))
  --dry-run           print what would be run, run nothing
$COMMON_TAIL_HELP

Exit status: 0 when every run of the grid is completed, 1 when one is not (failed, or running in
another sweep), 2 on bad arguments, 130 when interrupted (Ctrl-C or SIGTERM stops the runs in progress,
their result.json says completed: false; re-running the sweep resumes them from their checkpoints).

Example (the paper's main table, Table 2):
  scripts/sweep.sh --algos "ppo_trajkl alphappo espo rpo spo spu trpo tr_ppo_rb" \\
      --envs paper --seeds 10 --output-dir runs/table2
  scripts/sweep_status.sh runs/table2
EOF
}

JOBS="$(nproc)"
while [[ $# -gt 0 ]]; do
    parse_common_flag "$@"
    if [[ $SHIFT -eq 0 ]]; then
        case "$1" in
            -h|--help) usage; exit 0 ;;
            --jobs) [[ $# -ge 2 ]] || die "--jobs needs a value"; JOBS="$2"; SHIFT=2 ;;
            --jobs=*) JOBS="${1#*=}"; SHIFT=1 ;;
            *) die "unknown flag '$1' (see --help; arguments for the runs go after --)" ;;
        esac
    fi
    shift "$SHIFT"
done
require_positive_int --jobs "$JOBS"
make_grid
pending_runs
n_todo=$(grep -c . <<<"$TODO" || true)
note="$N_TOTAL runs, $N_DONE already completed"
[[ $N_RUNNING -gt 0 ]] && note+=", $N_RUNNING running elsewhere (not started again)"

if [[ $DRY_RUN -eq 1 ]]; then
    echo "# dry run: $note; $n_todo to run, $JOBS at a time, in $OUTPUT_DIR"
    while IFS=$'\t' read -r algo env seed _; do
        [[ -n "$algo" ]] && quoted "$HERE/run_one.sh" "$algo" "$env" "$seed" "$OUTPUT_DIR" ${EXTRA[@]+"${EXTRA[@]}"}
    done <<<"$TODO"
    exit 0
fi

mkdir -p "$OUTPUT_DIR"
"$PY" "$HERE/sweep_state.py" record "$OUTPUT_DIR" <<<"$GRID"
report() { "$PY" "$HERE/sweep_state.py" report "$OUTPUT_DIR" --grid - <<<"$GRID"; }
if [[ $n_todo -eq 0 ]]; then
    echo "sweep: $note: nothing to run"
    report && exit 0 || exit 1
fi
echo "sweep: $note; running $n_todo, $JOBS at a time, in $OUTPUT_DIR"

tmp="$(mktemp -d)"
tasks="$tmp/tasks" events="$tmp/events"
: >"$tasks"
while IFS=$'\t' read -r algo env seed name; do  # NUL-separated words: xargs -0 -n passes them verbatim
    printf '%s\0' "$name" "$algo" "$env" "$seed" "$OUTPUT_DIR" ${EXTRA[@]+"${EXTRA[@]}"} >>"$tasks"
done <<<"$TODO"
mkfifo "$events"

# xargs stops starting commands once one dies of a signal or exits 255, so one `kill -9` (or the OOM
# killer) of a run_one.sh would end the sweep. Each run_one.sh goes through this wrapper, which turns such
# an end into a plain status 1 and prints the FAILED line run_one.sh could not. Its trap (a handler, not
# an ignore, which run_one.sh would inherit) keeps it alive through the sweep's SIGTERM to wait for the run.
# shellcheck disable=SC2016  # expanded by the wrapper's bash, not here
wrapper='trap : INT TERM HUP
run_one=$1 name=$2
shift 2
status=0
"$run_one" "$@" || status=$?
if [[ $status -gt 128 || $status -eq 255 ]]; then
    reason="exit $status"
    [[ $status -gt 128 ]] && reason="killed (SIG$(kill -l $((status - 128)) 2>/dev/null || echo $((status - 128))))"
    echo "FAILED $name: run_one.sh $reason"
    exit 1
fi
exit $status'

# xargs and the runs get their own process group (job control, set -m; unlike a plain `&` it also leaves
# their SIGINT alone): a Ctrl-C reaches this script only, which stops them with SIGTERM (run_one.sh turns
# it into the run's KeyboardInterrupt) and still reports what happened.
set -m
xargs -0 -r -n $((5 + ${#EXTRA[@]})) -P "$JOBS" bash -c "$wrapper" run_one_wrapper "$HERE/run_one.sh" \
    <"$tasks" >"$events" &
xargs_pid=$!
set +m
interrupted=0
stop() {
    interrupted=1
    echo "sweep: interrupted; stopping the runs in progress" >&2
    kill -TERM -- "-$xargs_pid" 2>/dev/null || true
}
trap stop INT TERM HUP

started=0 completed=0 failed=0 busy=0 t0=$SECONDS
while :; do
    status=0
    IFS= read -r line || status=$?
    if [[ $status -gt 128 ]]; then continue; fi  # a trapped signal interrupted read: keep reading
    if [[ $status -ne 0 ]]; then break; fi  # end of file: xargs and every run have exited
    case "$line" in
        start\ *) started=$((started + 1)); continue ;;
        done\ *|skip\ *) completed=$((completed + 1)) ;;
        busy\ *) busy=$((busy + 1)); started=$((started + 1)) ;;
        FAILED\ *) failed=$((failed + 1)) ;;
    esac
    running=$((started - completed - failed - busy))
    left=$((n_todo - started))
    printf '[%s] done %d/%d | running %d | failed %d | left %d | %s\n' "$(date +%H:%M:%S)" \
        "$completed" "$n_todo" "$running" "$failed" "$left" "$line"
done <"$events"
set +e
wait "$xargs_pid"
set -e
trap - INT TERM HUP
rm -rf "$tmp"

elapsed=$((SECONDS - t0))
echo
summary="summary: $completed of $n_todo runs completed in $((elapsed / 60)) min $((elapsed % 60)) s, $failed failed"
[[ $busy -gt 0 ]] && summary+=", $busy skipped (running elsewhere)"
[[ $interrupted -eq 1 ]] && summary+=" (interrupted)"
echo "$summary"
set +e
report
all_completed=$?
set -e
[[ $interrupted -eq 1 ]] && exit 130
[[ $all_completed -eq 0 ]] || exit 1
