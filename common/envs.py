"""Environments: our DMC-to-Gymnasium wrapper, env-id parsing, the vector-env factory and the shared
observation normaliser."""

import os

# Headless rendering: EGL works without a display; set before dm_control imports MuJoCo's GL layer.
os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

# The paper's 13 evaluation tasks (section 4.3, Table 2).
PAPER_TASKS = (
    "ball_in_cup-catch",
    "cartpole-balance",
    "cartpole-balance_sparse",
    "cheetah-run",
    "dog-walk",
    "finger-spin",
    "fish-upright",
    "quadruped-fetch",
    "quadruped-walk",
    "reacher-easy",
    "reacher-hard",
    "walker-stand",
    "walker-walk",
)


def dmc_tasks():
    """All DMC suite tasks as `domain-task` strings (imports dm_control lazily: it is slow)."""
    from dm_control import suite

    return [f"{d}-{t}" for d, t in suite.ALL_TASKS]


def parse_env_id(env_id):
    """Resolve an --env-id to ("dmc", "domain-task") or ("gym", id) without building anything.

    Accepts `cheetah-run`, `dm_control/cheetah-run-v0` and any registered Gymnasium id (`Hopper-v5`).
    Raises ValueError with the list of DMC tasks for anything else.
    """
    name = env_id
    if name.startswith("dm_control/"):
        name = name[len("dm_control/") :].removesuffix("-v0")
    tasks = dmc_tasks()
    if name in tasks:
        return "dmc", name
    if env_id in gym.registry:
        if gym.spec(env_id).max_episode_steps is None:
            raise ValueError(f"--env-id {env_id}: Gymnasium task has no time limit; a rollout needs one")
        return "gym", env_id
    raise ValueError(
        f"--env-id {env_id!r} is neither a DMC task nor a registered Gymnasium id. "
        f"DMC tasks (domain-task, or dm_control/domain-task-v0): {', '.join(tasks)}"
    )


class DMCEnv(gym.Env):
    """A dm_control suite task as a Gymnasium env.

    Observations: the task's observation dict flattened to float32 in the spec's (fixed) key order.
    Actions: Box from the action spec. Seeding: `reset(seed=s)` reseeds the task's own RandomState, which
    draws the initial state. Episodes last the suite's time limit (1000 steps on the paper's tasks) and end
    with `truncated=True` (`terminated` only if the task returns discount 0, which no suite task does).
    `render()` returns an RGB frame (height, width, 3) from camera 0.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, name, render_mode="rgb_array", width=240, height=240):
        import absl.logging
        from dm_control import suite

        absl.logging.set_verbosity(absl.logging.ERROR)  # MuJoCo's model-compiler deprecation notes, per env

        domain, task = name.split("-")
        self.name = name
        self._env = suite.load(domain, task)
        self.render_mode, self._width, self._height = render_mode, width, height
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self._env.control_timestep())}
        self._keys = list(self._env.observation_spec().keys())
        dim = sum(int(np.prod(s.shape)) for s in self._env.observation_spec().values())
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        spec = self._env.action_spec()
        self.action_space = gym.spaces.Box(
            spec.minimum.astype(np.float32), spec.maximum.astype(np.float32), spec.shape, np.float32
        )

    def _obs(self, time_step):
        return np.concatenate([np.asarray(time_step.observation[k], np.float32).ravel() for k in self._keys])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._env.task.random.seed(seed)
        return self._obs(self._env.reset()), {}

    def step(self, action):
        time_step = self._env.step(action)
        terminated = time_step.last() and time_step.discount == 0.0
        truncated = time_step.last() and not terminated
        return self._obs(time_step), float(time_step.reward or 0.0), terminated, truncated, {}

    def render(self):
        return self._env.physics.render(self._height, self._width, camera_id=0)


def make_env(env_id, render_mode=None):
    """One env for an --env-id (see parse_env_id)."""
    kind, name = parse_env_id(env_id)
    if kind == "dmc":
        return DMCEnv(name, render_mode=render_mode or "rgb_array")
    return gym.make(name, render_mode=render_mode)


def make_vec_env(env_id, num_envs, render_first=False):
    """N copies of the env in one process. SyncVectorEnv: on 2 cores it was 2-3x faster than
    AsyncVectorEnv for 16 DMC envs (one env step costs ~60 us, far less than inter-process traffic).
    render_first: env 0 renders rgb_array frames (for --capture-video)."""
    modes = ["rgb_array" if render_first else None] + [None] * (num_envs - 1)
    envs = gym.vector.SyncVectorEnv([lambda m=m: make_env(env_id, m) for m in modes])
    assert isinstance(envs.single_action_space, gym.spaces.Box), "continuous actions only"
    return envs


def plain_random_state(state):
    """A numpy RandomState's get_state() as plain Python values (a checkpoint then loads with weights_only=True)."""
    name, keys, pos, has_gauss, cached = state
    return [name, keys.tolist(), int(pos), int(has_gauss), float(cached)]


