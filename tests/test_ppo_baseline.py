"""ppo_baseline.py: --target-kl (Figure 1's PPO with early stopping) replayed pass by pass on a real in-process run,
with the KL checked against torch.distributions; and a learning check over two seeds."""

import sys

import pytest
import torch
from conftest import ROOT, read_metrics

sys.path.insert(0, str(ROOT))
import common  # noqa: E402
import ppo_baseline  # noqa: E402

Normal, Independent = torch.distributions.Normal, torch.distributions.Independent


def test_target_kl_stops_before_the_first_step_from_beyond_it(tmp_path, monkeypatch):
    """Every call of common.gaussian_kl is recorded with the batch it was given: per iteration, one call per pass
    of the epoch loop, then the logging's (kl_state). The pass that finds the mean exact per-state KL(pi_old ||
    pi_theta) above --target-kl ends the epochs without a step; the passes before it were within it."""
    batches, calls = [], []
    real_flatten, real_kl = common.flatten, common.gaussian_kl

    def recording_flatten(*a, **k):
        batches.append(real_flatten(*a, **k))
        calls.append([])
        return batches[-1]

    def recording_kl(m1, s1, m2, s2):
        out = real_kl(m1, s1, m2, s2)
        b = batches[-1]
        assert m1 is b["means"] and s1 is b["stds"], "the KL's first argument must be the behaviour policy"
        expected = torch.distributions.kl_divergence(Independent(Normal(m1, s1), 1), Independent(Normal(m2, s2), 1))
        torch.testing.assert_close(out, expected)
        calls[-1].append(out.mean().item())
        return out

    monkeypatch.setattr(common, "flatten", recording_flatten)
    monkeypatch.setattr(common, "gaussian_kl", recording_kl)
    target, epochs = 0.003, 10
    args = ppo_baseline.Args(
        env_id="InvertedPendulum-v5", num_envs=2, num_iterations=4, target_kl=target, output_dir=str(tmp_path),
        run_name="r", quiet=True,
    )  # fmt: skip
    ppo_baseline.main(args)
    rows = read_metrics(tmp_path / "r")
    assert len(rows) == len(calls) == 4
    stopped = 0
    for row, seen in zip(rows, calls):
        k = int(row["policy_steps"])
        *passes, logged = seen
        assert logged == pytest.approx(float(row["kl_state"]), rel=1e-6)
        assert passes[0] == 0.0  # the first pass is at pi_old
        assert all(kl <= target for kl in passes[:k]), f"a step was taken from beyond --target-kl: {passes}"
        if k < epochs:
            assert len(passes) == k + 1 and passes[k] > target, f"stopped within --target-kl: {passes}"
            stopped += 1
        else:
            assert len(passes) == epochs
        assert int(row["value_steps"]) == k
    assert 0 < stopped < len(rows), [r["policy_steps"] for r in rows]  # both outcomes occur in this run


# Measured (conftest.LEARNING_ARGS, 25 iterations, the current defaults): return_mean at iteration 1 was 7.5, 10.2,
# 5.9 (a random policy: the initial one has mean ~0 and std 1) for seeds 1-3; the mean over the last 3 iterations
# was 782, 234, 280 (on another machine, seeds 1-4: 641.5, 208.5, 251.9, 82.5). The floor 50 (and 5x the first
# iteration) holds for all with a margin; a random policy stays near 10.
@pytest.mark.parametrize("seed", [1, 2])
def test_ppo_baseline_learns_inverted_pendulum(seed, tmp_path):
    args = ppo_baseline.Args(
        env_id="InvertedPendulum-v5", num_envs=8, num_iterations=25, seed=seed, output_dir=str(tmp_path),
        run_name="r", quiet=True, obs_norm="shared",
    )  # fmt: skip
    ppo_baseline.main(args)
    returns = [float(r["return_mean"]) for r in read_metrics(tmp_path / "r")]
    first, last = returns[0], sum(returns[-3:]) / 3
    assert first < 15, returns
    assert last > 50 and last > 5 * first, returns
