"""One run per folder: default names that never collide, a folder that holds a run refused unless --resume or
--overwrite, --overwrite clearing the old run's outputs only, and an --output-dir that cannot be one."""

import os
import subprocess
import sys

import pytest
from conftest import ROOT, TINY, read_json, read_metrics, run_script

ONE = [*TINY, "--num-iterations", "1"]


def test_two_runs_started_in_the_same_second_get_two_folders(runs_dir):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(ROOT / "ppo_baseline.py"), *ONE, "--output-dir", str(runs_dir)]
    procs = [subprocess.Popen(cmd, cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    assert [p.wait(timeout=300) for p in procs] == [0, 0], [p.stderr.read() for p in procs]
    folders = sorted(runs_dir.iterdir())
    assert len(folders) == 2
    for folder in folders:
        assert len(read_metrics(folder)) == 1 and read_json(folder / "result.json")["completed"] is True
        assert len(list(folder.glob("events.out.tfevents.*"))) == 1


def test_a_folder_that_holds_a_run_is_refused_and_overwrite_clears_it(runs_dir):
    run_script("ppo_baseline.py", *ONE, "--output-dir", runs_dir, "--run-name", "r", "--eval-episodes", "1")
    folder = runs_dir / "r"
    (folder / "run.log").write_text("the sweep's log\n")  # not the run's: --overwrite keeps it
    before = {p.name: p.stat().st_mtime_ns for p in folder.iterdir()}
    proc = run_script("ppo_baseline.py", *ONE, "--output-dir", runs_dir, "--run-name", "r", check=False)
    assert proc.returncode != 0 and "already holds a run" in proc.stderr and "--overwrite" in proc.stderr
    assert {p.name: p.stat().st_mtime_ns for p in folder.iterdir()} == before  # untouched
    run_script("ppo_baseline.py", *ONE, "--output-dir", runs_dir, "--run-name", "r", "--overwrite", "--seed", "2")
    names = {p.name for p in folder.iterdir()}
    assert not {"model.pt", "eval.json"} & names and "run.log" in names  # the old run's outputs are gone
    assert len(list(folder.glob("events.out.tfevents.*"))) == 1
    assert read_json(folder / "config.json")["args"]["seed"] == 2 and len(read_metrics(folder)) == 1


def test_an_output_dir_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "f").write_text("")
    proc = run_script("ppo_baseline.py", *ONE, "--output-dir", tmp_path / "f", check=False)
    assert proc.returncode != 0 and "--output-dir" in proc.stderr and "not a folder" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write anywhere")
def test_an_output_dir_that_is_not_writable_is_refused(tmp_path):
    (tmp_path / "ro").mkdir(mode=0o500)
    proc = run_script("ppo_baseline.py", *ONE, "--output-dir", tmp_path / "ro" / "runs", check=False)
    assert proc.returncode != 0 and "not writable" in proc.stderr and "Traceback" not in proc.stderr
