#!/usr/bin/env bash
# An experiment of the paper, as scripts/experiments.txt lists it: its sweeps, then its analysis. See --help.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/sweep_lib.sh"
DATA="$HERE/experiments.txt"
NAMES="$(sed -n 's/^\[\(.*\)\]$/\1/p' "$DATA" | tr '\n' ' ')"
entry() { sed -n "/^\[$1\]\$/,/^\[/{/^\[/d;/^\$/d;p}" "$DATA"; }  # the lines of experiment $1

usage() {
    cat <<EOF
usage: scripts/reproduce.sh EXPERIMENT [--PARAM V,V,...] [--algos "A B"] [--envs "E F"] [--seeds S]
           [--output-dir DIR] [--slurm] [--dry-run] [LAUNCHER OPTIONS...] [-- RUN ARGS...]

An experiment of the paper, as scripts/experiments.txt lists it: per combination of its values a sweep of ALGOS x
ENVS x SEEDS (scripts/sweep.sh, with --slurm sweep_slurm.sh) into a folder of its own below --output-dir, then its
analysis; re-running the command finishes what is not completed. --algos, --envs, --seeds and --output-dir are
sweep.sh's, their defaults the experiment's (else ppo_trajkl, paper, 10 and runs/EXPERIMENT). The experiments:
EOF
    for name in ${EXPERIMENT:-$NAMES}; do  # each one's lines, its own flags as flags
        echo && echo "$name:" && entry "$name" | sed -E -e 's/^# ?/    /' -e 's/^(algos|envs|seeds|sweep|analysis) /    \1: /' \
            -e 's/^([a-z-]+) (int|number) ([^ ]+) (.*)/  --\1 V,V,...  \4 (default: \3)/'
    done
    cat <<EOF

  --slurm             submit SLURM job arrays instead; the analysis is then printed, to run once the jobs are done
  --OPTION VALUE      any other option is the launcher's: sweep.sh's (--jobs 4), or with --slurm sweep_slurm.sh's
                      and sbatch's (--time 12:00:00 --mem 4G --max-concurrent 200)
  --dry-run           print the launchers' commands and every run they would start; run nothing
  -h, --help          this text (EXPERIMENT --help: that experiment's only)
  -- ARGS...          passed to every run after the experiment's own, so they override them (e.g. --num-envs 4),
                      but for a flag that the experiment's grid sets; -- --num-iterations I shrinks the budget
                      (use a new --output-dir with it: a completed run is skipped whatever its budget)

Exit status: 0 when every run completed, 1 when one failed (the tables leave it out and say so), 2 on bad
arguments, 130 when interrupted.
EOF
}

EXPERIMENT=""  # not from the environment: usage lists every experiment until one is named
[[ "${1:-}" == -h || "${1:-}" == --help ]] && { usage; exit 0; }
[[ -n "${1:-}" && " $NAMES" == *" $1 "* ]] || die "the first argument names the experiment, one of: ${NAMES% } (see --help)"
EXPERIMENT="$1"
shift
ALGOS=ppo_trajkl ENVS=paper SEEDS=10 OUTPUT_DIR="runs/$EXPERIMENT" SLURM=0 PASS_ON=()
SWEEPS=() ANALYSIS="" PARAMS=(); declare -A VALUES=() TYPES=()
FLAGS+=([--slurm]=SLURM=1)
while read -r key rest; do
    case "$key" in
        \#*) ;;
        algos|envs|seeds) printf -v "${key^^}" %s "$rest" ;;
        sweep) SWEEPS+=("$rest") ;;
        analysis) ANALYSIS="$rest" ;;
        *) read -r "TYPES[$key]" "VALUES[$key]" _ <<<"$rest"; PARAMS+=("$key") FLAGS[--$key]="VALUES[$key]" ;;
    esac
done < <(entry "$EXPERIMENT")
parse_flags "$@"

for p in ${PARAMS[@]+"${PARAMS[@]}"}; do
    VALUES[$p]="${VALUES[$p]//,/ }"
    [[ -n "${VALUES[$p]// /}" ]] || die "--$p is empty"
    for v in ${VALUES[$p]}; do
        [[ ${TYPES[$p]} == number ]] || require_positive_int "--$p" "$v"
        [[ "$v" =~ ^[0-9]*\.?[0-9]+([eE][-+]?[0-9]+)?$ ]] || die "--$p: '$v' is not a number"
    done
done
for arg in ${EXTRA[@]+"${EXTRA[@]}"}; do  # a flag of the grid (--num-envs {ns}) would be overridden by -- ARGS
    flag="${arg%%=*}" && flag="${flag//_/-}"
    [[ "$flag" != --* || ! " ${SWEEPS[*]} " =~ " $flag {"([a-z-]+)"}" ]] \
        || die "$flag in the run arguments would override the grid's --${BASH_REMATCH[1]} (set it there)"
done
make_grid  # every bad value of --algos, --envs, --seeds or -- ARGS fails here, before any sweep starts
n_runs=$(grep -c . <<<"$GRID")

# expand TEMPLATE: one line per combination of the values of the {PARAM}s in it, the first varying slowest
expand() {
    [[ "$1" =~ \{([a-z-]+)\} ]] || { echo "$1"; return; }
    local p="${BASH_REMATCH[1]}" v
    for v in ${VALUES[$p]}; do expand "${1//\{$p\}/$v}"; done
}
mapfile -t sweeps < <(for s in "${SWEEPS[@]}"; do expand "$s"; done)
launcher=("$HERE/$([[ $SLURM -eq 1 ]] && echo sweep_slurm.sh || echo sweep.sh)" ${PASS_ON[@]+"${PASS_ON[@]}"})
[[ $DRY_RUN -eq 0 ]] || launcher+=(--dry-run)
failed=0
for i in "${!sweeps[@]}"; do
    read -r sub args <<<"${sweeps[$i]}"
    # shellcheck disable=SC2206  # the experiment's arguments are plain words
    cmd=("${launcher[@]}" --algos "$ALGOS" --envs "$ENVS" --seeds "$SEEDS" --output-dir "$OUTPUT_DIR/$sub"
        -- $args ${EXTRA[@]+"${EXTRA[@]}"})
    echo "## sweep $((i + 1)) of ${#sweeps[@]}: $n_runs runs: $(quoted "${cmd[@]}")"
    status=0 && "${cmd[@]}" || status=$?
    [[ $status -eq 0 || $status -eq 1 ]] || { echo "reproduce.sh: the launcher exited $status" >&2; exit "$status"; }
    failed=$((failed + status))  # a sweep with a failed run: go on, the analysis leaves the run out and says so
done

read -ra words <<<"$ANALYSIS" && words=("${words[@]//\{dir\}/$OUTPUT_DIR}")
analysis=("$PY" "$HERE/${words[0]}" "${words[@]:1}")
what="${#sweeps[@]} sweep(s), $((n_runs * ${#sweeps[@]})) runs"
if [[ $DRY_RUN -eq 1 || $SLURM -eq 1 ]]; then
    [[ $DRY_RUN -eq 1 ]] && echo "# total: $what (dry run: nothing started)" \
        || echo "# submitted: $what; progress: scripts/sweep_status.sh on each sweep's folder above"
    echo "# then, once every run is done: $(quoted "${analysis[@]}")"
    exit 0
fi
echo "# done: $what, $failed sweep(s) with failed runs"
echo "## analysis: $(quoted "${analysis[@]}")"
"${analysis[@]}"
[[ $failed -eq 0 ]]
