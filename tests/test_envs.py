"""The DMC wrapper, env-id parsing and the rollout of N complete episodes."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import common


def test_parse_env_id_spellings():
    assert common.parse_env_id("cheetah-run") == ("dmc", "cheetah-run")
    assert common.parse_env_id("dm_control/cheetah-run-v0") == ("dmc", "cheetah-run")
    assert common.parse_env_id("ball_in_cup-catch") == ("dmc", "ball_in_cup-catch")
    assert common.parse_env_id("Hopper-v5") == ("gym", "Hopper-v5")


def test_unknown_env_lists_the_dmc_tasks():
    with pytest.raises(ValueError, match="cheetah-run") as info:
        common.parse_env_id("cheetah-walk")
    assert "walker-walk" in str(info.value) and "cheetah-walk" in str(info.value)


def test_dmc_wrapper_spaces_dtypes_and_truncation():
    env = common.make_env("cheetah-run")
    assert env.observation_space.shape == (17,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (6,) and env.action_space.dtype == np.float32
    np.testing.assert_array_equal(env.action_space.low, -1.0)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (17,)
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert isinstance(reward, float)
        steps += 1
    assert steps == 1000 and truncated and not terminated


def test_dmc_seeding():
    env = common.make_env("walker-walk")
    first = env.reset(seed=3)[0]
    assert np.array_equal(first, env.reset(seed=3)[0])
    assert not np.array_equal(first, env.reset(seed=4)[0])
    assert not np.array_equal(first, common.make_env("walker-walk").reset(seed=5)[0])


def test_render_gives_rgb_frames():
    env = common.make_env("cartpole-balance")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (240, 240, 3) and frame.dtype == np.uint8 and frame.std() > 0


@pytest.mark.parametrize("task", common.PAPER_TASKS)
def test_all_paper_tasks_load(task):
    env = common.make_env(task)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs, *_ = env.step(env.action_space.sample())
    assert obs.shape == env.observation_space.shape


class EndsAt(gym.Env):
    """Episodes of a fixed length per env (terminated), to test padding: obs = step count."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, length):
        self.length, self.t = length, 0

    def reset(self, *, seed=None, options=None):
        self.t = 0
        return np.zeros(1, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.full(1, self.t, np.float32), 1.0, self.t >= self.length, False, {}


class ConstantAgent(torch.nn.Module):
    """The interface collect_episodes needs: actor_mean (Sequential), actor_logstd, policy()."""

    def __init__(self, obs_dim=1, act_dim=1):
        super().__init__()
        self.actor_mean = torch.nn.Sequential(torch.nn.Linear(obs_dim, act_dim))
        torch.nn.init.zeros_(self.actor_mean[0].weight)
        torch.nn.init.zeros_(self.actor_mean[0].bias)
        self.actor_logstd = torch.nn.Parameter(torch.zeros(act_dim))

    def policy(self, obs):
        mean = self.actor_mean(obs)
        return mean, self.actor_logstd.exp().expand_as(mean)


def test_rollout_of_complete_episodes_pads_and_masks():
    lengths = [3, 7, 5]
    envs = gym.vector.SyncVectorEnv([lambda n=n: EndsAt(n) for n in lengths])
    rms = common.RunningMeanStd((1,), clip=1e9)
    identity = {"mean": torch.zeros(1, dtype=torch.float64), "var": torch.full((1,), 1.0 - rms.eps).double()}
    rms.load_state_dict({**identity, "count": torch.tensor(1.0)})  # stored obs = raw step counts
    rms.frozen = True
    agent = ConstantAgent()

    for _ in range(2):  # a second call starts new episodes from a reset, never a continuation
        ep = common.collect_episodes(envs, rms, agent, max_steps=10)
        assert ep.obs.shape == (7, 3, 1) and ep.lengths.tolist() == lengths
        assert ep.mask.sum(0).tolist() == lengths and ep.rewards.sum(0).tolist() == lengths
        assert ep.terminated.tolist() == [True, True, True]
        for j, n in enumerate(lengths):
            assert ep.obs[:n, j, 0].tolist() == pytest.approx(list(range(n)), abs=1e-4)
            assert torch.all(ep.rewards[n:, j] == 0)
            assert ep.final_obs[j, 0].item() == pytest.approx(n, abs=1e-4)
        expected = common.gaussian_logprob(ep.means, ep.stds, ep.actions)
        torch.testing.assert_close(ep.logprobs, expected)


def test_rollout_samples_actions_from_the_policy():
    """Seeded, 1000 actions from N(0.3, 0.5^2): their mean and std within 3.5 standard errors (0.016, 0.011);
    a halved or squared std (0.25), or the std left out (1), is far outside."""
    torch.manual_seed(0)  # collect_episodes draws its numpy generator's seed from torch's
    envs = gym.vector.SyncVectorEnv([lambda n=n: EndsAt(n) for n in (400, 600)])
    agent = ConstantAgent()
    with torch.no_grad():
        agent.actor_mean[0].bias.fill_(0.3)
        agent.actor_logstd.fill_(math.log(0.5))
    ep = common.collect_episodes(envs, common.RunningMeanStd((1,)), agent, max_steps=1000)
    actions = ep.actions[ep.mask.bool()]
    assert actions.numel() == 1000
    assert abs(actions.mean().item() - 0.3) < 0.055 and abs(actions.std().item() - 0.5) < 0.04
    assert torch.all(ep.stds[ep.mask.bool()] == 0.5) and torch.allclose(ep.means[ep.mask.bool()], torch.tensor(0.3))


def test_rollout_records_pi_old_exactly_and_is_seeded():
    """The stored means/log-probs are torch's own (ratio 1 at the start of an update); a seed fixes actions."""
    envs = common.make_vec_env("cartpole-balance", 2)
    agent = torch.nn.Module()
    agent.actor_mean = torch.nn.Sequential(torch.nn.Linear(5, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1))
    agent.actor_logstd = torch.nn.Parameter(torch.full((1,), -0.5))
    agent.policy = lambda obs: (agent.actor_mean(obs), agent.actor_logstd.exp().expand(*obs.shape[:-1], 1))
    runs = []
    for _ in range(2):
        torch.manual_seed(0)
        envs.reset(seed=0)
        runs.append(common.collect_episodes(envs, common.RunningMeanStd((5,)), agent, max_steps=1000))
    a, b = runs
    assert torch.equal(a.actions, b.actions) and torch.equal(a.obs, b.obs)
    # exactly what the update computes first: the policy on `flatten`'s batch (a matmul's rounding may depend on the
    # batch's shape and row order, so the padded (T, N) layout agrees only to float32 rounding)
    flat = common.flatten(a)
    with torch.no_grad():
        flat_mean, flat_std = agent.policy(flat["obs"])
        mean, std = agent.policy(a.obs)
    assert torch.equal(flat["means"], flat_mean) and torch.equal(flat["stds"], flat_std)
    assert torch.equal(flat["logprobs"], common.gaussian_logprob(flat_mean, flat_std, flat["actions"]))
    torch.testing.assert_close(a.means, mean, rtol=1e-5, atol=1e-6)
    # the numpy copy that chose the actions agrees with torch to float32 rounding
    np_mean, np_std = common.numpy_actor(agent.actor_mean, agent.actor_logstd)(a.obs[0].numpy())
    np.testing.assert_allclose(np_mean, mean[0].numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np_std, std[0].numpy(), rtol=1e-6)
