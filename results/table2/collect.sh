#!/usr/bin/env bash
# Copy the grid's run folders from OUTPUT_DIR into the repository:
#   results/table2/collect.sh OUTPUT_DIR
# - completed runs (result.json says completed: true): config.json, metrics.csv, result.json, eval.json and run.log to
#   results/table2/runs/NAME/ (no model.pt: 1-2 MB a run), and their in_progress copy, if any, is removed;
# - unfinished runs with a checkpoint: the whole folder but model.pt (checkpoint.pt and all that --resume reads) to
#   results/in_progress/table2/NAME/. To continue them on any machine: copy those folders back into OUTPUT_DIR
#   (cp -r results/in_progress/table2/* OUTPUT_DIR/) and start run_grid.sh, which resumes each from its checkpoint.
set -euo pipefail
[[ $# -eq 1 && -d "$1" ]] || { sed -n 2,9p "$0" >&2; exit 2; }
here="$(cd "$(dirname "$0")" && pwd)"
done_dir="$here/runs" wip_dir="$here/../in_progress/table2"
mkdir -p "$done_dir"
for run in "$1"/*/; do
    name="$(basename "$run")"
    if python3 -c 'import json, sys; sys.exit(0 if json.load(open(sys.argv[1])).get("completed") is True else 1)' \
        "$run/result.json" 2>/dev/null; then
        mkdir -p "$done_dir/$name"
        for f in config.json metrics.csv result.json eval.json run.log; do
            [[ -f "$run/$f" ]] && cp "$run/$f" "$done_dir/$name/"
        done
        rm -rf "${wip_dir:?}/$name"
        echo "completed $name"
    elif [[ -f "$run/checkpoint.pt" ]]; then
        rm -rf "${wip_dir:?}/$name"
        mkdir -p "$wip_dir/$name"
        (cd "$run" && find . -maxdepth 1 -type f ! -name model.pt ! -name .lock ! -name '*.tmp' -exec cp {} "$wip_dir/$name/" \;)
        echo "in progress $name: checkpoint of iteration $(python3 -c 'import json, sys; print(json.load(open(sys.argv[1]))["iteration"])' "$run/checkpoint.json")"
    fi
done
rmdir "$wip_dir" 2>/dev/null || true
