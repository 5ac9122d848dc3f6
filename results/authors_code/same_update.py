"""Does ppo_trajkl.py update its networks as the authors' code does, batch for batch? Runs ppo_trajkl.py at its
defaults for ITERS iterations and, at every iteration, gives the authors' update (`update_policy_value` of
algo/adappo.py at rbouftini/adappo 527d3cc, after their `compute_gaes`) the same batch, the same weights and the
same Adam moments. Prints, per iteration, both K (policy steps), the largest difference between the two codes'
advantages, value targets and updated weights, and how far the update moved the weights (for scale).

The authors' code gets only what ppo_trajkl.py collected: each trajectory's normalised observations, actions,
log-probabilities at collection, rewards and values, in the lists their `collect_trajectories` returns. Their
optimisers keep their own hyperparameters (lr 3e-4 as their `train` sets it, value lr 8e-4, Adam's defaults);
only the moments are copied. ppo_trajkl.py's run goes on from its own update, as it would without this script
(torch's RNG is restored after the authors' code): each iteration is compared from the same point.

From this repository's root, in its venv, with a checkout of the authors' 527d3cc at THEIRS:

    PYTHONPATH=THEIRS python results/authors_code/same_update.py cheetah-run 12
    PYTHONPATH=THEIRS python results/authors_code/same_update.py reacher-easy 6 RUN_FOLDER

With a RUN_FOLDER (a run of ppo_trajkl.py with a checkpoint.pt; it is copied, not changed), the comparison starts
from that checkpoint, with its arguments, for ITERS iterations. After ITERS iterations the script stops the run
(ppo_trajkl.py then prints "error: Done at iteration I"; its folder is a temporary one, deleted) and prints a summary.
"""

import copy
import dataclasses
import pathlib
import shutil
import sys
import tempfile

import torch
from algo import adappo

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2]))
import common  # noqa: E402
import ppo_trajkl  # noqa: E402

task, iters, start = sys.argv[1], int(sys.argv[2]), sys.argv[3] if len(sys.argv) > 3 else None
pending = {}  # from the policy update to the value fit of the same iteration
real_stopping, real_value_fit = common.kl_early_stopping, common.ValueFit


def closure(fn):
    return dict(zip(fn.__code__.co_freevars, (c.cell_contents for c in fn.__closure__)))


def flat_params(module_or_params):
    params = module_or_params.parameters() if hasattr(module_or_params, "parameters") else module_or_params
    return torch.cat([p.detach().reshape(-1) for p in params])


def in_our_order(net):
    """Their network's parameters in the order of ours (their policy lists its log-std first: module's own first)."""
    return [p for layer in (net.l1, net.l2, net.l3) for p in (layer.weight, layer.bias)] + (
        [net.logstds] if hasattr(net, "logstds") else []
    )


def copy_moments(ours, theirs, their_params):
    """Our Adam's per-parameter state into theirs, in their parameters' shape (their log-std is (1, A), ours (A,))
    and dtype; their hyperparameters stay theirs."""
    for mine, p in zip([p for g in ours.param_groups for p in g["params"]], their_params, strict=True):
        if mine in ours.state:
            state = ours.state[mine]
            theirs.state[p] = {k: v.reshape(p.shape).to(p.dtype, copy=True) if v.dim() else v.clone() for k, v in
                               state.items()}  # fmt: skip


def checked_stopping(evaluate, optimizer, *args):
    """Before our policy update: keep what the authors' update needs (weights, moments, batch); then run ours."""
    cells = closure(evaluate)
    agent, b = cells["agent"], cells["b"]
    pending.update(
        policy=copy.deepcopy(agent.actor_mean.state_dict()), logstd=agent.actor_logstd.detach().clone(),
        critic=copy.deepcopy(agent.critic.state_dict()), policy_moments=copy.deepcopy(optimizer),
        b=b, b_advantages=cells["b_advantages"], agent=agent, before=flat_params(agent.policy_parameters()),
    )  # fmt: skip
    report = real_stopping(evaluate, optimizer, *args)
    pending["ours_K"] = report.steps
    return report


def authors_update(p, value_optimizer, dtype):
    """The authors' compute_gaes and update_policy_value from this iteration's start, their networks and the batch
    in `dtype`. Returns (K, advantages, value targets, policy weights, value weights), flat."""
    b = p["b"]
    theirs, their_policy, their_value = adappo.create_agent(fake_envs, 10, 0.15, 3e-4, 1.0)
    for i, layer in zip((0, 2, 4), (their_policy.l1, their_policy.l2, their_policy.l3)):
        layer.load_state_dict({k[len(f"{i}.") :]: v for k, v in p["policy"].items() if k.startswith(f"{i}.")})
    for i, layer in zip((0, 2, 4), (their_value.l1, their_value.l2, their_value.l3)):
        layer.load_state_dict({k[len(f"{i}.") :]: v for k, v in p["critic"].items() if k.startswith(f"{i}.")})
    their_policy.logstds.data.copy_(p["logstd"].reshape(1, -1))
    their_policy.to(dtype), their_value.to(dtype)  # in place: their optimisers hold these parameters
    theirs.optimizer_policy.param_groups[0]["lr"] = 3e-4  # as their train() sets it (warmup 1, warmdown 0)
    copy_moments(p["policy_moments"], theirs.optimizer_policy, in_our_order(their_policy))
    copy_moments(value_optimizer, theirs.optimizer_value, in_our_order(their_value))

    # the batch as their collect_trajectories returns it: per trajectory, lists of per-step tensors
    trajs = [torch.nonzero(b["traj"] == j).squeeze(1) for j in range(int(b["traj"].max()) + 1)]
    actions = [list(b["actions"][i].to(dtype)) for i in trajs]
    states = [list(b["obs"][i].to(dtype).unsqueeze(1)) for i in trajs]
    logprobs = [list(b["logprobs"][i].to(dtype).unsqueeze(1)) for i in trajs]
    values = [list(b["values"][i].to(dtype).unsqueeze(1)) for i in trajs]
    rewards = [b["rewards"][i].tolist() for i in trajs]
    advantages, returns = theirs.compute_gaes(rewards, values, 0.99, 0.97)
    steps, step = [0], theirs.optimizer_policy.step

    def counted(*a, **kw):
        steps[0] += 1
        return step(*a, **kw)

    theirs.optimizer_policy.step = counted
    theirs.update_policy_value(actions, states, logprobs, advantages, returns)
    return (steps[0], torch.cat(advantages).float(), torch.cat(returns).float(),
            flat_params(in_our_order(their_policy)), flat_params(in_our_order(their_value)))  # fmt: skip


