"""Shared by the tests of the surrogate-loss baselines (espo, spo, rpo, alphappo): a tiny Gaussian policy, and a
padded rollout of unequal episodes."""

import torch


def policy_batch(m=64, obs_dim=3, act_dim=2, seed=0):
    """A linear-Gaussian policy with parameters (W, b, log_std) and a batch of M samples drawn from it.

    Returns (params, logprob, advantages): logprob() recomputes log pi_theta(a|s) (M,) with the graph.
    """
    g = torch.Generator().manual_seed(seed)
    w = torch.randn(act_dim, obs_dim, generator=g).requires_grad_()
    b = torch.randn(act_dim, generator=g).requires_grad_()
    log_std = (0.3 * torch.randn(act_dim, generator=g)).requires_grad_()
    obs = torch.randn(m, obs_dim, generator=g)
    with torch.no_grad():
        actions = obs @ w.T + b + log_std.exp() * torch.randn(m, act_dim, generator=g)
    advantages = torch.randn(m, generator=g)

    def logprob():
        mean, std = obs @ w.T + b, log_std.exp()
        return torch.distributions.Normal(mean, std).log_prob(actions).sum(-1)

    return [w, b, log_std], logprob, advantages


def padded_episodes(mask):
    """common.Episodes of zeros (1-d obs and actions) with this (T, N) mask: for flattening per-step tensors."""
    import common

    t_max, n = mask.shape
    return common.Episodes(
        obs=torch.zeros(t_max, n, 1), actions=torch.zeros(t_max, n, 1), logprobs=torch.zeros(t_max, n),
        means=torch.zeros(t_max, n, 1), stds=torch.ones(t_max, n, 1), rewards=torch.zeros(t_max, n), mask=mask,
        lengths=mask.sum(0).long(), terminated=torch.zeros(n, dtype=torch.bool), final_obs=torch.zeros(n, 1),
        returns=torch.zeros(n),
    )  # fmt: skip
