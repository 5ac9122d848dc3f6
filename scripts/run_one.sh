#!/usr/bin/env bash
# One run of a sweep, as every launcher (and tune.py) starts it. See --help.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/sweep_lib.sh"

usage() {
    cat <<EOF
usage: scripts/run_one.sh ALGO ENV SEED OUTPUT_DIR [EXTRA ARGS...]

Runs python ALGO.py --env-id ENV --seed SEED --output-dir OUTPUT_DIR --run-name ENV__ALGO__SEED --threads 1
EXTRA ARGS (python: \$PYTHON, else \`python\`; OMP_NUM_THREADS=1), its output appended to the run folder's run.log,
holding the folder's .lock; EXTRA ARGS may not set what it sets. Skips a completed run, resumes an unfinished one
from its checkpoint (--resume), redoes one without (--overwrite). SIGTERM, SIGINT and SIGHUP stop the run as Ctrl-C
would (it checkpoints); SIGUSR1, SLURM's warning of the time limit, also requeues the SLURM job if the run got
further than the checkpoint it started from.

  -h, --help   this text

Prints "start NAME", then "done", "FAILED", "skip" or "busy NAME ...". Exit status: 0 completed or skipped, 1
failed, 2 bad arguments, 75 another process holds the run folder; python's own goes to OUTPUT_DIR/NAME/exit_code.
EOF
}

[[ "${1:-}" == -h || "${1:-}" == --help ]] && { usage; exit 0; }
[[ $# -ge 4 ]] || { usage >&2; die "expected ALGO ENV SEED OUTPUT_DIR, got $# argument(s)"; }
algo="${1%.py}" env_id="$2" seed="$3" output_dir="$4"
shift 4
script="$ROOT/$algo.py"
[[ -f "$script" && "$algo" != */* ]] || die "unknown algorithm script '$algo' (no $ROOT/$algo.py)"
[[ -n "$env_id" ]] || die "ENV is empty"
# the run's name, as every tool spells it; an extra --seed or --env-id (overriding the run's own) is refused
name="$("$PY" "$HERE/sweep_state.py" name "$algo" "$env_id" "$seed" -- "$@")" || exit 2
mkdir -p "$output_dir/$name"
output_dir="$(cd "$output_dir" && pwd)"
run_dir="$output_dir/$name" log="$output_dir/$name/run.log" lock="$output_dir/$name/.lock"

# Held while the run's python lives: it inherits fd 9 and takes this very lock (common/files.py, RUN_LOCK_FD).
exec 9>>"$lock"
flock -w 10 9 || { echo "busy $name (process $(cat "$lock" 2>/dev/null || echo '?') holds $lock)"; exit 75; }
echo "$$" >"$lock"  # the holder's pid, which a refused writer names (the run writes its own over it)
# The script refuses a folder with a run in it unless told to continue it (--resume) or to clear it (--overwrite).
state="$("$PY" "$HERE/sweep_state.py" check --held "$run_dir")" || [[ $? -eq 1 ]] || die "cannot read $run_dir"
mode=() note="" detail="${state#*$'\t'}"
checkpointed() { [[ "$1" =~ ^resumable.resumable\ at\ iteration\ ([0-9]+)/ ]] && echo "${BASH_REMATCH[1]}" || echo 0; }
from="$(checkpointed "$state")"  # the iteration this attempt starts from
case "${state%%$'\t'*}" in
    completed) echo "skip $name (already completed)"; exit 0 ;;
    resumable) mode=(--resume) note=" (${detail%%;*})" ;;  # (resumable at iteration I/N)
    failed) [[ -z "$(ls -A "$run_dir" | grep -vxE 'run\.log|\.lock|exit_code(\.tmp)?')" ]] || mode=(--overwrite) ;;
    *) die "cannot read $run_dir: $state" ;;  # never --overwrite on a state not understood
esac

# SIGTERM, SIGINT, SIGHUP, SIGUSR1: python gets a SIGTERM (it checkpoints). Trapped before it starts: none is lost.
stop=0 requeue=0 pid=""
forward() { stop=1; [[ -z "$pid" ]] || kill -TERM "$pid" 2>/dev/null || true; }
trap forward INT TERM HUP
trap 'requeue=1; forward' USR1

# The previous attempt's status would describe this one (its TensorBoard curves stay: a resumed run continues them).
rm -f "$run_dir/exit_code"
cmd=("$PY" "$script" --env-id "$env_id" --seed "$seed" --output-dir "$output_dir" --run-name "$name"
    --threads 1 ${mode[@]+"${mode[@]}"} "$@")
echo "=== run_one $(date '+%Y-%m-%dT%H:%M:%S') on $(hostname) (pid $$): $(quoted "${cmd[@]}")" >>"$log"
echo "start $name$note"
start=$SECONDS status=130
if [[ $stop -eq 0 ]]; then
    set -m  # python in a process group of its own: a terminal's Ctrl-C reaches it once, through the trap
    RUN_LOCK_FD=9 OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 "${cmd[@]}" >>"$log" 2>&1 </dev/null &
    pid=$!
    set +m
    [[ $stop -eq 0 ]] || forward  # a signal came between the fork and `pid=$!`
    while :; do
        wait "$pid" && status=0 || status=$?
        kill -0 "$pid" 2>/dev/null || break  # wait returned because of a trapped signal: keep waiting
    done
fi
trap - INT TERM HUP USR1

echo "$status" >"$run_dir/exit_code.tmp" && mv -f "$run_dir/exit_code.tmp" "$run_dir/exit_code"
echo "=== run_one: exit status $status after $((SECONDS - start)) s" >>"$log"
exec 9>&-  # release the lock, or the check below would see this attempt as still running
if state="$("$PY" "$HERE/sweep_state.py" check "$run_dir")"; then
    echo "done $name in $((SECONDS - start)) s (${state#*$'\t'})"
    exit 0
fi
detail="${state#*$'\t'}"
echo "FAILED $name (exit $status after $((SECONDS - start)) s): ${detail#"exit $status: "} (log: $log)"
# After SLURM's warning (sweep_slurm.sh), the job's next allocation resumes the run, if this one got further: a
# time limit too short for an iteration would otherwise requeue it forever.
if [[ $requeue -eq 1 && -n "${SLURM_JOB_ID:-}" && $(checkpointed "$state") -gt $from ]]; then
    echo "sweep_slurm: time limit near: $name checkpointed (${detail%%;*}); requeueing job $SLURM_JOB_ID"
    scontrol requeue "$SLURM_JOB_ID"  # this array task's own job id
elif [[ $requeue -eq 1 && -n "${SLURM_JOB_ID:-}" ]]; then  # in SLURM's output and in the run's log
    echo "sweep_slurm: time limit near and $name got no further than iteration $from: not requeued (raise --time)" \
        | tee -a "$log" >&2
fi
exit 1