def checked_value_fit(fn, background=False):
    """The authors' update of this iteration (their value steps run inside it), in float32 as they run it and in
    float64 (the reference: how far float32's rounding alone moves an update), then our value fit."""
    p, cells = pending, closure(fn)
    agent, b = p["agent"], p["b"]
    value_before = flat_params(agent.critic)
    rng = torch.get_rng_state()  # their networks' init and value loss draw from it: leave our run's RNG as it was
    k, adv, ret, policy, value = authors_update(p, cells["value_optimizer"], torch.float32)
    k64, _, _, policy64, value64 = authors_update(p, cells["value_optimizer"], torch.float64)
    torch.set_rng_state(rng)
    fit = real_value_fit(fn, background)  # moves our value optimiser: after the authors' updates copied it
    ours_policy, ours_value = flat_params(agent.policy_parameters()), flat_params(agent.critic)
    policy_moved, value_moved = (ours_policy - p["before"]).norm(), (ours_value - value_before).norm()
    # distances as a fraction of the size of our update: theirs from ours, and each from the float64 reference
    row = dict(
        K=p["ours_K"], K_theirs=k, K_theirs64=k64,
        advantages=(adv - p["b_advantages"]).abs().max().item(), targets=(ret - b["returns"]).abs().max().item(),
        policy=((policy - ours_policy).norm() / policy_moved).item(),
        policy_theirs=((policy - policy64).norm() / policy_moved).item(),
        policy_ours=((ours_policy - policy64).norm() / policy_moved).item(),
        value=((value - ours_value).norm() / value_moved).item(),
        value_theirs=((value - value64).norm() / value_moved).item(),
        value_ours=((ours_value - value64).norm() / value_moved).item(),
    )  # fmt: skip
    rows.append(row)
    print(f"iteration {len(rows)}: K ours {row['K']}, theirs {k} (float64: {k64}) | max |diff| advantages "
          f"{row['advantages']:.1e}, value targets {row['targets']:.1e} | / |our update|: |theirs - ours| policy "
          f"{row['policy']:.1e} value {row['value']:.1e}; from float64: theirs {row['policy_theirs']:.1e} "
          f"{row['value_theirs']:.1e}, ours {row['policy_ours']:.1e} {row['value_ours']:.1e}", flush=True)  # fmt: skip
    if len(rows) == iters:
        raise Done
    return fit


class Done(Exception):
    pass


class fake_envs:  # what their create_agent reads
    pass


probe = common.make_env(task)
fake_envs.single_observation_space, fake_envs.single_action_space = probe.observation_space, probe.action_space
probe.close()
rows = []
common.kl_early_stopping, common.ValueFit = checked_stopping, checked_value_fit
with tempfile.TemporaryDirectory() as out:
    if start is None:
        args = ppo_trajkl.Args(env_id=task, output_dir=out, quiet=True)
    else:  # continue a copy of the run, with the arguments its checkpoint holds
        saved = torch.load(pathlib.Path(start) / "checkpoint.pt", weights_only=True)["args"]
        fields = {f.name for f in dataclasses.fields(ppo_trajkl.Args)}
        args = ppo_trajkl.Args(**{k: v for k, v in saved.items() if k in fields})
        args = dataclasses.replace(args, output_dir=out, resume=True, quiet=True, eval_episodes=0, capture_video=False)
        assert args.env_id == task, f"{start} is a run on {args.env_id}"
        shutil.copytree(start, pathlib.Path(out) / args.run_name)
    try:
        ppo_trajkl.main(args)
    except Done:  # after ITERS comparisons
        pass
same_k = sum(r["K"] == r["K_theirs"] for r in rows)
big = {k: max(r[k] for r in rows) for k in rows[0]}
print(f"{task}, {len(rows)} iterations: K equal in {same_k}; largest over iterations: |diff| advantages "
      f"{big['advantages']:.1e}, value targets {big['targets']:.1e}; / |our update|: |theirs - ours| policy "
      f"{big['policy']:.1e} value {big['value']:.1e}; from float64: theirs {big['policy_theirs']:.1e} "
      f"{big['value_theirs']:.1e}, ours {big['policy_ours']:.1e} {big['value_ours']:.1e}")  # fmt: skip
