#!/usr/bin/env bash
# The Table 2 grid, run in the order of queue.txt (one "ALGO ENV SEED" per line), JOBS runs at a time, each through
# CODE/scripts/run_one.sh: one torch thread, a completed run skipped, an unfinished one resumed from its checkpoint.
#   results/table2/run_grid.sh CODE OUTPUT_DIR [JOBS]
# CODE is a frozen checkout (git worktree add --detach ../grid-code COMMIT), so that the runs do not see the
# working tree change. Every run: the script's defaults, the final policy saved and evaluated for 16 episodes of
# the mean action; ppo_trajkl also takes the fast path (--bf16 --compile), which passed its check and pays for it,
# the baselines run fp32 eager (on the fast path spo and rpo scored lower: results/table2/README.md). A
# line ending in `check` runs the other path (the baselines --bf16 --compile, trpo --bf16; ppo_trajkl fp32) into
# OUTPUT_DIR_check/. Re-running it continues where it stopped.
set -euo pipefail
if [[ "${1:-}" == --one ]]; then  # one run: --one CODE OUTPUT_DIR ALGO ENV SEED [check]
    code="$2" out="$3" algo="$4" env="$5" seed="$6" fast=()
    [[ "$algo" != ppo_trajkl ]] || fast=(--bf16 --compile)
    if [[ "${7:-}" == check ]]; then
        out="${out}_check"
        case "$algo" in ppo_trajkl) fast=() ;; trpo) fast=(--bf16) ;; *) fast=(--bf16 --compile) ;; esac
    fi
    bash "$code/scripts/run_one.sh" "$algo" "$env" "$seed" "$out" ${fast[@]+"${fast[@]}"} \
        --save-model --eval-episodes 16 || true
    exit 0
fi
[[ $# -ge 2 ]] || { sed -n 2,10p "$0" >&2; exit 2; }
code="$(cd "$1" && pwd)" jobs="${3:-2}"
mkdir -p "$2"; out="$(cd "$2" && pwd)"
grep -v '^#' "$(dirname "$0")/queue.txt" | grep . | xargs -P "$jobs" -L 1 bash "$0" --one "$code" "$out"
