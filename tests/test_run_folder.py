"""The numbers of a run folder against hand computations, on one in-process run of 22 iterations: final_score
(the mean over the last 15% of the rows, rounded up: 4 rows), the learning-rate columns against the warm-up
formula and against the rate each optimiser step used, model.pt reloaded into a fresh agent (the same action
means as the trained policy); and eval.json's returns replayed by hand with the frozen statistics."""

import math
import sys

import numpy as np
import pytest
import torch
from conftest import ROOT, read_json, read_metrics

sys.path.insert(0, str(ROOT))
import common  # noqa: E402
import ppo_baseline  # noqa: E402

ITERATIONS, WARMUP, BASE_LR, BASE_VALUE_LR = 22, 5, 3e-4, 8e-4


def run(tmp_path, monkeypatch, name, **fields):
    """ppo_baseline in process on InvertedPendulum-v5 (N = 2). Returns (rows, the learning rates each policy and
    value optimiser step used, per iteration, and what save_and_evaluate was given: the trained agent's action
    means on a fixed set of observations, a copy of its statistics)."""
    used, trained = [], {}
    real_step, real_save, real_flatten = torch.optim.Adam.step, common.save_and_evaluate, common.flatten

    def recording_flatten(*a, **k):
        used.append({"policy": set(), "value": set()})
        return real_flatten(*a, **k)

    def recording_step(self, *a, **k):
        which = "policy" if len(self.param_groups[0]["params"]) == 7 else "value"
        used[-1][which].add(self.param_groups[0]["lr"])
        return real_step(self, *a, **k)

    def recording_save(run, args, agent, obs_rms):
        with torch.no_grad():
            trained["means"] = agent.policy(OBS)[0].clone()
        trained["rms"] = {k: v.clone() for k, v in obs_rms.pooled().state_dict().items()}  # per env: pooled
        trained["state"] = {k: v.clone() for k, v in agent.state_dict().items()}
        return real_save(run, args, agent, obs_rms)

    monkeypatch.setattr(common, "flatten", recording_flatten)
    monkeypatch.setattr(torch.optim.Adam, "step", recording_step)
    monkeypatch.setattr(common, "save_and_evaluate", recording_save)
    args = ppo_baseline.Args(
        env_id="InvertedPendulum-v5", num_envs=2, lr_warmup_iterations=WARMUP, output_dir=str(tmp_path),
        run_name=name, quiet=True, **fields,
    )  # fmt: skip
    ppo_baseline.main(args)
    return args, read_metrics(tmp_path / name), used, trained


OBS = torch.randn(16, 4, generator=torch.Generator().manual_seed(0))  # InvertedPendulum-v5: 4 observations


