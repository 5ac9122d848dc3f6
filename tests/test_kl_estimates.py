"""results/kl_estimates.py: its counts on metrics.csv rows whose answers are known by hand, its refusal of a
run without the criterion's columns, and its simulation of k1 and k3 on two Gaussians of known KL."""

import csv
import importlib.util
import subprocess
import sys

import numpy as np
from conftest import ROOT

spec = importlib.util.spec_from_file_location("kl_estimates", ROOT / "results" / "kl_estimates.py")
kl_estimates = importlib.util.module_from_spec(spec)
spec.loader.exec_module(kl_estimates)

# delta 10, episodes of 1000 steps; per batch: K, kept k3, k1, cap hit, kl_state (x 1000 = the per-state sum)
ROWS = [
    (100, 5.0, 6.0, 1, 0.009),  # the cap: per-state sum 9
    (30, 11.0, 7.0, 0, 0.012),
    (12, 12.0, 8.0, 0, 0.0095),
    (1, 25.0, 24.0, 0, 0.030),  # far above delta at the first step, and the per-state sum agrees (30)
    (7, 40.0, 4.0, 0, 0.008),  # far above delta, the per-state sum is not (8): k3's tail
    (100, 9.0, 9.0, 1, 0.013),  # the cap: per-state sum 13
]


def write_run(folder, rows=ROWS, extra=()):
    folder.mkdir()
    names = ["iteration", "policy_steps", "kl_kept", "kl_traj_k1", "kl_cap_hit", "kl_state", "delta", "episode_length"]
    with open(folder / "metrics.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([n for n in names if n not in extra])
        for i, (k, kept, k1, cap, state) in enumerate(rows, 1):
            values = dict(zip(names, [i, k, kept, k1, cap, state, 10.0, 1000.0]))
            w.writerow([v for n, v in values.items() if n not in extra])
    return folder


def test_the_counts_equal_a_hand_count(tmp_path):
    s = kl_estimates.summary(kl_estimates.load(write_run(tmp_path / "r")))
    assert (s["batches"], s["crossed"], s["cap"]) == (6, 4, 2)
    x = sorted([1.1, 1.2, 2.5, 4.0])  # the kept k3 / delta of the four batches that crossed it
    assert np.isclose(s["median"], np.median(x)) and np.isclose(s["max"], 4.0)
    assert np.isclose(s["p90"], np.percentile(x, 90))
    assert (s["far"], s["far_first_step"], s["far_state_above_2delta"], s["far_state_above_delta"]) == (2, 1, 1, 1)
    assert np.isclose(s["far_state_max"], 30.0)  # kl_state x episode_length, not kl_state
    assert np.isclose(s["cap_k3_median"], 7.0) and np.isclose(s["cap_state_median"], 11.0)
    assert np.isclose(s["k1_mean"], np.mean([6, 7, 8, 24, 4, 9]))
    assert np.isclose(s["state_mean"], 1000 * np.mean([0.009, 0.012, 0.0095, 0.030, 0.008, 0.013]))


def script(*args):
    return subprocess.run([sys.executable, str(ROOT / "results" / "kl_estimates.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=300)  # fmt: skip


def test_it_reports_each_run_then_all_of_them_and_refuses_other_runs(tmp_path):
    a = write_run(tmp_path / "a")
    b = write_run(tmp_path / "b", rows=ROWS[:3])  # no batch far above delta
    proc = script(a, b)
    assert proc.returncode == 0, proc.stderr
    assert f"{a}: 6 batches, 4 ended by the criterion, 2 by the cap" in proc.stdout
    assert "all 2 runs: 9 batches, 6 ended by the criterion, 3 by the cap" in proc.stdout
    assert "kept k3 above 2 delta: none" in proc.stdout  # b's
    other = write_run(tmp_path / "baseline", extra=("kl_kept", "kl_cap_hit", "delta"))
    proc = script(other)
    assert proc.returncode != 0 and "no ppo_trajkl rows" in proc.stderr
    assert script().returncode != 0  # neither folders nor --simulate


def test_simulated_k1_is_unbiased_and_k3_runs_below_the_kl_in_most_batches():
    # with l_j the sum of 1000 log-ratios, mean_j exp(l_j) is usually far below its expectation 1; a k3 summed
    # per step instead of per trajectory would have its median at the KL
    k1, k3 = kl_estimates.simulate(10, draws=300)
    assert abs(np.median(k1) - 10) < 0.3 and abs(k1.mean() - 10) < 0.3
    assert 8.5 < np.median(k3) < 9.6 and (k3 >= 0).all()
