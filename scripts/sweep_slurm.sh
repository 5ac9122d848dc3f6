#!/usr/bin/env bash
# A seed sweep on a SLURM cluster: one job array, task i = the i-th (algo, env, seed) still to run. See --help.
set -euo pipefail
source "$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)/sweep_lib.sh"

usage() {
    cat <<EOF
usage: scripts/sweep_slurm.sh --algos "A B" --envs "E F" --seeds S [--output-dir DIR] [--dry-run]
           [--partition P] [--time T] [--mem M] [--cpus-per-task C] [--max-concurrent K]
           [--job-name NAME] [--signal-seconds S] [--sbatch-args "..."] [-- EXTRA ARGS...]

Writes DIR/slurm/sweep_TIMESTAMP.sbatch, one job array whose task i runs the i-th (algo, env, seed) of
the grid that is not yet completed (nor running) through scripts/run_one.sh (one torch thread, the log in
DIR/{env}__{algo}__{seed}/run.log, SLURM's own output in DIR/slurm/), and submits it with sbatch.
Re-submitting the same sweep submits only the runs not yet completed. DIR, the repository and the python
(\$PYTHON, else \`python\` on PATH, recorded by absolute path) must be visible from the compute nodes.

A task whose time limit comes does not lose its run: SLURM signals the batch script --signal-seconds
before the limit, the run writes its checkpoint and stops, and the task requeues itself (scontrol
requeue); in its next allocation run_one.sh continues the run (--resume). A task cancelled with scancel
is not requeued (its run still checkpoints: re-submitting the sweep continues it).

$COMMON_FLAGS_HELP
  --partition P       sbatch --partition (default: the cluster's default partition)
  --time T            sbatch --time per run, e.g. 12:00:00 (default: the partition's limit)
  --mem M             sbatch --mem per run, e.g. 4G (default: the cluster's default)
  --cpus-per-task C   sbatch --cpus-per-task (default: 1; a run uses one torch thread, see -- --threads)
  --max-concurrent K  at most K tasks of the array at a time (--array=...%K)
  --job-name NAME     the SLURM job name (default: sweep-\$(basename DIR))
  --signal-seconds S  signal a task S seconds before its time limit, to checkpoint and requeue (default:
                      120; SLURM may signal up to a minute early, so --time must exceed S + 60 s;
                      0: no signal, no requeue)
  --sbatch-args "..."  more sbatch options, e.g. "--account=rl --qos=normal"
  --dry-run           print the sbatch script(s); write and submit nothing
$COMMON_TAIL_HELP

Arrays larger than the cluster's MaxArraySize (scontrol show config; 1001 by default) are split into
several arrays (then --max-concurrent holds for each array).
Check progress with: scripts/sweep_status.sh DIR   (and squeue --me)

Example (the paper's main table: 8 x 13 x 10 = 1040 runs of 6.4M steps each):
  scripts/sweep_slurm.sh --algos "ppo_trajkl alphappo espo rpo spo spu trpo tr_ppo_rb" \\
      --envs paper --seeds 10 --output-dir /shared/runs/table2 --time 24:00:00 --mem 4G --max-concurrent 200
EOF
}

# no_control_chars FLAG VALUE: values end up in the batch script, where a newline would add a line of its
# own (an #SBATCH option, a command); no path or SLURM option needs a CR, a tab or any control character.
no_control_chars() {
    [[ "$2" != *[[:cntrl:]]* ]] || die "$1 holds a control character (newline, CR, tab, ...): $(printf '%q' "$2")"
}

# sbatch_quoted VALUE: VALUE for an #SBATCH line, which sbatch parses itself: in double quotes (outside
# them, a space ends the value and a # starts a comment), with \ and " escaped by a backslash.
sbatch_quoted() {
    local v="${1//\\/\\\\}"
    v="${v//\"/\\\"}"
    printf '"%s"' "$v"
}

# time_limit_seconds T: sbatch's --time in seconds (MINUTES, MINUTES:SECONDS, HOURS:MINUTES:SECONDS,
# DAYS-HOURS, DAYS-HOURS:MINUTES, DAYS-HOURS:MINUTES:SECONDS; 0 means no limit).
time_limit_seconds() {
    local t="$1" days=0 a b c
    if [[ "$t" == *-* ]]; then
        days="${t%%-*}" && IFS=: read -r a b c <<<"${t#*-}"
        echo $(( ((10#$days * 24 + 10#$a) * 60 + 10#${b:-0}) * 60 + 10#${c:-0} ))
    else
        IFS=: read -r a b c <<<"$t"
        if [[ -z "$b" ]]; then echo $(( 10#$a * 60 ))
        elif [[ -z "$c" ]]; then echo $(( 10#$a * 60 + 10#$b ))
        else echo $(( (10#$a * 60 + 10#$b) * 60 + 10#$c )); fi
    fi
}

PARTITION="" TIME="" MEM="" CPUS=1 MAX_CONCURRENT="" JOB_NAME="" SBATCH_ARGS="" SIGNAL_SECONDS=120
while [[ $# -gt 0 ]]; do
    parse_common_flag "$@"
    if [[ $SHIFT -eq 0 ]]; then
        case "$1" in
            -h|--help) usage; exit 0 ;;
            --partition|--time|--mem|--cpus-per-task|--max-concurrent|--job-name|--sbatch-args|--signal-seconds)
                [[ $# -ge 2 && -n "$2" ]] || die "$1 needs a value"
                no_control_chars "$1" "$2"
                case "$1" in
                    --partition) PARTITION="$2" ;; --time) TIME="$2" ;; --mem) MEM="$2" ;;
                    --cpus-per-task) CPUS="$2" ;; --max-concurrent) MAX_CONCURRENT="$2" ;;
                    --job-name) JOB_NAME="$2" ;; --sbatch-args) SBATCH_ARGS="$2" ;;
                    --signal-seconds) SIGNAL_SECONDS="$2" ;;
                esac
                SHIFT=2 ;;
            *) die "unknown flag '$1' (see --help; arguments for the runs go after --)" ;;
        esac
    fi
    shift "$SHIFT"
done
require_positive_int --cpus-per-task "$CPUS"
[[ "$SIGNAL_SECONDS" =~ ^[0-9]+$ && ${#SIGNAL_SECONDS} -le 5 && $SIGNAL_SECONDS -le 65535 ]] \
    || die "--signal-seconds must be an integer from 0 to 65535, got '$SIGNAL_SECONDS'"
no_control_chars --output-dir "$OUTPUT_DIR"
# SLURM's file-name patterns (%A_%a below) are all off in a name that holds a backslash
[[ "$OUTPUT_DIR" != *\\* ]] || die "--output-dir may not hold a backslash (SLURM's --output patterns would break)"
for arg in ${EXTRA[@]+"${EXTRA[@]}"}; do no_control_chars "-- ARGS" "$arg"; done
no_control_chars "the path of the repository" "$HERE"
[[ -z "$MAX_CONCURRENT" ]] || require_positive_int --max-concurrent "$MAX_CONCURRENT"
[[ -z "$TIME" || "$TIME" =~ ^([0-9]{1,5}-)?[0-9]{1,7}(:[0-9]{1,7}){0,2}$ ]] \
    || die "--time must look like MINUTES, HH:MM:SS or D-HH:MM:SS, got '$TIME'"
# A limit that leaves no time after the signal (sent up to a minute early) would have every allocation of a
# requeued task signalled as it starts, and the run would requeue forever without progress.
if [[ -n "$TIME" && $SIGNAL_SECONDS -gt 0 ]]; then
    limit_s=$(time_limit_seconds "$TIME")
    [[ $limit_s -eq 0 || $limit_s -gt $((SIGNAL_SECONDS + 60)) ]] \
        || die "--time $TIME ($limit_s s) leaves no time to run: the signal comes --signal-seconds" \
            "($SIGNAL_SECONDS) before the limit and SLURM may send it up to 60 s earlier; raise --time" \
            "above $((SIGNAL_SECONDS + 60)) s or lower --signal-seconds"
fi
[[ -z "$MEM" || "$MEM" =~ ^[0-9]+[KMGT]?$ ]] || die "--mem must look like 4G or 4000M, got '$MEM'"
make_grid
base="$(basename "$OUTPUT_DIR")"
[[ -n "$JOB_NAME" ]] || JOB_NAME="sweep-${base//[^A-Za-z0-9._-]/_}"  # a folder's name may hold anything
[[ "$JOB_NAME" =~ ^[A-Za-z0-9._-]+$ ]] || die "--job-name may hold letters, digits and ._- only, got '$JOB_NAME'"
if [[ $DRY_RUN -eq 0 ]]; then
    command -v sbatch >/dev/null || die "sbatch not found: is this a SLURM login node? (--dry-run prints the script)"
fi
pending_runs
n_todo=$(grep -c . <<<"$TODO" || true)
# Tasks of an earlier submission still queued would run a second time: harmless (run_one.sh skips a run
# that is completed or holds its lock), but worth knowing; `scancel --name=NAME` cancels them.
if command -v squeue >/dev/null && queued="$(squeue -h --name="$JOB_NAME" -o %i 2>/dev/null | tr '\n' ' ')" \
    && [[ -n "${queued// /}" ]]; then
    echo "sweep_slurm: warning: jobs named $JOB_NAME are still in the queue (${queued% }); runs they have" \
        "not started yet are submitted again (a duplicate skips itself: run_one.sh)" >&2
fi
note="$N_TOTAL runs, $N_DONE already completed"
[[ $N_RUNNING -gt 0 ]] && note+=", $N_RUNNING running (not submitted again)"

if [[ $DRY_RUN -eq 0 ]]; then
    mkdir -p "$OUTPUT_DIR/slurm"
    "$PY" "$HERE/sweep_state.py" record "$OUTPUT_DIR" <<<"$GRID"
fi
if [[ $n_todo -eq 0 ]]; then
    echo "sweep_slurm: $note: nothing to submit"
    [[ $DRY_RUN -eq 1 ]] && exit 0
    "$PY" "$HERE/sweep_state.py" report "$OUTPUT_DIR" --grid - <<<"$GRID" && exit 0 || exit 1
fi

# The python the runs use, by absolute path: a compute node need not see this shell's PATH.
python_path="$(command -v "$PY")"
[[ "$python_path" == /* ]] || python_path="$(realpath "$python_path")"
no_control_chars "the python path (\$PYTHON)" "$python_path"

# MaxArraySize bounds the array's indices; larger sweeps become several arrays.
chunk=1001
if [[ $DRY_RUN -eq 0 ]] && max="$(scontrol show config 2>/dev/null | awk '$1 == "MaxArraySize" {print $3}')" \
    && [[ "$max" =~ ^[0-9]+$ && $max -gt 0 ]]; then
    chunk=$max
fi

# sbatch_script FIRST COUNT: the script of the array over TODO lines FIRST+1 .. FIRST+COUNT. Every value
# from the command line is quoted: sbatch_quoted on #SBATCH lines, printf %q (quoted) in bash lines.
sbatch_script() {
    local first=$1 count=$2 algo env seed name
    echo "#!/bin/bash"
    echo "#SBATCH --job-name=$(sbatch_quoted "$JOB_NAME")"
    echo "#SBATCH --array=0-$((count - 1))${MAX_CONCURRENT:+%$MAX_CONCURRENT}"
    echo "#SBATCH --ntasks=1"
    echo "#SBATCH --cpus-per-task=$CPUS"
    [[ -n "$PARTITION" ]] && echo "#SBATCH --partition=$(sbatch_quoted "$PARTITION")"
    [[ -n "$TIME" ]] && echo "#SBATCH --time=$(sbatch_quoted "$TIME")"
    [[ -n "$MEM" ]] && echo "#SBATCH --mem=$(sbatch_quoted "$MEM")"
    echo "#SBATCH --output=$(sbatch_quoted "${OUTPUT_DIR//%/%%}/slurm/%A_%a.out")"  # %% is a plain % there
    echo "#SBATCH --open-mode=append"  # a requeued task adds to its output instead of truncating it
    if [[ $SIGNAL_SECONDS -gt 0 ]]; then
        echo "#SBATCH --requeue"
        echo "#SBATCH --signal=B:USR1@$SIGNAL_SECONDS"
    fi
    echo "# Written by scripts/sweep_slurm.sh on $(date '+%Y-%m-%d %H:%M:%S'): $count of the sweep's $N_TOTAL runs."
    echo "# Task i runs the i-th (algo env seed run-name) below; each run's log is in its run folder (run.log)."
    echo "set -euo pipefail"
    echo "export PYTHON=$(printf '%q' "$python_path")"
    echo "output_dir=$(printf '%q' "$OUTPUT_DIR")"
    echo "tasks=("
    sed -n "$((first + 1)),$((first + count))p" <<<"$TODO" | while IFS=$'\t' read -r algo env seed name; do
        echo "    \"$algo $env $seed $name\""  # plain words: sweep_state.py grid checked them
    done
    echo ")"
    echo 'read -r algo env seed name <<<"${tasks[$SLURM_ARRAY_TASK_ID]}"'
    echo "run_one=($(quoted "$HERE/run_one.sh") \"\$algo\" \"\$env\" \"\$seed\" $(quoted "$OUTPUT_DIR" ${EXTRA[@]+"${EXTRA[@]}"}))"
    cat <<'EOF'

# SLURM sends USR1 (--signal) shortly before the time limit; scancel sends TERM. Either way run_one.sh gets
# a TERM (python then writes its checkpoint and stops); after USR1 only, the task requeues itself, and in
# its next allocation run_one.sh continues the run from the checkpoint. A run with no checkpoint yet is
# not requeued: it would start again from scratch and meet the same limit.
stopped=0 requeue=0 pid=""
stop() {
    stopped=1 requeue=$((requeue | $1))
    if [[ -n "$pid" ]]; then kill -TERM "$pid" 2>/dev/null || true; fi
}
trap 'stop 1' USR1
trap 'stop 0' TERM INT
"${run_one[@]}" &
pid=$!
if [[ $stopped -eq 1 ]]; then kill -TERM "$pid" 2>/dev/null || true; fi  # a signal came before `pid=$!`
status=0
while :; do
    wait "$pid" && status=0 || status=$?
    kill -0 "$pid" 2>/dev/null || break  # wait returned because of a trapped signal: keep waiting
done
if [[ $requeue -eq 1 && $status -ne 0 ]]; then
    if [[ -f "$output_dir/$name/checkpoint.pt" ]]; then
        echo "sweep_slurm: time limit near: $name checkpointed; requeueing job $SLURM_JOB_ID"
        scontrol requeue "$SLURM_JOB_ID"  # this array task's own job id
    else
        echo "sweep_slurm: time limit near and $name has no checkpoint yet: not requeued (raise --time)" >&2
    fi
fi
exit "$status"
EOF
}

stamp="$(date +%Y%m%d-%H%M%S)"
first=0 part=0
[[ $DRY_RUN -eq 1 ]] && echo "# dry run: $note; $n_todo to submit" || echo "sweep_slurm: $note; submitting $n_todo"
while [[ $first -lt $n_todo ]]; do
    count=$((n_todo - first < chunk ? n_todo - first : chunk))
    part=$((part + 1))
    if [[ $DRY_RUN -eq 1 ]]; then
        sbatch_script "$first" "$count"
    else
        file="$OUTPUT_DIR/slurm/sweep_${stamp}_$part.sbatch"
        sbatch_script "$first" "$count" >"$file"
        # shellcheck disable=SC2086  # --sbatch-args is split into words on purpose
        job="$(sbatch --parsable $SBATCH_ARGS "$file")"
        echo "submitted job array ${job%%;*} ($count tasks): $file"
    fi
    first=$((first + count))
done
[[ $DRY_RUN -eq 1 ]] || echo "progress: scripts/sweep_status.sh $(quoted "$OUTPUT_DIR")   (and: squeue --me)"