@pytest.fixture(scope="module")
def long_run(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    try:
        tmp_path = tmp_path_factory.mktemp("runs")
        args, rows, used, trained = run(tmp_path, mp, "r", num_iterations=ITERATIONS, save_model=True, eval_episodes=2)
    finally:
        mp.undo()
    return tmp_path / "r", args, rows, used, trained


def test_final_score_is_the_mean_of_the_last_15_percent_of_rows(long_run):
    folder, _, rows, _, _ = long_run
    assert len(rows) == ITERATIONS
    tail = rows[-math.ceil(0.15 * ITERATIONS) :]  # 3.3 rounded up: the last 4 rows
    assert len(tail) == 4
    expected = sum(float(r["return_mean"]) for r in tail) / 4
    result = read_json(folder / "result.json")
    assert result["final_score"] == pytest.approx(expected, rel=1e-12)
    others = {float(rows[-1]["return_mean"]), sum(float(r["return_mean"]) for r in rows[-3:]) / 3}
    assert all(abs(o - expected) > 1e-6 for o in others), (others, expected)  # the test tells the rules apart


def test_learning_rate_columns_follow_the_warm_up_and_reach_the_optimisers(long_run):
    """lr_i = base min(1, i / 5) for the policy; the value's rate constant (the authors warm the policy only)."""
    _, _, rows, used, _ = long_run
    for i, (row, lrs) in enumerate(zip(rows, used), start=1):
        expected = BASE_LR * min(1.0, i / WARMUP)
        assert float(row["learning_rate"]) == pytest.approx(expected, rel=1e-12)
        assert float(row["value_learning_rate"]) == BASE_VALUE_LR
        assert lrs["policy"] == {float(row["learning_rate"])} and lrs["value"] == {BASE_VALUE_LR}, (i, lrs)


def test_value_lr_warmup_warms_the_value_rate_too(tmp_path, monkeypatch):
    _, rows, used, _ = run(tmp_path, monkeypatch, "v", num_iterations=WARMUP + 1, value_lr_warmup=True)
    for i, (row, lrs) in enumerate(zip(rows, used), start=1):
        expected = BASE_VALUE_LR * min(1.0, i / WARMUP)
        assert float(row["value_learning_rate"]) == pytest.approx(expected, rel=1e-12)
        assert lrs["value"] == {float(row["value_learning_rate"])}
    assert float(rows[0]["value_learning_rate"]) == pytest.approx(BASE_VALUE_LR / WARMUP)


def test_model_pt_reloads_the_trained_policy(long_run):
    folder, args, _, _, trained = long_run
    checkpoint = torch.load(folder / "model.pt", weights_only=True)
    agent = ppo_baseline.Agent(4, 1, args.policy_hidden_sizes, args.value_hidden_sizes)
    with torch.no_grad():
        fresh = agent.policy(OBS)[0].clone()
    agent.load_state_dict(checkpoint["agent"])
    with torch.no_grad():
        means = agent.policy(OBS)[0]
    assert torch.equal(means, trained["means"]) and not torch.allclose(fresh, means)
    for key, value in trained["rms"].items():
        assert torch.equal(checkpoint["obs_rms"][key], value), key


def test_eval_json_replayed_by_hand_with_the_frozen_statistics(tmp_path):
    """On cartpole-balance (continuous rewards, so that the episodes' seeds show), after one iteration: each
    evaluation episode k resets with seed + 1000000 + k; the observation is (raw - mean) / sqrt(var + 1e-8) clipped
    to +-10 with the checkpoint's statistics (never updated), the action the mean, clipped to the bounds."""
    args = ppo_baseline.Args(
        env_id="cartpole-balance", num_envs=2, num_iterations=1, eval_episodes=2, output_dir=str(tmp_path),
        run_name="e", quiet=True,
    )  # fmt: skip
    ppo_baseline.main(args)
    folder = tmp_path / "e"
    evaluation = read_json(folder / "eval.json")
    checkpoint = torch.load(folder / "model.pt", weights_only=True)
    env = common.make_env(args.env_id)  # the DMC task as a Gymnasium env, as the scripts see it
    agent = ppo_baseline.Agent(env.observation_space.shape[0], 1, args.policy_hidden_sizes, args.value_hidden_sizes)
    agent.load_state_dict(checkpoint["agent"])
    mean, var = checkpoint["obs_rms"]["mean"].numpy(), checkpoint["obs_rms"]["var"].numpy()
    low, high = env.action_space.low, env.action_space.high
    returns = []
    for k in range(args.eval_episodes):
        raw, _ = env.reset(seed=args.seed + 1_000_000 + k)
        total, done = 0.0, False
        while not done:
            obs = np.clip((raw - mean) / np.sqrt(var + 1e-8), -10, 10).astype(np.float32)
            with torch.no_grad():
                action = agent.policy(torch.from_numpy(obs[None]))[0][0].numpy()
            raw, reward, terminated, truncated, _ = env.step(np.clip(action, low, high))
            total, done = total + float(reward), terminated or truncated
        returns.append(total)
    env.close()
    assert evaluation["episodes"] == 2 and evaluation["returns"] == pytest.approx(returns, rel=1e-5)
    assert abs(returns[0] - returns[1]) > 1e-3, returns  # the seeds differ, and it shows
    assert evaluation["return_mean"] == pytest.approx(np.mean(returns), rel=1e-5)
    assert read_json(folder / "result.json")["eval_return_mean"] == evaluation["return_mean"]
