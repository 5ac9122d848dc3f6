#!/usr/bin/env bash
# Copy the small files of a sweep's run folders into a results folder that can be committed, then make its tables.
exec "${PYTHON:-python}" "$(dirname "${BASH_SOURCE[0]}")/sweep_state.py" collect "$@"