def random_state_from_plain(plain):
    name, keys, pos, has_gauss, cached = plain
    return (name, np.array(keys, dtype=np.uint32), pos, has_gauss, cached)


def get_env_rng_states(envs):
    """Each env's RNG state: what its next resets draw (the rollout resets every env at its start, so at the
    end of an iteration this, and no physics state, is all an env carries into the next one)."""
    states = []
    for env in envs.envs:
        env = env.unwrapped
        if isinstance(env, DMCEnv):
            states.append(plain_random_state(env._env.task.random.get_state()))
        else:
            states.append(env.np_random.bit_generator.state)
    return states


def set_env_rng_states(envs, states):
    for env, state in zip(envs.envs, states, strict=True):
        env = env.unwrapped
        if isinstance(env, DMCEnv):
            env._env.task.random.set_state(random_state_from_plain(state))
        else:
            env.np_random.bit_generator.state = state


def episode_limit(envs):
    """Maximum steps of one episode of the vector env's task."""
    env = envs.envs[0].unwrapped
    if isinstance(env, DMCEnv):
        return int(env._env._step_limit)
    return int(envs.envs[0].spec.max_episode_steps)


class RunningMeanStd:
    """Observation normaliser: a running mean/var, shared by all N envs (one statistic over every observation
    seen) or, with num_envs = N, one per env, as the authors' code (one gymnasium NormalizeObservation wrapper
    per env, with the same initial values and update).

    `normalize` clips to [-clip, clip]. Set `frozen = True` to stop updating (evaluation). `pooled()`: one
    shared normaliser of all the envs' observations (what a saved policy is evaluated with).
    `state_dict()` / `load_state_dict()` hold plain tensors, so a checkpoint loads with weights_only=True.
    """

    def __init__(self, shape, clip=10.0, eps=1e-8, num_envs=None):
        self.per_env = num_envs is not None
        shape = (num_envs, *shape) if self.per_env else shape
        self.mean, self.var = np.zeros(shape), np.ones(shape)
        self.count = np.full(num_envs, 1e-4) if self.per_env else 1e-4
        self.clip, self.eps, self.frozen = clip, eps, False
        self._scale = 1.0 / np.sqrt(self.var + eps)

    def update(self, x, live=None):
        """x: (B, *shape) raw observations, one row per env (live: bool (B,), the envs whose episode goes on).
        Shared: Chan et al.'s parallel update with the live rows, written with few numpy calls (it runs once
        per env step). Per env: each env's row updates its own statistic, live or not, as a wrapper sees every
        step of its env. No-op when frozen."""
        if self.frozen:
            return
        if self.per_env:  # a batch of one per env: Chan's update with b_m2 = 0
            total = self.count + 1
            delta = x - self.mean
            weight = (self.count / total)[:, None]
            self.var = (self.var * self.count[:, None] + np.square(delta) * weight) / total[:, None]
            self.mean = self.mean + delta / total[:, None]
            self.count = total
            self._scale = 1.0 / np.sqrt(self.var + self.eps)
            return
        if live is not None and not live.all():
            x = x[live]
        if len(x) == 0:
            return
        b_count = len(x)
        b_mean = x.mean(0)
        total = self.count + b_count
        delta = b_mean - self.mean
        b_m2 = np.square(x - b_mean).sum(0)
        self.var = (self.var * self.count + b_m2 + np.square(delta) * (self.count * b_count / total)) / total
        self.mean = self.mean + delta * (b_count / total)
        self.count = total
        self._scale = 1.0 / np.sqrt(self.var + self.eps)

    def normalize(self, x):
        return np.clip((x - self.mean) * self._scale, -self.clip, self.clip).astype(np.float32)

    def pooled(self):
        """A shared normaliser with the statistics of every env's observations together (itself if shared)."""
        if not self.per_env:
            return self
        pooled = RunningMeanStd(self.mean.shape[1:], self.clip, self.eps)
        total = self.count.sum()
        w = (self.count / total)[:, None]
        pooled.mean = (w * self.mean).sum(0)
        pooled.var = (w * (self.var + np.square(self.mean - pooled.mean))).sum(0)
        pooled.count, pooled._scale = float(total), 1.0 / np.sqrt(pooled.var + self.eps)
        return pooled

    def state_dict(self):
        return {
            "mean": torch.as_tensor(self.mean),
            "var": torch.as_tensor(self.var),
            "count": torch.as_tensor(self.count, dtype=torch.float64) if self.per_env
            else torch.tensor(float(self.count), dtype=torch.float64),
        }  # fmt: skip

    def load_state_dict(self, state):
        if (state["mean"].dim() == 2) != self.per_env:
            kind = "per-env" if state["mean"].dim() == 2 else "shared"
            raise ValueError(f"the statistics are a {kind} normaliser's (--obs-norm {kind})")
        self.mean, self.var = state["mean"].numpy().copy(), state["var"].numpy().copy()
        self.count = state["count"].numpy().copy() if self.per_env else float(state["count"])
        self._scale = 1.0 / np.sqrt(self.var + self.eps)
