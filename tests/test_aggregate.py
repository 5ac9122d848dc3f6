"""scripts/aggregate.py on synthetic run folders whose scores are known: the tables, the IQM and its CIs
equal hand computations, incomplete runs are left out and reported, and the PNGs are real images."""

import contextlib
import csv
import io
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from aggregate_helpers import is_png, make_run

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import aggregate  # noqa: E402

# ppo_trajkl: 4 seeds on two tasks; spo: 4 seeds on cartpole-balance, 3 on cheetah-run
SCORES = {
    ("ppo_trajkl", "cartpole-balance"): [100.0, 150.0, 700.0, 900.0],
    ("ppo_trajkl", "cheetah-run"): [50.0, 400.0, 420.0, 1000.0],
    ("spo", "cartpole-balance"): [600.0, 620.0, 640.0, 660.0],
    ("spo", "cheetah-run"): [10.0, 20.0, 60.0],
}


def aggregate_in_process(*args):
    """aggregate.main(args) in this process (rliable and matplotlib are imported once); returns stderr."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        assert aggregate.main([str(a) for a in args]) == 0
    return err.getvalue()


def run_aggregate(*args, check=True):
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "aggregate.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=300)  # fmt: skip
    if check and proc.returncode != 0:
        raise AssertionError(f"aggregate.py {args} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def table2(tmp_path_factory):
    """A small Table-2 sweep plus three runs that must not count, aggregated once for the tests below."""
    runs = tmp_path_factory.mktemp("runs")
    for (algo, env), scores in SCORES.items():
        for seed, score in enumerate(scores, start=1):
            steps = [100, 40, 20, 12, 12, 13, 11, 12, 12, 12] * 2 if algo == "ppo_trajkl" else 11
            make_run(runs / "sweep", algo, env, seed, score, steps=steps)
    # a crashed run with a huge score, a run still going (no result.json), and a copy of a run elsewhere
    make_run(runs / "sweep", "ppo_trajkl", "cheetah-run", 9, 5000.0, completed=False, error="NaN in policy_loss")
    (make_run(runs / "sweep", "spo", "cheetah-run", 7, 5000.0) / "result.json").unlink()
    shutil.copytree(runs / "sweep" / "cheetah-run__spo__1", runs / "x_copy" / "cheetah-run__spo__1")
    stderr = aggregate_in_process(runs, "--reps", 1000)
    return runs, runs / "analysis", stderr


def test_table_means_stds_bold_and_seed_counts(table2):
    _, out, _ = table2
    rows = {r["env"]: r for r in read_csv(out / "table.csv")}
    assert list(rows) == ["cartpole-balance", "cheetah-run"]  # the paper's task order
    for (algo, env), scores in SCORES.items():
        n = len(scores)
        mean = sum(scores) / n
        std = (sum((s - mean) ** 2 for s in scores) / n) ** 0.5  # np.std: ddof 0
        assert float(rows[env][f"{algo} mean"]) == pytest.approx(mean)
        assert float(rows[env][f"{algo} std"]) == pytest.approx(std)
        assert int(rows[env][f"{algo} n"]) == n
    md = (out / "table.md").read_text()
    assert "| Environment | ppo_trajkl | spo |" in md
    # cartpole: spo 630 beats ppo_trajkl 462.5; cheetah: ppo_trajkl 467.5 beats spo 30 (3 seeds shown)
    assert "| cartpole-balance | 462 ± 345 | **630 ± 22** |" in md
    assert "| cheetah-run | **468 ± 341** | 30 ± 22 (n=3) |" in md
    assert "over 4 seeds" in md


def test_paper_comparison(table2):
    """paper.md puts ours beside the paper's Table 2 excerpt: ppo_trajkl on cartpole-balance is 462.5 +- 344.5
    over 4 runs against 748 +- 58, so (462.5 - 748) / 58 = -4.9 paper stds; its mean K is the mean of
    [100, 40, 20, 12, 12, 13, 11, 12, 12, 12] (24.4) in every run."""
    _, out, _ = table2
    md = (out / "paper.md").read_text()
    assert "| cartpole-balance | ppo_trajkl | 462 ± 345 | — | 4 | 748 ± 58 | -4.9 | 24.4 ± 0.0 | 0 min |" in md
    assert "| cheetah-run | spo | 30 ± 22 | — | 3 | 685 ± 26 | -25.2 | 11.0 ± 0.0 | 0 min |" in md


def test_paper_table_both_scores_and_pooling_over_common_tasks(tmp_path):
    """Table 2's layout (tasks x algorithms, `ours (paper)`, * beyond 2 paper stds), the mean-action evaluation
    from eval.json beside the training score, the rank correlation per task, and an IQM pooled only over the tasks
    every algorithm has run (ppo_trajkl's walker-walk stays out of it)."""
    import json

    cells = {"ppo_trajkl": (500.0, 600.0), "alphappo": (560.0, 570.0), "espo": (100.0, 330.0)}  # train, mean action
    for algo, (train, mean_action) in cells.items():
        folder = make_run(tmp_path / "runs", algo, "cheetah-run", 1, train)
        (folder / "eval.json").write_text(json.dumps({"episodes": 16, "return_mean": mean_action}))
    make_run(tmp_path / "runs", "ppo_trajkl", "walker-walk", 1, 900.0)  # no eval.json: no mean-action cell
    aggregate_in_process(tmp_path / "runs", "--reps", 200, "--no-plots")
    md = (tmp_path / "runs" / "analysis" / "paper.md").read_text()
    # paper: ppo_trajkl 596 ± 35 > alphappo 567 ± 13 > espo 339 ± 61; ours: 560 > 500 > 100 (rho 0.5), 600 > 570 > 330
    assert "| cheetah-run | 500* (596 ± 35) | 560 (567 ± 13) | 100* (339 ± 61) | +0.50 |" in md
    assert "| cheetah-run | 600 (596 ± 35) | 570 (567 ± 13) | 330 (339 ± 61) | +1.00 |" in md
    assert "| walker-walk | 900 (902 ± 61) | — | — | — |" in md and "| walker-walk | — | — | — | — |" in md
    assert "Training score: 2 of 4 cells within 2 std" in md and "Mean-action evaluation: 3 of 3 cells within" in md
    rows = {r["group"]: r for r in read_csv(tmp_path / "runs" / "analysis" / "aggregate.csv")}
    assert float(rows["ppo_trajkl"]["iqm"]) == pytest.approx(0.5) and rows["ppo_trajkl"]["dmc_tasks"] == "1"
    assert float(rows["ppo_trajkl"]["iqm_eval"]) == pytest.approx(0.6)
    assert float(rows["espo"]["paper_iqm_of_means"]) == pytest.approx(0.339)
    agg = (tmp_path / "runs" / "analysis" / "aggregate.md").read_text()
    assert "pool the 1 DMC task(s) that every group has run: cheetah-run" in agg
    assert "Not pooled (not run by every group): ppo_trajkl: walker-walk" in agg


def test_iqm_and_mean_equal_hand_computation(table2):
    _, out, _ = table2
    rows = {r["group"]: r for r in read_csv(out / "aggregate.csv")}
    # ppo_trajkl pooled: 50 100 150 400 420 700 900 1000 -> trimmed 25% each side: 150 400 420 700
    pooled = sorted(SCORES[("ppo_trajkl", "cartpole-balance")] + SCORES[("ppo_trajkl", "cheetah-run")])
    assert pooled[2:6] == [150.0, 400.0, 420.0, 700.0]
    assert float(rows["ppo_trajkl"]["iqm"]) == pytest.approx((150 + 400 + 420 + 700) / 4 / 1000)
    assert float(rows["ppo_trajkl"]["mean"]) == pytest.approx(sum(pooled) / 8 / 1000)
    # spo: 7 scores (ragged seeds: the numpy bootstrap); scipy trims int(0.25 * 7) = 1 from each side
    spo = sorted(SCORES[("spo", "cartpole-balance")] + SCORES[("spo", "cheetah-run")])
    assert float(rows["spo"]["iqm"]) == pytest.approx(sum(spo[1:6]) / 5 / 1000)
    assert rows["spo"]["seeds_per_task"] == "3-4"
    for row in rows.values():
        for stat in ("iqm", "mean"):
            lo, point, hi = (float(row[k]) for k in (f"{stat}_ci_low", stat, f"{stat}_ci_high"))
            assert lo <= point <= hi and lo < hi
    # Table 1 columns: mean over tasks of per-task means, and the mean K over the runs' iterations
    assert float(rows["ppo_trajkl"]["return_mean"]) == pytest.approx((462.5 + 467.5) / 2)
    assert float(rows["ppo_trajkl"]["mean_policy_steps"]) == pytest.approx(
        np.mean([100, 40, 20, 12, 12, 13, 11] + [12] * 3)
    )
    assert float(rows["spo"]["mean_policy_steps"]) == pytest.approx(11)


def test_incomplete_runs_are_left_out_and_reported(table2):
    runs, out, stderr = table2
    excluded = (out / "excluded.md").read_text()
    assert "3 run(s) left out" in excluded
    assert "sweep/cheetah-run__ppo_trajkl__9`: not completed: NaN in policy_loss" in excluded
    assert "sweep/cheetah-run__spo__7`: no result.json" in excluded
    assert "x_copy/cheetah-run__spo__1`: duplicate of" in excluded
    assert "left out: sweep/cheetah-run__ppo_trajkl__9" in stderr
    note = "3 run(s) left out (1 not completed, 1 no result.json, 1 duplicate): see excluded.md"
    assert note in (out / "table.md").read_text() and note in (out / "aggregate.md").read_text()
    status = {r["path"]: r["status"] for r in read_csv(out / "runs.csv")}
    assert len(status) == 4 + 4 + 4 + 3 + 3
    assert status["sweep/cheetah-run__ppo_trajkl__1"] == "completed"
    assert status["sweep/cheetah-run__ppo_trajkl__9"].startswith("not completed")


def test_pngs_are_valid_images(table2):
    _, out, _ = table2
    for name in ("learning_curves.png", "aggregate.png", "policy_steps.png"):
        assert is_png(out / name), name
    # spo's K is fixed: it is left out of the K plot, and said so
    assert "leaves out the groups with a fixed K: spo (K=11)" in (out / "aggregate.md").read_text()


def test_csv_floats_are_numpys_to_the_last_bit(tmp_path):
    """table.csv and aggregate.csv print every bit of a float. Their means and stds (ddof 0) are numpy's: table.csv's
    over the seeds in seed order, aggregate.csv's per-task mean over the runs in folder order (here the reverse).
    On these scores np.mean in the two orders differs in the last bit, and pandas' own groupby mean and std
    (compensated sums) differ from numpy's: ppo_trajkl's in seed order, spo's in folder order."""
    by_seed = {"ppo_trajkl": [100.1, 174.7, 249.3], "spo": [100.1, 174.7, 398.5]}
    for algo, scores in by_seed.items():
        for seed, score in enumerate(scores, start=1):
            make_run(tmp_path / "runs", algo, "cheetah-run", seed, score, name=f"{algo}_{'cba'[seed - 1]}_seed{seed}")
    aggregate_in_process(tmp_path / "runs", "--reps", 10, "--no-plots")
    out = tmp_path / "runs" / "analysis"
    (table,) = read_csv(out / "table.csv")
    rows = {r["group"]: r for r in read_csv(out / "aggregate.csv")}
    for algo, scores in by_seed.items():
        by_folder = scores[::-1]
        assert repr(float(np.mean(scores))) != repr(float(np.mean(by_folder)))  # the order shows
        assert table[f"{algo} mean"] == repr(float(np.mean(scores)))
        assert table[f"{algo} std"] == repr(float(np.std(scores)))
        assert rows[algo]["return_mean"] == repr(float(np.mean(by_folder)))
        assert rows[algo]["return_std"] == repr(float(np.std(by_folder)))
    assert table["ppo_trajkl mean"] == "174.69999999999996" and rows["spo"]["return_mean"] == "224.43333333333337"


def test_runs_csv_spells_values_as_the_csv_module(tmp_path):
    """runs.csv as csv.DictWriter wrote it: CRLF line ends, an int score `512` beside floats (not `512.0`), a NaN
    score `nan`, a missing value (the mean K of a run left out) empty."""
    import json

    make_run(tmp_path, "spo", "cheetah-run", 1, 100.5)
    for seed, score in ((2, 512), (3, float("nan"))):  # an int, and NaN (json writes it as NaN)
        folder = make_run(tmp_path, "spo", "cheetah-run", seed, 0.0)
        result = json.loads((folder / "result.json").read_text())
        (folder / "result.json").write_text(json.dumps({**result, "final_score": score}))
    aggregate_in_process(tmp_path, "--reps", 10, "--no-plots")
    text = (tmp_path / "analysis" / "runs.csv").read_bytes().decode()
    assert text.count("\r\n") == 4 and text.count("\n") == 4
    rows = {r["seed"]: r for r in read_csv(tmp_path / "analysis" / "runs.csv")}
    assert [rows[s]["final_score"] for s in "123"] == ["100.5", "512", "nan"]
    assert rows["3"]["status"] == "no finite final_score (nan)" and rows["3"]["mean_policy_steps"] == ""
    assert rows["2"]["mean_policy_steps"] == "10.0"
    assert rows["1"]["wall_time_s"] == "1.0" and rows["1"]["eval_score"] == ""  # result.json's, no eval.json


def test_runs_csv_has_each_runs_evaluation_and_wall_time(tmp_path):
    """runs.csv's eval_score is eval.json's return_mean (the saved policy's mean action), its wall_time_s
    result.json's: a user plans a reproduction from it."""
    import json

    folder = make_run(tmp_path, "spo", "cheetah-run", 1, 100.5)
    (folder / "eval.json").write_text(json.dumps({"episodes": 16, "return_mean": 321.25}))
    result = json.loads((folder / "result.json").read_text())
    (folder / "result.json").write_text(json.dumps({**result, "wall_time_s": 3600.5}))
    aggregate_in_process(tmp_path, "--reps", 10, "--no-plots")
    (row,) = read_csv(tmp_path / "analysis" / "runs.csv")
    assert (row["eval_score"], row["wall_time_s"], row["final_score"]) == ("321.25", "3600.5", "100.5")


def test_read_metrics_of_malformed_files(tmp_path):
    """metrics.csv read as the csv module read it: an empty or non-numeric cell is NaN, a line cut short has NaN
    in its missing cells, a header alone or an empty file gives {}, no file None."""
    (tmp_path / "metrics.csv").write_text("iteration,policy_steps,other\n1,10,x\n2,,y\n3,abc,z\n4,1e1,w\n5\n")
    got = aggregate.read_metrics(tmp_path)
    assert set(got) == {"iteration", "policy_steps"}
    np.testing.assert_array_equal(got["iteration"], [1, 2, 3, 4, 5])
    np.testing.assert_array_equal(got["policy_steps"], [10, np.nan, np.nan, 10, np.nan])
    (tmp_path / "metrics.csv").write_text("iteration,policy_steps\n")
    assert aggregate.read_metrics(tmp_path) == {}
    (tmp_path / "metrics.csv").write_text("")
    assert aggregate.read_metrics(tmp_path) == {}
    (tmp_path / "metrics.csv").unlink()
    assert aggregate.read_metrics(tmp_path) is None


def test_ci_contains_point_and_narrows_with_more_seeds():
    from scipy.stats import norm

    def sweep(n):  # n seeds per task at the quantiles of the same spread (0.1) around each task's mean
        return [m + 0.1 * norm.ppf((np.arange(n) + 0.5) / n) for m in (0.3, 0.5, 0.8)]

    few, many = aggregate.bootstrap_ci(sweep(3), reps=1000), aggregate.bootstrap_ci(sweep(30), reps=1000)
    for stats in (few, many):
        for point, lo, hi in stats.values():
            assert lo <= point <= hi
    for stat in ("iqm", "mean"):
        width_few, width_many = few[stat][2] - few[stat][1], many[stat][2] - many[stat][1]
        assert width_many < 0.6 * width_few, (stat, width_few, width_many)
    # the level is 95%: the bootstrap mean of 3 tasks x 30 seeds is close to normal with sd sqrt(sum_t var_t / n) / 3
    # (var_t with ddof 0, as the bootstrap resamples), so each half-width is 1.96 sd; measured within 1%, where a 90%
    # interval's is 0.84 x 1.96 sd
    sd = np.sqrt(sum(t.var() / len(t) for t in sweep(30))) / 3
    point, lo, hi = many["mean"]
    assert point - lo == pytest.approx(1.96 * sd, rel=0.05) and hi - point == pytest.approx(1.96 * sd, rel=0.05)


def test_numpy_bootstrap_for_ragged_seeds_agrees_with_rliable():
    rng = np.random.default_rng(1)
    per_task = [rng.uniform(lo, lo + 0.4, size=10) for lo in (0.1, 0.3, 0.5, 0.6)]
    """Equal seed counts, so that rliable can compute it too. With 20000 replicates the two 95% intervals' bounds
    differed by at most 0.0004 (widths 0.082 and 0.068); a 90% interval's bounds by 0.005 to 0.007."""
    by_rliable = aggregate.bootstrap_ci(per_task, reps=20000)
    point, ci = aggregate.ragged_stratified_bootstrap(per_task, reps=20000)
    for i, stat in enumerate(("iqm", "mean")):
        assert point[i] == pytest.approx(by_rliable[stat][0])
        assert ci[0, i] == pytest.approx(by_rliable[stat][1], abs=0.002)
        assert ci[1, i] == pytest.approx(by_rliable[stat][2], abs=0.002)


def test_group_by_and_plot_against(tmp_path):
    """Figure 1's layout: ppo_baseline at several K, with and without --target-kl, one folder per config."""
    expected = {}
    for k in (5, 10, 20):
        for target_kl in (None, 0.05):
            folder = tmp_path / f"K{k}_{target_kl}"
            scores = [100.0 * k, 100.0 * k + 20] if target_kl is None else [500.0, 520.0]
            for seed, score in enumerate(scores, start=1):
                make_run(folder, "ppo_baseline", "walker-walk", seed, score,
                         args={"update_epochs": k, "target_kl": target_kl})  # fmt: skip
            label = f"ppo_baseline update_epochs={k} target_kl={target_kl if target_kl else 'None'}"
            expected[label] = (sum(scores) / 2) / 1000
    out = tmp_path / "out"
    aggregate_in_process(tmp_path, "--out", out, "--group-by", "target_kl", "--plot-against", "update_epochs",
                         "--reps", 300)  # fmt: skip
    rows = {r["group"]: r for r in read_csv(out / "aggregate.csv")}
    assert set(rows) == set(expected)
    assert list(rows)[0] == "ppo_baseline update_epochs=5 target_kl=None"  # sorted by value, None first
    for label, mean in expected.items():
        assert float(rows[label]["mean"]) == pytest.approx(mean)
    assert is_png(out / "score_vs_update_epochs.png")


def test_no_completed_run_is_an_error(tmp_path):
    make_run(tmp_path, "ppo_trajkl", "cheetah-run", 1, 10.0, completed=False, error="interrupted")
    proc = run_aggregate(tmp_path, "--no-plots", check=False)
    assert proc.returncode == 1
    assert "no completed run" in proc.stderr and "not completed: interrupted" in proc.stderr


def test_a_missing_package_is_named_before_anything_is_written(tmp_path, monkeypatch, capsys):
    """Without rliable (another python than the venv's), aggregate.py stops before it rewrites any file."""
    make_run(tmp_path / "runs", "ppo_trajkl", "cheetah-run", 1, 500.0)
    out = tmp_path / "analysis"
    out.mkdir()
    (out / "table.md").write_text("the tables of the last regeneration\n")
    with monkeypatch.context() as m, pytest.raises(SystemExit) as exit_info:
        m.setitem(sys.modules, "rliable", None)  # import rliable now raises ImportError
        aggregate.main([str(tmp_path / "runs"), "--out", str(out)])
    assert exit_info.value.code == 2
    assert "rliable not installed" in capsys.readouterr().err
    assert os.listdir(out) == ["table.md"] and (out / "table.md").read_text().startswith("the tables of the last")
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # --no-plots needs no matplotlib
    assert aggregate.main([str(tmp_path / "runs"), "--out", str(out), "--no-plots", "--reps", "10"]) == 0
    assert "| cheetah-run | 500 ± 0 |" in (out / "table.md").read_text()


def test_task_order_is_common_paper_tasks():
    """aggregate.py repeats common.PAPER_TASKS (to run without torch); sweep_state reads it from the source."""
    import sweep_state

    assert list(aggregate.PAPER_TASKS) == sweep_state.paper_tasks()


def test_collect_results_copies_the_small_files_and_regenerates_the_tables(tmp_path):
    """scripts/collect_results.sh: config.json, result.json and metrics.csv of each run folder (a run in progress
    as it stands), nothing else; then aggregate.py on the copies alone."""
    runs = tmp_path / "sweep"
    done = make_run(runs, "ppo_trajkl", "cheetah-run", 1, 500.0)
    (done / "model.pt").write_bytes(b"x" * 1000)
    (done / "events.out.tfevents.1").write_bytes(b"x")
    (make_run(runs, "ppo_trajkl", "cheetah-run", 2, 300.0) / "result.json").unlink()  # still running
    env = {**os.environ, "PYTHON": sys.executable}
    proc = subprocess.run(["bash", str(ROOT / "scripts" / "collect_results.sh"), str(runs), str(tmp_path / "results")],
                          capture_output=True, text=True, timeout=300, env=env)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    copied = tmp_path / "results" / "runs"
    assert sorted(p.name for p in (copied / done.name).iterdir()) == ["config.json", "metrics.csv", "result.json"]
    assert sorted(p.name for p in (copied / "cheetah-run__ppo_trajkl__2").iterdir()) == ["config.json", "metrics.csv"]
    table = (tmp_path / "results" / "analysis" / "table.md").read_text()
    assert "| cheetah-run | 500 ± 0 |" in table and "1 run(s) left out" in table


def test_collect_results_in_progress_keeps_unfinished_runs_apart(tmp_path):
    """--in-progress DIR: a completed run's small files and eval.json go to RESULTS/runs, an unfinished run with a
    checkpoint goes whole (checkpoint included) to DIR, and leaves DIR once a later collection finds it completed."""
    runs, results, wip = tmp_path / "sweep", tmp_path / "results", tmp_path / "in_progress"
    done = make_run(runs, "spo", "cheetah-run", 1, 500.0)
    (done / "eval.json").write_text('{"return_mean": 510.0}')
    going = make_run(runs, "spo", "cheetah-run", 2, 300.0)
    (going / "result.json").unlink()
    (going / "checkpoint.pt").write_bytes(b"ckpt")
    (going / "checkpoint.json").write_text('{"iteration": 7}')
    cmd = ["bash", str(ROOT / "scripts" / "collect_results.sh"), "--in-progress", str(wip), str(runs), str(results)]
    env = {**os.environ, "PYTHON": sys.executable}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in (results / "runs" / done.name).iterdir()) == [
        "config.json", "eval.json", "metrics.csv", "result.json"]  # fmt: skip
    assert not (results / "runs" / going.name).exists()
    assert (wip / going.name / "checkpoint.pt").read_bytes() == b"ckpt" and (wip / going.name / "metrics.csv").exists()
    make_run(runs, "spo", "cheetah-run", 2, 300.0)  # it completed
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0 and not (wip / going.name).exists() and (results / "runs" / going.name).exists()


