#!/usr/bin/env bash
# A seed sweep on a SLURM cluster: one job array, task i = the i-th (algo, env, seed) still to run. See --help.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/sweep_lib.sh"

usage() {
    cat <<EOF
usage: scripts/sweep_slurm.sh --algos "A B" --envs "E F" --seeds S [--output-dir DIR] [--dry-run]
           [--partition P] [--time T] [--mem M] [--cpus-per-task C] [--max-concurrent K]
           [--job-name NAME] [--signal-seconds S] [--sbatch-args "..."] [-- ARGS...]

Submits a SLURM job array (DIR/slurm/sweep_TIMESTAMP_K.sbatch; several at the cluster's MaxArraySize) whose task
i runs, through scripts/run_one.sh, the i-th (algo, env, seed) of the grid neither completed nor running; an
unfinished run resumes from its checkpoint, so re-submitting runs what is left. --signal-seconds before its time
limit a task's run checkpoints and the task requeues itself (not after scancel). Logs: DIR/{env}__{algo}__{seed}/
run.log, SLURM's in DIR/slurm/. DIR, the repository and the python (\$PYTHON, else \`python\`) must be visible
from the compute nodes.

$COMMON_FLAGS_HELP
  --partition P       sbatch --partition (default: the cluster's default partition)
  --time T            sbatch --time per run, e.g. 12:00:00 (default: the partition's limit)
  --mem M             sbatch --mem per run, e.g. 4G (default: the cluster's default)
  --cpus-per-task C   sbatch --cpus-per-task (default: 1; a run uses one torch thread, see -- --threads)
  --max-concurrent K  at most K tasks of an array at a time (--array=...%K)
  --job-name NAME     the SLURM job name (default: sweep-\$(basename DIR))
  --signal-seconds S  signal a task S seconds before its time limit (default: 120; SLURM may signal up to a
                      minute early, so --time must exceed S + 60 s; 0: no signal, no requeue)
  --sbatch-args "..."  more sbatch options, e.g. "--account=rl --qos=normal"
  --dry-run           print the sbatch script(s); write and submit nothing
$COMMON_TAIL_HELP

Progress: scripts/sweep_status.sh DIR (and squeue --me). Table 2 at the paper's scale, 1040 runs:
  scripts/sweep_slurm.sh --algos "ppo_trajkl alphappo espo rpo spo spu trpo tr_ppo_rb" --envs paper \\
      --seeds 10 --output-dir ~/runs/table2 --time 24:00:00 --mem 4G --max-concurrent 200
EOF
}

PARTITION="" TIME="" MEM="" CPUS=1 MAX_CONCURRENT="" JOB_NAME="" SBATCH_ARGS="" SIGNAL_SECONDS=120
FLAGS+=([--partition]=PARTITION [--time]=TIME [--mem]=MEM [--cpus-per-task]=CPUS [--max-concurrent]=MAX_CONCURRENT
    [--job-name]=JOB_NAME [--sbatch-args]=SBATCH_ARGS [--signal-seconds]=SIGNAL_SECONDS)
parse_flags "$@"
# Values end up in the batch script, where a newline would add a line (an #SBATCH option, a command) of its own.
no_control_chars() { [[ "$2" != *[[:cntrl:]]* ]] || die "$1 holds a control character (newline, CR, tab, ...): $(printf '%q' "$2")"; }
for flag in "${!FLAGS[@]}"; do var="${FLAGS[$flag]%=*}" && no_control_chars "$flag" "${!var}"; done
for arg in ${EXTRA[@]+"${EXTRA[@]}"}; do no_control_chars "-- ARGS" "$arg"; done
[[ "$OUTPUT_DIR" != *\\* ]] || die "--output-dir may not hold a backslash (SLURM's --output patterns would break)"
require_positive_int --cpus-per-task "$CPUS"
[[ -z "$MAX_CONCURRENT" ]] || require_positive_int --max-concurrent "$MAX_CONCURRENT"
[[ "$SIGNAL_SECONDS" =~ ^[0-9]{1,5}$ && $SIGNAL_SECONDS -le 65535 ]] \
    || die "--signal-seconds must be an integer from 0 to 65535, got '$SIGNAL_SECONDS'"
[[ -z "$MEM" || "$MEM" =~ ^[0-9]+[KMGT]?$ ]] || die "--mem must look like 4G or 4000M, got '$MEM'"
[[ -z "$TIME" || "$TIME" =~ ^(([0-9]{1,5})-)?([0-9]{1,7})(:([0-9]{1,7}))?(:([0-9]{1,7}))?$ ]] \
    || die "--time must look like MINUTES, HH:MM:SS or D-HH:MM:SS, got '$TIME'"
# A limit that leaves no time after the signal (sent up to a minute early) would have every allocation of a
# requeued task signalled as it starts: the run would requeue forever. sbatch reads M, M:S, H:M:S, D-H[:M[:S]].
if [[ -n "$TIME" && $SIGNAL_SECONDS -gt 0 ]]; then
    m=("${BASH_REMATCH[@]}")
    if [[ -n "${m[1]}" ]]; then limit=$((((10#${m[2]} * 24 + 10#${m[3]}) * 60 + 10#${m[5]:-0}) * 60 + 10#${m[7]:-0}))
    elif [[ -n "${m[6]}" ]]; then limit=$(((10#${m[3]} * 60 + 10#${m[5]}) * 60 + 10#${m[7]}))
    else limit=$((10#${m[3]} * 60 + 10#${m[5]:-0})); fi
    [[ $limit -eq 0 || $limit -gt $((SIGNAL_SECONDS + 60)) ]] \
        || die "--time $TIME ($limit s) leaves no time to run: the signal comes --signal-seconds ($SIGNAL_SECONDS)" \
            "before the limit and SLURM may send it up to 60 s earlier; raise --time above" \
            "$((SIGNAL_SECONDS + 60)) s or lower --signal-seconds"
fi
make_grid
base="$(basename "$OUTPUT_DIR")"
JOB_NAME="${JOB_NAME:-sweep-${base//[^A-Za-z0-9._-]/_}}"  # a folder's name may hold anything
[[ "$JOB_NAME" =~ ^[A-Za-z0-9._-]+$ ]] || die "--job-name may hold letters, digits and ._- only, got '$JOB_NAME'"
[[ $DRY_RUN -eq 1 ]] || command -v sbatch >/dev/null || die "sbatch not found: is this a SLURM login node?"
# Queued tasks of an earlier submission would run twice: harmless (run_one.sh skips them), but worth knowing.
if queued="$(squeue -h --name="$JOB_NAME" -o %i 2>/dev/null | tr '\n' ' ')" && [[ -n "${queued// /}" ]]; then
    echo "sweep_slurm: warning: jobs named $JOB_NAME are still in the queue (${queued% }); runs they have" \
        "not started yet are submitted again (a duplicate skips itself: run_one.sh)" >&2
fi
pending submit

# The python the runs use, by absolute path: a compute node need not see this shell's PATH.
python_path="$(realpath -s "$(command -v "$PY")")"
no_control_chars "the path of the repository or of the python" "$HERE$python_path"
# MaxArraySize bounds an array's indices; larger sweeps become several arrays.
chunk="$([[ $DRY_RUN -eq 1 ]] || scontrol show config 2>/dev/null | awk '$1 == "MaxArraySize" {print $3}')" || true
[[ "$chunk" =~ ^[1-9][0-9]*$ ]] || chunk=1001

# sbatch_quoted VALUE: for an #SBATCH line, in double quotes (outside them a space or a # ends it), \ and " escaped
sbatch_quoted() { local v="${1//\\/\\\\}"; printf '"%s"' "${v//\"/\\\"}"; }
# sbatch_script FIRST COUNT: the array over TODO rows FIRST+1 .. FIRST+COUNT, values quoted (sbatch_quoted, quoted)
sbatch_script() {
    echo "#!/bin/bash"
    echo "#SBATCH --job-name=$(sbatch_quoted "$JOB_NAME")"
    echo "#SBATCH --array=0-$(($2 - 1))${MAX_CONCURRENT:+%$MAX_CONCURRENT}"
    echo "#SBATCH --ntasks=1"
    echo "#SBATCH --cpus-per-task=$CPUS"
    [[ -z "$PARTITION" ]] || echo "#SBATCH --partition=$(sbatch_quoted "$PARTITION")"
    [[ -z "$TIME" ]] || echo "#SBATCH --time=$(sbatch_quoted "$TIME")"
    [[ -z "$MEM" ]] || echo "#SBATCH --mem=$(sbatch_quoted "$MEM")"
    echo "#SBATCH --output=$(sbatch_quoted "${OUTPUT_DIR//%/%%}/slurm/%A_%a.out")"  # %% is a plain % there
    echo "#SBATCH --open-mode=append"  # a requeued task adds to its output instead of truncating it
    [[ $SIGNAL_SECONDS -eq 0 ]] || printf '#SBATCH --requeue\n#SBATCH --signal=B:USR1@%s\n' "$SIGNAL_SECONDS"
    echo "# Written by scripts/sweep_slurm.sh on $(date '+%Y-%m-%d %H:%M:%S'): $2 of the sweep's runs ($NOTE)."
    echo "# Task i runs row i below through run_one.sh: USR1 (time limit) checkpoints, requeues; TERM (scancel) stops."
    echo "set -euo pipefail"
    echo "export PYTHON=$(printf '%q' "$python_path")"
    echo "tasks=("
    sed -n "$(($1 + 1)),$(($1 + $2))p" <<<"$TODO" | tr '\t' ' ' | sed 's/.*/    "&"/'  # plain words: checked
    echo ")"
    echo 'read -r algo env seed name <<<"${tasks[$SLURM_ARRAY_TASK_ID]}"'
    echo "run_one=($(quoted "$HERE/run_one.sh") \"\$algo\" \"\$env\" \"\$seed\" $(quoted "$OUTPUT_DIR" ${EXTRA[@]+"${EXTRA[@]}"}))"
    echo 'exec "${run_one[@]}"'
}

stamp="$(date +%Y%m%d-%H%M%S)" part=0
[[ $DRY_RUN -eq 1 ]] && echo "# dry run: $NOTE; $N_TODO to submit" || echo "sweep_slurm: $NOTE; submitting $N_TODO"
for ((first = 0; first < N_TODO; first += chunk)); do
    count=$((N_TODO - first < chunk ? N_TODO - first : chunk)) part=$((part + 1))
    if [[ $DRY_RUN -eq 1 ]]; then
        sbatch_script "$first" "$count"
    else
        file="$OUTPUT_DIR/slurm/sweep_${stamp}_$part.sbatch"
        mkdir -p "$OUTPUT_DIR/slurm" && sbatch_script "$first" "$count" >"$file"
        # shellcheck disable=SC2086  # --sbatch-args is split into words on purpose
        job="$(sbatch --parsable $SBATCH_ARGS "$file")"
        echo "submitted job array ${job%%;*} ($count tasks): $file"
    fi
done
[[ $DRY_RUN -eq 1 ]] || echo "progress: scripts/sweep_status.sh $(quoted "$OUTPUT_DIR")   (and: squeue --me)"
