"""sweep_slurm.sh for real: a one-node SLURM cluster on localhost (tests/slurm_cluster.py) runs a tiny
sweep as a job array; re-submitting it submits only the run that is not completed.

Needs root and Debian's slurm-wlm and munge (.ci/run installs them); skipped with the reason otherwise.
The requeue test takes minutes: SLURM signals a task at its time limit in steps of about 30 s, and holds
a requeued task for a while (cred_expire, 10 s in tests/slurm_cluster.py) before it starts it again.
"""

import math
import re

import pytest
from conftest import read_json, read_metrics, run_script
from slurm_cluster import SlurmCluster, missing
from test_sweep import TINY_RUN, sh, snapshot
from test_sweep_faults import make_repo, run

pytestmark = pytest.mark.skipif(missing() is not None, reason=str(missing()))


@pytest.fixture
def cluster(tmp_path):
    (tmp_path / "slurm").mkdir(mode=0o700)
    c = SlurmCluster(tmp_path / "slurm")
    try:
        c.start()
        yield c
    finally:
        c.stop()
    assert all(p.poll() is not None for p in c.procs.values()), "a daemon outlived stop()"


def submit(cluster, out, seeds, check=0):
    return sh("sweep_slurm.sh", "--algos", "ppo_baseline", "--envs", "cartpole-balance", "--seeds", seeds,
              "--output-dir", out, "--time", "10", "--cpus-per-task", "1", "--max-concurrent", "2",
              "--", *TINY_RUN, check=check, env={"SLURM_CONF": cluster.env["SLURM_CONF"]})  # fmt: skip


def test_slurm_job_array_runs_the_sweep_and_resubmits_only_what_is_left(cluster, tmp_path):
    out = tmp_path / "sweep"
    names = [f"cartpole-balance__ppo_baseline__{s}" for s in (1, 2)]
    proc = submit(cluster, out, 2)
    job = re.search(r"submitted job array (\d+) \(2 tasks\)", proc.stdout)
    assert job, proc.stdout
    cluster.wait_jobs_done(timeout=300)
    for i, name in enumerate(names):
        assert read_json(out / name / "result.json")["completed"] is True, cluster.logs()
        assert "exit status 0" in (out / name / "run.log").read_text()
        assert (out / "slurm" / f"{job[1]}_{i}.out").exists()  # SLURM's own output of task i
    assert "2 runs (sweep_runs.tsv): 2 completed" in sh("sweep_status.sh", out, check=0).stdout

    assert "2 runs, 2 already completed: nothing to submit" in submit(cluster, out, 2).stdout
    assert not cluster.run("squeue", "-h").stdout.strip()

    before = snapshot(out / names[0])
    (out / names[1] / "result.json").unlink()
    proc = submit(cluster, out, 2)  # one run deleted: an array of one task
    assert "2 runs, 1 already completed; submitting 1" in proc.stdout
    assert "(1 tasks)" in proc.stdout
    script = re.search(r": (\S+\.sbatch)", proc.stdout)[1]
    assert '"ppo_baseline cartpole-balance 1"' not in open(script).read()
    cluster.wait_jobs_done(timeout=300)
    assert snapshot(out / names[0]) == before
    assert read_json(out / names[1] / "result.json")["completed"] is True, cluster.logs()
    assert "2 runs (sweep_runs.tsv): 2 completed" in sh("sweep_status.sh", out, check=0).stdout


# ---------------------------------------------------------------------------------------------------------
# Quoting (issue 11, defect 10) and requeue at the time limit
# ---------------------------------------------------------------------------------------------------------
def fake_submit(cluster, repo, out, *args, extra=()):
    return run(repo, "sweep_slurm.sh", "--algos", "fake_algo", "--envs", "cartpole-balance", "--seeds", "1",
               "--output-dir", out, "--cpus-per-task", "1", *args, "--", *extra, check=0,
               env={"SLURM_CONF": cluster.env["SLURM_CONF"]})  # fmt: skip


def test_an_output_dir_with_spaces_quotes_and_hashes_reaches_sbatch_intact(cluster, tmp_path):
    repo = make_repo(tmp_path)
    out = tmp_path / "a b#c'd\"e%f"  # a space ends an unquoted #SBATCH value, a # starts a comment there
    proc = fake_submit(cluster, repo, out, "--time", "5", extra=["--num-iterations", "2"])
    job = re.search(r"submitted job array (\d+)", proc.stdout)[1]
    cluster.wait_jobs_done(timeout=120)
    assert read_json(out / "cartpole-balance__fake_algo__1" / "result.json")["completed"] is True, cluster.logs()
    assert (out / "slurm" / f"{job}_0.out").exists(), sorted(p.name for p in (out / "slurm").iterdir())


def iterations_for(seconds, tmp_path):
    """How many iterations of the requeue test's run take about `seconds` of compute on this machine, from a
    short run of the same command (the median of its iterations' rollout_s + update_s)."""
    out = tmp_path / "timing"
    run_script("ppo_baseline.py", "--env-id", "cartpole-balance", "--num-envs", "2", "--num-iterations", "6",
               "--threads", "1", "--quiet", "--output-dir", out, "--run-name", "t")  # fmt: skip
    rows = read_metrics(out / "t")
    per_iteration = sorted(float(r["rollout_s"]) + float(r["update_s"]) for r in rows)[len(rows) // 2]
    return math.ceil(seconds / per_iteration)


def test_a_real_run_at_its_time_limit_requeues_and_completes_from_its_checkpoint(cluster, tmp_path):
    """ppo_baseline.py itself (a few minutes): a 2-minute limit, signalled 40 s before it, checkpoints every
    iteration; the run ends completed, resumed at least once, with every iteration once in metrics.csv.

    SLURM checks time limits about every 30 s and may signal up to 60 s early: under a 1-minute limit, an
    allocation that starts just before a check is signalled at once and never progresses (seen with a short
    cred_expire). Under 2 minutes an allocation ran 58-65 s before its signal, or to its end, so the run is
    sized to about 180 s of compute on this machine (at least 100 iterations), measured by a short run beside
    whatever else runs: a fixed 100 iterations took 53 s on a quiet machine and finished in one allocation."""
    out = tmp_path / "sweep"
    run_dir = out / "cartpole-balance__ppo_baseline__1"
    n = max(100, iterations_for(180, tmp_path))
    sh("sweep_slurm.sh", "--algos", "ppo_baseline", "--envs", "cartpole-balance", "--seeds", "1", "--output-dir", out,
       "--time", "2", "--signal-seconds", "40", "--", "--num-envs", "2", "--num-iterations", n,
       "--checkpoint-every", "1", check=0, env={"SLURM_CONF": cluster.env["SLURM_CONF"]})  # fmt: skip
    cluster.wait_jobs_done(timeout=900)
    log = (run_dir / "run.log").read_text()
    assert read_json(run_dir / "result.json")["completed"] is True, log[-3000:] + cluster.logs()
    attempts = log.split("=== run_one 20")[1:]
    assert len(attempts) >= 2 and " --resume" in attempts[-1] and " --overwrite" not in log, log[-3000:]
    iterations = [row.split(",")[0] for row in (run_dir / "metrics.csv").read_text().splitlines()[1:]]
    assert iterations == [str(i) for i in range(1, n + 1)]
    assert not (run_dir / "checkpoint.pt").exists()
    slurm_out = next((out / "slurm").glob("*.out")).read_text()
    assert "requeueing job" in slurm_out, slurm_out
    print(slurm_out, *(a.splitlines()[0] for a in attempts), sep="\n")  # for the record (pytest -s)
