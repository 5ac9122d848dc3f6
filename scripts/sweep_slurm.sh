#!/usr/bin/env bash
# A seed sweep on a SLURM cluster: one job array, task i = the i-th (algo, env, seed) still to run. See --help.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/sweep_lib.sh"

usage() {
    cat <<EOF
usage: scripts/sweep_slurm.sh --algos "A B" --envs "E F" --seeds S [--output-dir DIR] [--dry-run]
           [--max-concurrent K] [--signal-seconds S] [SBATCH OPTIONS...] [-- ARGS...]

As scripts/sweep.sh, but a SLURM job array (DIR/slurm/sweep_TIMESTAMP_K.sbatch; several past the cluster's
MaxArraySize) whose task i runs the i-th run of the grid neither completed nor running; re-submitting runs what is
left. SLURM's logs: DIR/slurm/. DIR, the repository and the python (\$PYTHON, else \`python\`) must be visible
from the compute nodes.

$COMMON_FLAGS_HELP
  --max-concurrent K  at most K tasks of an array at a time (--array=...%K)
  --signal-seconds S  S seconds before a task's time limit its run checkpoints, and the task requeues itself if
                      the run got further than its last checkpoint (default: 120; 0: neither; not after scancel)
  --dry-run           print the sbatch script(s); write and submit nothing
  --OPTION VALUE      any other option is sbatch's, written into the script as given (sbatch checks it when it
                      submits, not in a dry run), e.g. --partition cpu --time 12:00:00 --mem 4G --account rl;
                      per task one run: one CPU (--cpus-per-task 1) and the job name sweep-\$(basename DIR) unless
                      given; not those the script sets (--array, --output, --signal, --requeue, ...)
$COMMON_TAIL_HELP
EOF
}

MAX_CONCURRENT="" SIGNAL_SECONDS=120 PASS_ON=()  # PASS_ON: sbatch's options
FLAGS+=([--max-concurrent]=MAX_CONCURRENT [--signal-seconds]=SIGNAL_SECONDS)
parse_flags "$@"
# Values end up in the batch script, where a newline would add a line (an #SBATCH option, a command) of its own.
no_control_chars() { [[ "$2" != *[[:cntrl:]]* ]] || die "$1 holds a control character (newline, CR, tab, ...): $(printf '%q' "$2")"; }
for flag in "${!FLAGS[@]}"; do var="${FLAGS[$flag]%=*}" && no_control_chars "$flag" "${!var}"; done
for arg in ${EXTRA[@]+"${EXTRA[@]}"}; do no_control_chars "-- ARGS" "$arg"; done
for opt in ${PASS_ON[@]+"${PASS_ON[@]}"}; do no_control_chars "${opt%%=*}" "$opt"; done
[[ "$OUTPUT_DIR" != *\\* ]] || die "--output-dir may not hold a backslash (SLURM's --output patterns would break)"
[[ -z "$MAX_CONCURRENT" ]] || require_positive_int --max-concurrent "$MAX_CONCURRENT"
[[ "$SIGNAL_SECONDS" =~ ^[0-9]{1,5}$ && $SIGNAL_SECONDS -le 65535 ]] \
    || die "--signal-seconds must be an integer from 0 to 65535, got '$SIGNAL_SECONDS'"
make_grid
base="$(basename "$OUTPUT_DIR")" && given=" ${PASS_ON[*]+${PASS_ON[*]%%=*}} "
for own in --array --output --open-mode --signal --requeue --no-requeue --wrap --jobs; do  # the script's own
    [[ "$given" != *" $own "* ]] || die "$own: sweep_slurm.sh sets it itself (tasks at a time: --max-concurrent)"
done
[[ "$given" == *" --job-name "* ]] || PASS_ON+=("--job-name=sweep-${base//[^A-Za-z0-9._-]/_}")  # of any folder
[[ "$given" == *" --cpus-per-task "* ]] || PASS_ON+=(--cpus-per-task=1)
[[ $DRY_RUN -eq 1 ]] || command -v sbatch >/dev/null || die "sbatch not found: is this a SLURM login node?"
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
    echo "#SBATCH --array=0-$(($2 - 1))${MAX_CONCURRENT:+%$MAX_CONCURRENT}"
    for opt in "${PASS_ON[@]}"; do
        if [[ "$opt" == *=* ]]; then echo "#SBATCH ${opt%%=*}=$(sbatch_quoted "${opt#*=}")"; else echo "#SBATCH $opt"; fi
    done
    echo "#SBATCH --output=$(sbatch_quoted "${OUTPUT_DIR//%/%%}/slurm/%A_%a.out")"  # %% is a plain % there
    echo "#SBATCH --open-mode=append"  # a requeued task adds to its output instead of truncating it
    [[ $SIGNAL_SECONDS -eq 0 ]] || printf '#SBATCH --requeue\n#SBATCH --signal=B:USR1@%s\n' "$SIGNAL_SECONDS"
    echo "# By scripts/sweep_slurm.sh, $(date '+%F %T'): $2 of the sweep's runs ($NOTE); task i runs row i below."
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
        job="$(sbatch --parsable "$file")" || die "sbatch refused $file (its error above)"
        echo "submitted job array ${job%%;*} ($count tasks): $file"
    fi
done
[[ $DRY_RUN -eq 1 ]] || echo "progress: scripts/sweep_status.sh $(quoted "$OUTPUT_DIR")   (and: squeue --me)"
