"""Sweeps under faults and bad input (issue 11): refused extra arguments, concurrent grid records, a run_one.sh
killed with -9, malformed JSON files, signals in the status, resume and overwrite of unfinished runs.

Most tests start no training: either hand-written run folders, or sweeps of tests/fake_algo.py (the
run-folder interface of issue 11 with no training), run from a scratch copy of the repository (`repo`).
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, read_json
from test_sweep import ENV, GRID, fake_run, sh

SCRIPTS = ROOT / "scripts"


@pytest.fixture
def repo(tmp_path):
    return make_repo(tmp_path)


def make_repo(tmp_path):
    """A scratch repository root: scripts/ (shell tools and sweep_state.py), common/envs.py (the paper's
    tasks, read as source) and fake_algo.py as the only algorithm script."""
    root = tmp_path / "repo"
    (root / "scripts").mkdir(parents=True)
    (root / "common").mkdir()
    for f in list(SCRIPTS.glob("*.sh")) + [SCRIPTS / "sweep_state.py"]:
        shutil.copy2(f, root / "scripts" / f.name)
    shutil.copy2(ROOT / "common" / "envs.py", root / "common" / "envs.py")
    shutil.copy2(Path(__file__).parent / "fake_algo.py", root / "fake_algo.py")
    return root


def run(repo, tool, *args, check=None, timeout=120, env=None):
    proc = subprocess.run([str(repo / "scripts" / tool), *map(str, args)], capture_output=True, text=True,
                          env={**ENV, **(env or {})}, cwd=repo, timeout=timeout)  # fmt: skip
    if check is not None:
        assert proc.returncode == check, f"{tool} {args}: exit {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    return proc


def fake_sweep(repo, out, seeds, *extra, jobs=1, check=None):
    return run(repo, "sweep.sh", "--algos", "fake_algo", "--envs", "cartpole-balance", "--seeds", seeds,
               "--jobs", jobs, "--output-dir", out, "--", *extra, check=check)  # fmt: skip


def wait_for(condition, timeout, what):
    deadline = time.time() + timeout
    while not condition():
        assert time.time() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


# ---------------------------------------------------------------------------------------------------------
# Defect 3: extra arguments that would override the sweep's own are refused, in every spelling
# ---------------------------------------------------------------------------------------------------------
SPELLINGS = [
    (["--seed", "7"], "--seeds"),
    (["--seed=7"], "--seeds"),
    (["--env-id", "walker-walk"], "--envs"),
    (["--env_id", "walker-walk"], "--envs"),
    (["--env_id=walker-walk"], "--envs"),
    (["--output-dir", "/tmp/elsewhere"], "--output-dir"),
    (["--output_dir=/tmp/elsewhere"], "--output-dir"),
    (["--run-name", "x"], "run names are"),
    (["--run_name=x"], "run names are"),
    (["--resume"], "it passes --resume"),
    (["--overwrite"], "it passes --resume"),
]


@pytest.mark.parametrize("script", ["sweep.sh", "sweep_slurm.sh"])
@pytest.mark.parametrize("extra, hint", SPELLINGS, ids=[" ".join(s[0]) for s in SPELLINGS])
def test_sweeps_refuse_extra_args_they_set_themselves(tmp_path, script, extra, hint):
    out = tmp_path / "out"
    proc = sh(script, *GRID, "--output-dir", out, "--dry-run", "--", "--num-iterations", "1", *extra, check=2)
    flag = extra[0].split("=")[0]
    assert f"'{extra[0]}' in the arguments for the runs" in proc.stderr and hint in proc.stderr, proc.stderr
    assert f"{script} sets {flag.replace('_', '-')} itself" in proc.stderr
    assert not proc.stdout and not out.exists()  # refused before anything is printed or written


RUN_ONE_SPELLINGS = [(["--seed", "7"], "the SEED argument"), (["--env_id=x"], "the ENV argument"),
                     (["--output-dir=/x"], "OUTPUT_DIR"), (["--overwrite"], "--overwrite")]  # fmt: skip


@pytest.mark.parametrize("extra, hint", RUN_ONE_SPELLINGS)
def test_run_one_refuses_extra_args_it_sets_itself(tmp_path, extra, hint):
    proc = sh("run_one.sh", "ppo_baseline", "cartpole-balance", "1", tmp_path / "out", "--num-iterations", "1", *extra,
              check=2)  # fmt: skip
    assert "run_one.sh sets" in proc.stderr and hint in proc.stderr, proc.stderr
    assert not (tmp_path / "out").exists()  # before any folder is made, any python started


def test_flags_that_merely_contain_a_refused_name_pass(tmp_path):
    proc = sh("sweep.sh", *GRID, "--output-dir", tmp_path, "--dry-run", "--", "--seeds-x", "1", "--exp-name", "seed",
              check=0)  # fmt: skip
    assert "--seeds-x 1 --exp-name seed" in proc.stdout


# ---------------------------------------------------------------------------------------------------------
# Defect 6: the grid file under a lock, with a unique temporary file
# ---------------------------------------------------------------------------------------------------------
def test_concurrent_records_keep_every_row(tmp_path):
    out = tmp_path / "sweep"
    out.mkdir()
    procs = []
    for i in range(16):  # 16 sweeps recording their grids into one folder at once
        rows = "".join(f"algo{i}\tcartpole-balance\t{s}\tcartpole-balance__algo{i}__{s}\n" for s in range(1, 51))
        cmd = [sys.executable, str(SCRIPTS / "sweep_state.py"), "pending", "--record", str(out)]
        p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        p.stdin.write(rows)
        procs.append(p)
    for p in procs:  # all written, then all released: as concurrent as it gets
        p.stdin.close()
    results = [(p.wait(timeout=60), p.stderr.read()) for p in procs]
    assert results == [(0, "")] * 16
    lines = (out / "sweep_runs.tsv").read_text().splitlines()
    assert len(lines) == len(set(lines)) == 16 * 50
    assert sorted(p.name for p in out.iterdir()) == ["sweep_runs.tsv"]  # no temporary left


# ---------------------------------------------------------------------------------------------------------
# Defect 7: one run's death by a signal does not stop the sweep
# ---------------------------------------------------------------------------------------------------------
def test_kill_9_of_one_run_one_does_not_stop_the_sweep(repo, tmp_path):
    out = tmp_path / "sweep"
    cmd = [str(repo / "scripts" / "sweep.sh"), "--algos", "fake_algo", "--envs", "cartpole-balance", "--seeds", "3",
           "--jobs", "1", "--output-dir", str(out), "--", "--num-iterations", "6", "--sleep", "0.3"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=repo)
    first = out / "cartpole-balance__fake_algo__1"
    try:
        wait_for(lambda: (first / "pid").exists() and "(pid " in (first / "run.log").read_text(), 60, "run 1")
        run_one_pid = int((first / "run.log").read_text().split("(pid ")[1].split(")")[0])
        os.kill(run_one_pid, signal.SIGKILL)  # as the OOM killer would; then its python too
        os.kill(int((first / "pid").read_text()), signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, stdout + stderr
    assert "FAILED cartpole-balance__fake_algo__1: run_one.sh killed (SIGKILL)" in stdout
    for seed in (2, 3):  # not yet started when run 1 was killed: they still ran
        assert read_json(out / f"cartpole-balance__fake_algo__{seed}" / "result.json")["completed"] is True, stdout
    assert "2 of 3 runs completed" in stdout and "1 failed" in stdout


# ---------------------------------------------------------------------------------------------------------
# Defect 9: malformed JSON, empty folders and signals in the status
# ---------------------------------------------------------------------------------------------------------
MALFORMED = [
    (b"[1, 2]", "result.json is not a JSON object (it holds list"),
    (b'"done"', "result.json is not a JSON object (it holds str"),
    (b"null", "result.json is not a JSON object (it holds NoneType"),
    (b'{"completed": tr', "result.json is not valid JSON"),
    (b"\xff\xfe\x00garbage", "result.json is not valid JSON"),
]


@pytest.mark.parametrize("content, message", MALFORMED)
def test_status_reports_a_malformed_result_json(tmp_path, content, message):
    run_dir = fake_run(tmp_path / "sweep", "cartpole-balance__ppo_baseline__1", exit_code=0)
    (run_dir / "result.json").write_bytes(content)
    proc = sh("sweep_status.sh", tmp_path / "sweep", check=1)
    assert "1 failed" in proc.stdout and message in proc.stdout, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr


def test_status_reports_an_unreadable_result_and_a_malformed_config(tmp_path):
    out = tmp_path / "sweep"
    (fake_run(out, "cartpole-balance__ppo_baseline__1", exit_code=1) / "result.json").mkdir()  # open() fails
    (fake_run(out, "cartpole-balance__ppo_baseline__2", exit_code=1) / "config.json").write_text("[]")
    proc = sh("sweep_status.sh", out, check=1)
    assert "unreadable result.json (Is a directory)" in proc.stdout, proc.stdout + proc.stderr
    assert "config.json is not a JSON object" in proc.stdout and "Traceback" not in proc.stderr


def test_status_of_a_folder_without_runs_says_so(tmp_path):
    (tmp_path / "not_a_sweep" / "some_folder").mkdir(parents=True)
    proc = sh("sweep_status.sh", tmp_path / "not_a_sweep")
    assert proc.returncode != 0 and "holds no run folder of a sweep" in proc.stderr, proc.stdout + proc.stderr


@pytest.mark.parametrize("code, reason", [(137, "killed (SIGKILL; out of memory?)"), (143, "killed (SIGTERM)"),
                                          (139, "killed (SIGSEGV)")])  # fmt: skip
def test_status_names_the_signal_that_killed_a_run(tmp_path, code, reason):
    log = f"=== run_one 2026 ...\niter 3/10 ...\n=== run_one: exit status {code} after 5 s\n"
    # a stale result.json of an earlier attempt does not hide that this one was killed
    fake_run(tmp_path / "sweep", "cartpole-balance__ppo_baseline__1", exit_code=code, log=log,
             result={"completed": False, "error": "an earlier attempt's error"})  # fmt: skip
    text = sh("sweep_status.sh", tmp_path / "sweep", check=1).stdout
    assert reason in text and "exit status" not in text and "earlier attempt" not in text, text


def test_status_shows_a_resumable_run_with_its_iteration(tmp_path):
    run_dir = fake_run(tmp_path / "sweep", "cartpole-balance__ppo_baseline__1", exit_code=130,
                       result={"completed": False, "error": "interrupted (SIGTERM)"})  # fmt: skip
    (run_dir / "checkpoint.pt").write_bytes(b"x")
    (run_dir / "checkpoint.json").write_text(json.dumps({"iteration": 30, "global_step": 60000,
                                                         "num_iterations": 400, "time": 1.0}))  # fmt: skip
    text = sh("sweep_status.sh", tmp_path / "sweep", check=1).stdout
    assert "1 runs (the run folders found" in text and "0 completed, 0 running, 1 resumable, 0 failed" in text
    assert "resumable at iteration 30/400; stopped: interrupted (SIGTERM)" in text.split("resumable:\n")[1]


def test_aggregate_leaves_out_malformed_json_with_the_reason(tmp_path):
    pytest.importorskip("scipy")
    sys.path.insert(0, str(SCRIPTS))
    import aggregate
    from aggregate_helpers import make_run

    make_run(tmp_path, "ppo_trajkl", "cheetah-run", 1, 500.0)
    for seed, (content, _) in enumerate(MALFORMED, start=2):
        (make_run(tmp_path, "ppo_trajkl", "cheetah-run", seed, 1.0) / "result.json").write_bytes(content)
    (make_run(tmp_path, "ppo_trajkl", "cheetah-run", 20, 1.0) / "config.json").write_text('"text"')
    (make_run(tmp_path, "ppo_trajkl", "cheetah-run", 21, 1.0) / "config.json").write_text("{")
    (make_run(tmp_path, "ppo_trajkl", "cheetah-run", 22, 1.0) / "config.json").write_text('{"args": [1]}')
    ok, excluded, _ = aggregate.load_runs(str(tmp_path))
    assert [r.seed for r in ok] == [1]
    reasons = {os.path.basename(r.path): r.status for r in excluded}
    for seed, (_, message) in enumerate(MALFORMED, start=2):
        assert message in reasons[f"cheetah-run__ppo_trajkl__{seed}"], reasons
    assert "config.json is not a JSON object" in reasons["cheetah-run__ppo_trajkl__20"]
    assert "config.json is not valid JSON" in reasons["cheetah-run__ppo_trajkl__21"]
    assert "args is not a JSON object" in reasons["cheetah-run__ppo_trajkl__22"]
    proc = subprocess.run([sys.executable, str(SCRIPTS / "aggregate.py"), str(tmp_path), "--no-plots", "--out",
                           str(tmp_path / "analysis")], capture_output=True, text=True, timeout=300)  # fmt: skip
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr


# ---------------------------------------------------------------------------------------------------------
# Run names: one spelling (defect 4's cause), the same as the scripts' own folders
# ---------------------------------------------------------------------------------------------------------
def test_run_names_agree_with_the_scripts_and_every_tool():
    sys.path.insert(0, str(SCRIPTS))
    import sweep_state

    from common import parse_env_id

    for env_id in ["cartpole-balance", "dm_control/cartpole-balance-v0", "dm_control/walker-walk", "Hopper-v5"]:
        assert sweep_state.env_name(env_id) == parse_env_id(env_id)[1].replace("/", "_"), env_id
        name = subprocess.run([sys.executable, str(SCRIPTS / "sweep_state.py"), "name", "spo", env_id, "3"],
                              capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
        assert name == sweep_state.run_name("spo", env_id, 3) == f"{parse_env_id(env_id)[1]}__spo__3"
    assert sweep_state.parse_run_name("cartpole-balance__spo__3") == ("spo", "cartpole-balance", 3)
    assert sweep_state.parse_run_name("cartpole-balance__spo__3__1797195070") is None


# ---------------------------------------------------------------------------------------------------------
# run_one.sh and unfinished runs: resume from a checkpoint, overwrite without one (tests/fake_algo.py)
# ---------------------------------------------------------------------------------------------------------
def iterations_run(run_dir):
    return sum(line.startswith("iter ") for line in (run_dir / "run.log").read_text().splitlines())


def test_an_interrupted_run_is_resumed_and_a_broken_one_overwritten(repo, tmp_path):
    out = tmp_path / "sweep"
    run_dir = out / "cartpole-balance__fake_algo__1"
    cmd = [str(repo / "scripts" / "run_one.sh"), "fake_algo", "cartpole-balance", "1", str(out),
           "--num-iterations", "12", "--sleep", "0.2"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    checkpoint = run_dir / "checkpoint.json"
    wait_for(lambda: checkpoint.exists() and read_json(checkpoint)["iteration"] >= 3, 60, "a checkpoint")
    proc.send_signal(signal.SIGTERM)  # a SLURM time limit: run_one.sh forwards it, the script checkpoints
    stdout, _ = proc.communicate(timeout=60)
    assert proc.returncode == 1 and "FAILED" in stdout
    stopped_at = read_json(run_dir / "checkpoint.json")["iteration"]
    status = run(repo, "sweep_status.sh", out, check=1).stdout
    assert f"resumable at iteration {stopped_at}/12; stopped: interrupted" in status

    again = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=60)
    assert again.returncode == 0 and f"start cartpole-balance__fake_algo__1 (resumable at iteration {stopped_at}/12)" \
        in again.stdout, again.stdout + again.stderr  # fmt: skip
    log = (run_dir / "run.log").read_text()
    assert log.count(" --resume") == 1 and " --overwrite" not in log
    assert iterations_run(run_dir) == 12  # none run twice
    assert [ln.split(",")[0] for ln in (run_dir / "metrics.csv").read_text().splitlines()[1:]] == \
        [str(i) for i in range(1, 13)]  # fmt: skip
    assert read_json(run_dir / "result.json")["completed"] is True and not (run_dir / "checkpoint.pt").exists()

    # an unfinished attempt without a checkpoint (it died before the first one): redone with --overwrite
    (run_dir / "result.json").unlink()
    (run_dir / "model.pt").write_bytes(b"stale")
    redo = subprocess.run(cmd[:5] + ["--num-iterations", "2"], capture_output=True, text=True, env=ENV, timeout=60)
    assert redo.returncode == 0, redo.stdout + redo.stderr
    assert (run_dir / "run.log").read_text().count(" --overwrite") == 1 and not (run_dir / "model.pt").exists()


def test_slurm_warning_requeues_a_run_only_if_it_got_further(repo, tmp_path):
    """SIGUSR1 (SLURM's warning before the time limit): run_one.sh requeues its job (scontrol, faked here) when the
    run checkpointed further than it started, and not when it did not (a limit too short for one iteration would
    requeue it forever) or has no checkpoint at all."""
    out, bin_dir, calls = tmp_path / "sweep", tmp_path / "bin", tmp_path / "scontrol_calls"
    bin_dir.mkdir()
    (bin_dir / "scontrol").write_text(f'#!/bin/sh\necho "$@" >> {calls}\n')
    (bin_dir / "scontrol").chmod(0o755)
    env = {**ENV, "SLURM_JOB_ID": "42", "PATH": f"{bin_dir}:{ENV.get('PATH', os.environ['PATH'])}"}
    run_dir = out / "cartpole-balance__fake_algo__1"

    def attempt(sleep, ready):
        (run_dir / "pid").unlink(missing_ok=True)
        cmd = [str(repo / "scripts" / "run_one.sh"), "fake_algo", "cartpole-balance", "1", str(out),
               "--num-iterations", "50", "--sleep", sleep]  # fmt: skip
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        wait_for(lambda: (run_dir / "pid").exists() and ready(), 60, "the run to start")
        proc.send_signal(signal.SIGUSR1)
        stdout, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 1, stdout + stderr
        return stdout, stderr

    checkpoint = run_dir / "checkpoint.json"
    _, stderr = attempt("1", lambda: True)  # signalled before its first iteration: no checkpoint
    assert "got no further than iteration 0: not requeued" in stderr and not calls.exists()
    stdout, _ = attempt("0.1", lambda: checkpoint.exists() and read_json(checkpoint)["iteration"] >= 3)
    at = read_json(checkpoint)["iteration"]
    assert f"checkpointed (resumable at iteration {at}/50); requeueing job 42" in stdout
    assert calls.read_text() == "requeue 42\n"
    _, stderr = attempt("2", lambda: True)  # resumed, signalled within its first iteration: no further
    assert f"got no further than iteration {at}: not requeued" in stderr and calls.read_text() == "requeue 42\n"
    assert read_json(checkpoint)["iteration"] == at and "not requeued" in (run_dir / "run.log").read_text()
    stdout, _ = attempt("0.1", lambda: read_json(checkpoint)["iteration"] >= at + 2)  # resumed, and further
    assert "requeueing job 42" in stdout and calls.read_text() == "requeue 42\n" * 2


def test_run_one_never_overwrites_a_folder_whose_state_it_cannot_read(repo, tmp_path):
    """If the state check fails (here: sweep_state.py's check crashes), run_one.sh stops with exit 2 and starts
    nothing: read as "not completed", the failed check would pass --overwrite and delete a resumable checkpoint."""
    run_dir = tmp_path / "sweep" / "cartpole-balance__fake_algo__1"
    run_dir.mkdir(parents=True)
    (run_dir / "checkpoint.pt").write_bytes(b"the only copy")
    source = (repo / "scripts" / "sweep_state.py").read_text()
    check = "    state, detail = run_state(a.run_dir, locked=False if a.held else None)\n"
    broken = source.replace(check, "    raise MemoryError\n" + check, 1)
    assert broken != source
    (repo / "scripts" / "sweep_state.py").write_text(broken)
    proc = run(repo, "run_one.sh", "fake_algo", "cartpole-balance", 1, tmp_path / "sweep", check=2)
    assert f"cannot read {run_dir}" in proc.stderr, proc.stderr
    assert (run_dir / "checkpoint.pt").read_bytes() == b"the only copy" and not (run_dir / "config.json").exists()


def test_a_sweep_resumes_runs_killed_mid_way(repo, tmp_path):
    """Issue 11's sweep test: runs killed mid-way (SIGKILL, so no result.json) and re-run continue from their
    checkpoints: the iterations run in total are the budget, plus at most those after the last checkpoint."""
    out = tmp_path / "sweep"
    cmd = [str(repo / "scripts" / "sweep.sh"), "--algos", "fake_algo", "--envs", "cartpole-balance", "--seeds", "2",
           "--jobs", "2", "--output-dir", str(out), "--", "--num-iterations", "10", "--sleep", "0.2",
           "--checkpoint-every", "2"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=repo)
    dirs = [out / f"cartpole-balance__fake_algo__{s}" for s in (1, 2)]
    try:
        wait_for(lambda: all((d / "checkpoint.json").exists() for d in dirs), 60, "both checkpoints")
        time.sleep(0.3)
        for d in dirs:
            os.kill(int((d / "pid").read_text()), signal.SIGKILL)
        stdout, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert "killed (SIGKILL; out of memory?)" in stdout, stdout
    before = [iterations_run(d) for d in dirs]
    assert all(0 < n < 10 for n in before), before
    again = subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=repo, timeout=120)
    assert again.returncode == 0, again.stdout + again.stderr
    for d in dirs:
        assert read_json(d / "result.json")["completed"] is True
        assert 10 <= iterations_run(d) <= 12  # resumed from a checkpoint (every 2 iterations)
        assert " --resume" in (d / "run.log").read_text().rsplit("=== run_one ", 1)[1]
        assert [ln.split(",")[0] for ln in (d / "metrics.csv").read_text().splitlines()[1:]] == \
            [str(i) for i in range(1, 11)]  # fmt: skip


# ---------------------------------------------------------------------------------------------------------
# Defect 10: values pasted into the batch script are quoted; control characters are refused
# ---------------------------------------------------------------------------------------------------------
CONTROL = [("--output-dir", "/tmp/x\n#SBATCH --mem=1T"), ("--partition", "cpu\nhostname"), ("--time", "10\r"),
           ("--job-name", "a\tb"), ("--", "--exp-name=a\nb")]  # fmt: skip


@pytest.mark.parametrize("flag, value", CONTROL)
def test_slurm_refuses_control_characters_naming_the_flag(flag, value):
    args = ["--", value] if flag == "--" else [flag, value]
    proc = sh("sweep_slurm.sh", *GRID, "--dry-run", *args, check=2)
    assert f"{'-- ARGS' if flag == '--' else flag} holds a control character" in proc.stderr and not proc.stdout


def test_slurm_quotes_every_value_of_the_batch_script(tmp_path):
    out = tmp_path / 'a b#c"d%e'
    script = sh("sweep_slurm.sh", *GRID, "--output-dir", out, "--partition", "cpu 2", "--dry-run", "--",
                "--exp-name", "x y", check=0).stdout  # fmt: skip
    assert '#SBATCH --partition="cpu 2"' in script.splitlines()
    assert f'#SBATCH --output="{tmp_path}/a b#c\\"d%%e/slurm/%A_%a.out"' in script.splitlines()
    body = script.split("\n", 1)[1].replace('exec "${run_one[@]}"', 'printf "%s\\n" "${run_one[@]}"')
    task = subprocess.run(["bash", "-c", body], env={**ENV, "SLURM_ARRAY_TASK_ID": "0"}, capture_output=True,
                          text=True, check=True)  # fmt: skip
    run_one = [str(SCRIPTS / "run_one.sh"), "ppo_baseline", "cartpole-balance", "1", str(out), "--exp-name", "x y"]
    assert task.stdout.splitlines() == run_one
