#!/usr/bin/env bash
# A seed sweep on one machine: every (algo, env, seed) through scripts/run_one.sh, N at a time. See --help.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/sweep_lib.sh"

usage() {
    cat <<EOF
usage: scripts/sweep.sh --algos "A B" --envs "E F" --seeds S [--jobs N] [--output-dir DIR] [--dry-run] [-- ARGS...]

Runs each (algo, env, seed) of the grid not yet completed through scripts/run_one.sh, N at a time, an unfinished
one from its checkpoint (re-running a sweep runs what is left); a line as each run ends, then the state of all
(scripts/sweep_status.sh DIR). Logs: DIR/{env}__{algo}__{seed}/run.log.

$COMMON_FLAGS_HELP
  --jobs N            runs at a time (default: the number of cores, $(nproc))
  --dry-run           print the runs it would start, start none
$COMMON_TAIL_HELP

Exit status: 0 every run completed, 1 one not (failed, or running in another sweep), 2 bad arguments, 130
interrupted (Ctrl-C or SIGTERM stops the runs, which checkpoint). Needs bash 5.1.
EOF
}

JOBS="$(nproc)"
FLAGS[--jobs]=JOBS
parse_flags "$@"
require_positive_int --jobs "$JOBS"
((BASH_VERSINFO[0] * 100 + BASH_VERSINFO[1] >= 501)) || die "needs bash 5.1 or newer (wait -p), not $BASH_VERSION"
make_grid
pending run

# A Ctrl-C reaches this script only (a script's background commands ignore SIGINT): stop() passes a SIGTERM on.
declare -A running=()  # pid -> run name
started=0 completed=0 failed=0 interrupted=0 t0=$SECONDS
stop() {
    interrupted=1
    echo "sweep: interrupted; stopping the runs in progress" >&2
    kill -TERM "${!running[@]}" 2>/dev/null || true
}
trap stop INT TERM HUP
[[ $DRY_RUN -eq 1 ]] && echo "# dry run: $NOTE; $N_TODO to run, $JOBS at a time, in $OUTPUT_DIR" \
    || echo "sweep: $NOTE; running $N_TODO, $JOBS at a time, in $OUTPUT_DIR"
# reap: wait for a run_one.sh to end, count it, print a line (and FAILED for one killed: it could not say so)
reap() {
    local pid="" status=0 name
    wait -n -p pid || status=$?
    [[ -n "${pid:-}" ]] || return 0  # a trapped signal ended the wait (and unset pid)
    name="${running[$pid]}"
    unset "running[$pid]"
    case $status in
        0) completed=$((completed + 1)) ;;
        75) ;;  # running elsewhere, as run_one.sh said
        *) failed=$((failed + 1))
           [[ $status -le 128 ]] || echo "FAILED $name: run_one.sh killed (SIG$(kill -l $((status - 128))))" ;;
    esac
    printf '[%s] done %d/%d | running %d | failed %d | left %d | %s\n' "$(date +%H:%M:%S)" "$completed" "$N_TODO" \
        "${#running[@]}" "$failed" "$((N_TODO - started))" "$name"
}
while IFS=$'\t' read -r algo env seed name; do
    cmd=("$HERE/run_one.sh" "$algo" "$env" "$seed" "$OUTPUT_DIR" ${EXTRA[@]+"${EXTRA[@]}"})
    [[ $DRY_RUN -eq 0 ]] || { [[ $interrupted -eq 0 ]] || break; quoted "${cmd[@]}"; continue; }
    while [[ ${#running[@]} -ge $JOBS ]]; do reap; done
    [[ $interrupted -eq 0 ]] || break
    "${cmd[@]}" </dev/null &
    running[$!]="$name" started=$((started + 1))
done <<<"$TODO"
[[ $DRY_RUN -eq 0 ]] || exit $((interrupted ? 130 : 0))
while [[ ${#running[@]} -gt 0 ]]; do reap; done
trap - INT TERM HUP

elapsed=$((SECONDS - t0)) busy=$((started - completed - failed))
summary="summary: $completed of $N_TODO runs completed in $((elapsed / 60)) min $((elapsed % 60)) s, $failed failed"
[[ $busy -eq 0 ]] || summary+=", $busy skipped (running elsewhere)"
[[ $interrupted -eq 0 ]] || summary+=" (interrupted)"
printf '\n%s\n' "$summary"
status=0 && report || status=1
exit $((interrupted ? 130 : status))