def test_collect_results_refuses_what_would_lose_copies(tmp_path):
    """A run folder given as RUNS_DIR with a trailing slash adds its copy beside the others (its name was once
    read as empty, and the whole copies folder deleted); run folders of one name in two sub-folders (a multi-sweep
    experiment) and a RUNS_DIR inside the copies are refused with exit 2 before anything is copied or deleted."""
    env = {**os.environ, "PYTHON": sys.executable}

    def collect(*args):
        cmd = ["bash", str(ROOT / "scripts" / "collect_results.sh"), *map(str, args)]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)

    results, wip = tmp_path / "results", tmp_path / "wip"
    done = make_run(tmp_path / "a", "spo", "cheetah-run", 1, 500.0)
    assert collect("--in-progress", wip, done, results).returncode == 0
    going = make_run(tmp_path / "b", "spo", "cheetah-run", 2, 300.0)
    (going / "result.json").unlink()
    (going / "checkpoint.pt").write_bytes(b"ckpt")
    assert collect("--in-progress", wip, f"{going}/", results).returncode == 0
    assert (results / "runs" / "cheetah-run__spo__1" / "result.json").exists()
    assert (wip / going.name / "checkpoint.pt").read_bytes() == b"ckpt"

    make_run(tmp_path / "sweeps" / "lr_1e-5", "spo", "cheetah-run", 1, 100.0)
    make_run(tmp_path / "sweeps" / "lr_3e-4", "spo", "cheetah-run", 1, 200.0)
    twins = collect(tmp_path / "sweeps", results)
    assert twins.returncode == 2 and "of the same name" in twins.stderr and "cheetah-run__spo__1" in twins.stderr
    inside = collect("--in-progress", wip, results / "runs", results)
    assert inside.returncode == 2 and "where the copies go" in inside.stderr
    assert '"final_score": 500.0' in (results / "runs" / "cheetah-run__spo__1" / "result.json").read_text()  # kept
    assert (wip / going.name / "checkpoint.pt").exists()
