#!/usr/bin/env bash
# One run of a sweep; both launchers (sweep.sh, sweep_slurm.sh) call it. See --help.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(dirname "$HERE")"
PY="${PYTHON:-python}"

usage() {
    cat <<EOF
usage: scripts/run_one.sh ALGO ENV SEED OUTPUT_DIR [EXTRA ARGS...]

Runs  python ALGO.py --env-id ENV --seed SEED --output-dir OUTPUT_DIR --run-name ENV__ALGO__SEED
      --threads 1 [EXTRA ARGS...]
with OMP_NUM_THREADS=1, stdout and stderr appended to OUTPUT_DIR/ENV__ALGO__SEED/run.log.

- Skips the run (exit 0) when that folder's result.json says completed: true.
- Continues an unfinished run from its checkpoint (adds --resume) when the folder has checkpoint.pt;
  redoes it from the start (adds --overwrite, which clears the previous attempt's files) otherwise.
- Holds OUTPUT_DIR/ENV__ALGO__SEED/.lock while it runs; if another attempt holds it, exits 75 at once.
- Writes the attempt's exit status to exit_code in the run folder; SIGTERM or SIGINT stops the run as
  Ctrl-C would (the script checkpoints, result.json says completed: false; the next attempt resumes).
- EXTRA ARGS go after the defaults, so they can override them (e.g. --threads 4); those it sets itself
  (--seed, --env-id, --output-dir, --run-name, --resume, --overwrite, in any spelling) are refused.
- Python: \$PYTHON if set, else \`python\` on PATH.

  -h, --help   this text

Prints one line when it starts (start NAME) and one when it ends: done / FAILED / skip / busy NAME ...
Exit status: 0 completed or skipped, 1 the run failed, 2 bad arguments, 75 running elsewhere.
EOF
}

die() { echo "run_one.sh: error: $*" >&2; exit 2; }

[[ "${1:-}" == "-h" || "${1:-}" == "--help" ]] && { usage; exit 0; }
[[ $# -ge 4 ]] || { usage >&2; die "expected ALGO ENV SEED OUTPUT_DIR, got $# argument(s)"; }
algo="${1%.py}" env_id="$2" seed="$3" output_dir="$4"
shift 4
script="$ROOT/$algo.py"
[[ -f "$script" && "$algo" != */* ]] || die "unknown algorithm script '$algo' (no $ROOT/$algo.py)"
[[ "$seed" =~ ^[0-9]+$ ]] || die "SEED must be a non-negative integer, got '$seed'"
[[ -n "$env_id" ]] || die "ENV is empty"

# An extra --seed or --env-id would silently override the run's own (and the folder's name): refused.
"$PY" "$HERE/sweep_state.py" extra-args run_one.sh "$@" || die "the arguments for the run hold flags run_one.sh sets"
name="$("$PY" "$HERE/sweep_state.py" name "$algo" "$env_id" "$seed")" || exit 2  # one spelling, sweep_state.py's
mkdir -p "$output_dir"
output_dir="$(cd "$output_dir" && pwd)"
run_dir="$output_dir/$name"
log="$run_dir/run.log"
mkdir -p "$run_dir"

# The lock is inherited by python, so it stays held as long as the run's process lives.
exec 9>>"$run_dir/.lock"
if ! flock -w 10 9; then
    echo "busy $name (process $(cat "$run_dir/.lock" 2>/dev/null || echo '?') holds $run_dir/.lock)"
    exit 75
fi
echo "$$" >"$run_dir/.lock"  # the holder's pid, which a refused writer names (the run writes its own over it)
# What the folder holds decides the attempt: the script refuses a folder with a run in it unless told to
# continue it (--resume, from its checkpoint) or to clear it (--overwrite).
next="$("$PY" "$HERE/sweep_state.py" next "$run_dir")"
mode=() note="" detail="${next#*$'\t'}"
case "${next%%$'\t'*}" in
    skip) echo "skip $name (already completed)"; exit 0 ;;
    resume) mode=(--resume); note=" (${detail%%;*})" ;;  # (resumable at iteration I/N)
    overwrite) mode=(--overwrite) ;;
esac

# From here on a SIGTERM, SIGINT or SIGHUP stops the run as Ctrl-C would: python gets one SIGINT (its
# KeyboardInterrupt writes result.json with completed: false). The trap is set before python starts, so
# a signal that comes early is not lost and leaves no python behind.
stop=0 forwarded=0 pid=""
forward() {
    stop=1
    if [[ -n "$pid" && $forwarded -eq 0 ]]; then forwarded=1; kill -INT "$pid" 2>/dev/null || true; fi
}
trap forward INT TERM HUP

# The previous attempt's status would describe this one. Its TensorBoard curves stay: a resumed run
# continues them, and --overwrite (the script's) clears them with the rest.
rm -f "$run_dir/exit_code"
cmd=("$PY" "$script" --env-id "$env_id" --seed "$seed" --output-dir "$output_dir" --run-name "$name"
    --threads 1 ${mode[@]+"${mode[@]}"} "$@")
printf '=== run_one %s on %s (pid %s):' "$(date '+%Y-%m-%dT%H:%M:%S')" "$(hostname)" "$$" >>"$log"
printf ' %q' "${cmd[@]}" >>"$log"
printf '\n' >>"$log"
echo "start $name$note"
start=$SECONDS

# Job control (set -m) gives python its own process group, so that a terminal's Ctrl-C reaches it once,
# through the trap, not twice. A shell started with SIGINT ignored (by nohup, say) passes that on, and
# python would then ignore Ctrl-C too: a one-line exec wrapper resets SIGINT to the default first.
reset_sigint=(-c 'import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); os.execvp(sys.argv[1], sys.argv[1:])')
status=130
if [[ $stop -eq 0 ]]; then
    set -m
    # RUN_LOCK_FD: the run takes this lock (common/lock.py), the one this attempt holds, rather than a second one
    RUN_LOCK_FD=9 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 "$PY" "${reset_sigint[@]}" "${cmd[@]}" >>"$log" 2>&1 </dev/null &
    pid=$!
    set +m
    [[ $stop -eq 1 ]] && forward  # a signal came between the fork and `pid=$!`
    set +e
    while :; do
        wait "$pid"
        status=$?
        kill -0 "$pid" 2>/dev/null || break  # wait returned because of a trapped signal: keep waiting
    done
    set -e
fi
trap - INT TERM HUP

echo "$status" >"$run_dir/exit_code.tmp" && mv -f "$run_dir/exit_code.tmp" "$run_dir/exit_code"
echo "=== run_one: exit status $status after $((SECONDS - start)) s" >>"$log"
exec 9>&-  # release the lock, or the check below would see this attempt as still running
if [[ $status -eq 75 ]]; then  # the run found the folder held by a process outside the sweeps (common/lock.py)
    echo "busy $name (another process holds $run_dir/.lock; log: $log)"
    exit 75
fi
if state="$("$PY" "$HERE/sweep_state.py" check "$run_dir")"; then
    echo "done $name in $((SECONDS - start)) s (${state#*$'\t'})"
    exit 0
fi
detail="${state#*$'\t'}"
echo "FAILED $name (exit $status after $((SECONDS - start)) s): ${detail#"exit $status: "} (log: $log)"
exit 1
