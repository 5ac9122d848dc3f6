"""The maths of trpo.py, tr_ppo_rb.py and spu.py against independent computations (closed forms, explicit
Hessians, torch.linalg.solve, torch.distributions)."""

import math
import sys

import pytest
import torch
from conftest import ROOT

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))  # the scripts are modules of the repository root, not of a package

import common  # noqa: E402
import spu  # noqa: E402
import tr_ppo_rb  # noqa: E402
import trpo  # noqa: E402

Normal, Independent = torch.distributions.Normal, torch.distributions.Independent


# Exact diagonal-Gaussian KL (common.gaussian_kl, the constraint of all three scripts)


def test_gaussian_kl_matches_torch_distributions_in_both_directions():
    g = torch.Generator().manual_seed(0)
    mean_p, mean_q = torch.randn(5, 3, generator=g), torch.randn(5, 3, generator=g)
    std_p, std_q = torch.rand(5, 3, generator=g) + 0.3, torch.rand(5, 3, generator=g) + 0.3
    p, q = Independent(Normal(mean_p, std_p), 1), Independent(Normal(mean_q, std_q), 1)
    for (a, b), (ma, sa, mb, sb) in [
        ((p, q), (mean_p, std_p, mean_q, std_q)),
        ((q, p), (mean_q, std_q, mean_p, std_p)),
    ]:
        expected = torch.distributions.kl_divergence(a, b)  # (5,) summed over the 3 action dims
        torch.testing.assert_close(common.gaussian_kl(ma, sa, mb, sb), expected)
    assert not torch.allclose(common.gaussian_kl(mean_p, std_p, mean_q, std_q), expected)  # KL is not symmetric


def test_gaussian_kl_matches_a_monte_carlo_estimate():
    mean_p, std_p = torch.tensor([0.3, -1.0, 0.0]), torch.tensor([0.5, 2.0, 1.0])
    mean_q, std_q = torch.tensor([0.0, 0.5, 0.2]), torch.tensor([1.5, 0.7, 1.0])
    x = Normal(mean_p.double(), std_p.double()).sample((400_000,))  # (S, 3) from p
    logr = common.gaussian_logprob(mean_p, std_p, x) - common.gaussian_logprob(mean_q, std_q, x)  # log p/q
    estimate, se = logr.mean().item(), logr.std().item() / math.sqrt(len(logr))
    exact = common.gaussian_kl(mean_p, std_p, mean_q, std_q).item()
    assert abs(estimate - exact) < 4 * se and exact > 50 * se


# TRPO


def small_policy(seed=0, obs_dim=3, act_dim=2):
    torch.manual_seed(seed)
    agent = trpo.Agent(obs_dim, act_dim, (5,), (4,)).double()
    with torch.no_grad():
        agent.actor_logstd.copy_(torch.tensor([-0.3, 0.2]))
        agent.actor_mean[-1].weight.mul_(50)  # a mean that depends on the state at this scale
    return agent


OBS = torch.randn(7, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)


def of_flat_params(agent, fn):
    """theta -> fn(mean, std) of the policy at OBS with its flat parameter vector set to theta (the order of
    agent.policy_parameters(): the mean MLP's, then the log-std), for torch.autograd.functional."""
    names = [name for name, _ in agent.actor_mean.named_parameters()]
    sizes = [p.numel() for p in agent.policy_parameters()]

    def f(theta):
        *tensors, logstd = torch.split(theta, sizes)
        shaped = {n: t.view_as(p) for n, t, p in zip(names, tensors, agent.actor_mean.parameters())}
        mean = torch.func.functional_call(agent.actor_mean, shaped, (OBS,))
        return fn(mean, logstd.exp().expand_as(mean))

    return f


@pytest.mark.parametrize("damping", [0.0, 0.1])
def test_fisher_vector_product_is_the_explicit_hessian_of_the_mean_kl_times_v(damping):
    agent = small_policy()
    params = agent.policy_parameters()
    with torch.no_grad():  # an old policy away from the current one, so that the Hessian is not only the Fisher
        old_mean, old_std = agent.policy(OBS)
        old_mean, old_std = old_mean + 0.3 * torch.randn_like(old_mean), old_std * 1.4
    f = of_flat_params(agent, lambda mean, std: common.gaussian_kl(old_mean, old_std, mean, std).mean())
    theta = trpo.flat(params).detach()
    hessian = torch.autograd.functional.hessian(f, theta)  # (P, P)
    assert f(theta).item() > 0.05  # away from the old policy indeed
    mean, std = agent.policy(OBS)
    fvp = trpo.fisher_vector_product(common.gaussian_kl(old_mean, old_std, mean, std).mean(), params, damping)
    v = torch.randn(theta.numel(), generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    torch.testing.assert_close(fvp(v), hessian @ v + damping * v)
    torch.testing.assert_close(fvp(2 * v), 2 * fvp(v))  # the graph is reused across calls


def test_at_the_old_policy_the_kl_hessian_is_the_fisher_matrix():
    """E_s E_{a~pi}[grad log pi grad log pi^T] in closed form for the Gaussian: J^T diag(1/std^2) J for the mean
    plus 2 on the log-std diagonal, averaged over the states."""
    agent = small_policy()
    params = agent.policy_parameters()
    with torch.no_grad():
        old_mean, old_std = agent.policy(OBS)
    mean, std = agent.policy(OBS)
    fvp = trpo.fisher_vector_product(common.gaussian_kl(old_mean, old_std, mean, std).mean(), params, 0.0)
    theta = trpo.flat(params).detach()
    jac = torch.autograd.functional.jacobian(of_flat_params(agent, lambda mean, std: mean), theta)  # (S, A, P)
    fisher = torch.einsum("sap,sa,saq->pq", jac, 1 / old_std**2, jac) / OBS.shape[0]
    act_dim = old_std.shape[1]
    fisher[-act_dim:, -act_dim:] += 2 * torch.eye(act_dim, dtype=torch.float64)  # log-std is the last parameter
    v = torch.randn(theta.numel(), generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    torch.testing.assert_close(fvp(v), fisher @ v)


def test_conjugate_gradient_matches_linalg_solve_on_a_random_spd_system():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(12, 12, generator=g, dtype=torch.float64)
    a = q @ q.T + 0.5 * torch.eye(12, dtype=torch.float64)
    b = torch.randn(12, generator=g, dtype=torch.float64)
    exact = torch.linalg.solve(a, b)
    torch.testing.assert_close(trpo.conjugate_gradient(lambda v: a @ v, b, iters=40), exact)
    # with fewer iterations than the dimension: an approximation, with a residual that shrinks
    residual = [torch.linalg.norm(a @ trpo.conjugate_gradient(lambda v: a @ v, b, iters=k) - b) for k in (1, 4, 8)]
    assert residual[0] > residual[1] > residual[2] > 1e-6


def test_conjugate_gradient_stops_early_on_a_tiny_residual():
    calls = []

    def matvec(v):
        calls.append(1)
        return 3.0 * v

    b = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    torch.testing.assert_close(trpo.conjugate_gradient(matvec, b, iters=8), b / 3)
    assert len(calls) == 1  # exact after one iteration; the residual test ends the loop
    calls.clear()
    assert torch.equal(trpo.conjugate_gradient(matvec, torch.zeros(3), iters=8), torch.zeros(3)) and not calls


def synthetic_batch(agent, seed=0, m=256):
    """A flat batch as common.flatten makes it: obs, actions from the agent's policy, its logprobs, means, stds."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(m, 3, generator=g, dtype=torch.float64)
    with torch.no_grad():
        mean, std = agent.policy(obs)
        actions = mean + std * torch.randn(mean.shape, generator=g, dtype=torch.float64)
    logprobs = common.gaussian_logprob(mean, std, actions)
    advantages = torch.randn(m, generator=g, dtype=torch.float64)
    advantages = (advantages - advantages.mean()) / advantages.std()
    return {"obs": obs, "actions": actions, "logprobs": logprobs, "means": mean, "stds": std}, advantages


def surrogate_and_kl(agent, b, advantages):
    """Independently of trpo.py: mean(r A) and mean_s KL(pi_old || pi_theta) with torch.distributions."""
    with torch.no_grad():
        mean, std = agent.policy(b["obs"])
        new = Independent(Normal(mean, std), 1)
        ratio = (
            new.log_prob(b["actions"]) - Independent(Normal(b["means"], b["stds"]), 1).log_prob(b["actions"])
        ).exp()
        kl = torch.distributions.kl_divergence(Independent(Normal(b["means"], b["stds"]), 1), new).mean()
    return (ratio * advantages).mean().item(), kl.item()


@pytest.mark.parametrize("max_kl", [0.01, 0.03, 1.0])
def test_trpo_step_stays_in_the_trust_region_and_improves_the_surrogate(max_kl):
    agent = small_policy()
    b, advantages = synthetic_batch(agent)
    before = trpo.flat(agent.policy_parameters()).detach().clone()
    surrogate_before, _ = surrogate_and_kl(agent, b, advantages)
    loss, stats = trpo.trpo_step(
        agent.policy, agent.policy_parameters(), b, advantages, len(advantages), "exact", max_kl, 0.1, 8, 0.4, 14
    )
    surrogate_after, kl_after = surrogate_and_kl(agent, b, advantages)
    assert stats["step_accepted"] == 1, stats  # this batch has a clear improving direction
    assert kl_after <= max_kl and surrogate_after > surrogate_before
    assert stats["kl_step"] == pytest.approx(kl_after) and loss == pytest.approx(-surrogate_after)
    assert stats["step_frac"] == pytest.approx(0.4 ** (stats["linesearch_iters"] - 1))
    assert not torch.equal(trpo.flat(agent.policy_parameters()), before)
    if max_kl == 0.01:
        assert kl_after > 0.5 * max_kl  # the full step is sized to the trust region: it is used, not wasted
    if max_kl == 1.0:
        assert stats["linesearch_iters"] > 1  # the quadratic model overshoots there: the line search backtracks


def test_trpo_step_that_cannot_improve_keeps_the_old_parameters_and_says_so():
    agent = small_policy()
    b, advantages = synthetic_batch(agent)
    before = [p.detach().clone() for p in agent.policy_parameters()]
    far = {**b, "stds": b["stds"] * 3}  # an old policy (that sampled the actions) beyond any small trust region
    far["logprobs"] = common.gaussian_logprob(far["means"], far["stds"], far["actions"])
    # A = 0: nothing to improve; a KL above max_kl at every fraction tried
    cases = [(b, torch.zeros_like(advantages), 0.03, "exact"), (b, torch.zeros_like(advantages), 0.03, "sample")]
    for batch, adv, max_kl, kl_estimate in [*cases, (far, advantages, 0.03, "exact")]:
        loss, stats = trpo.trpo_step(
            agent.policy, agent.policy_parameters(), batch, adv, len(adv), kl_estimate, max_kl, 0.1, 8, 0.4, 14
        )
        assert stats["step_accepted"] == 0 and stats["step_frac"] == 0.0 and stats["linesearch_iters"] == 14
        assert all(torch.equal(p, q) for p, q in zip(agent.policy_parameters(), before))
        assert loss == pytest.approx(-surrogate_and_kl(agent, batch, adv)[0])


def test_trpo_surrogate_is_minus_sum_ratio_times_advantage_over_loss_denom():
    ratio, adv = torch.tensor([0.5, 1.0, 2.0]), torch.tensor([1.0, -2.0, 3.0])
    assert trpo.surrogate_loss(ratio, adv, 3).item() == pytest.approx(-(0.5 - 2.0 + 6.0) / 3)
    assert trpo.surrogate_loss(ratio, adv, 2).item() == pytest.approx(-(0.5 - 2.0 + 6.0) / 2)


@pytest.mark.parametrize("max_kl", [0.01, 0.03])
def test_trpo_step_with_the_authors_sample_kl(max_kl):
    """--kl-estimate sample: the accepted step keeps mean(log pi_old - log pi_theta) over the samples, computed
    here with torch.distributions, within max_kl, and improves the surrogate; the loss scale does not change it."""
    steps = []
    for loss_denom in (1, 64):
        agent = small_policy()
        b, advantages = synthetic_batch(agent)
        surrogate_before, _ = surrogate_and_kl(agent, b, advantages)
        loss, stats = trpo.trpo_step(
            agent.policy, agent.policy_parameters(), b, advantages, loss_denom, "sample", max_kl, 0.1, 8, 0.4, 14
        )
        with torch.no_grad():
            mean, std = agent.policy(b["obs"])
            new_logp = Independent(Normal(mean, std), 1).log_prob(b["actions"])
            k1 = (b["logprobs"] - new_logp).mean().item()
        assert stats["step_accepted"] == 1 and k1 <= max_kl and stats["kl_step"] == pytest.approx(k1, abs=1e-6)
        assert surrogate_and_kl(agent, b, advantages)[0] > surrogate_before
        steps.append(trpo.flat(agent.policy_parameters()).detach())
    torch.testing.assert_close(steps[0], steps[1], rtol=1e-4, atol=1e-6)


# TR-PPO-RB


def hand_picked_states():
    """Old policy N(0, 1) at every state; new means 0.6 (KL = 0.18 >= delta 0.1) or 0.2 (KL = 0.02 < delta);
    action +1 gives r > 1 and action -1 gives r < 1 under both; each with A = +1 and A = -1 (8 samples)."""
    new_mean = torch.tensor([0.6, 0.6, 0.6, 0.6, 0.2, 0.2, 0.2, 0.2]).unsqueeze(1).requires_grad_()
    actions = torch.tensor([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0]).unsqueeze(1)
    advantages = torch.tensor([1.0, 1.0, -1.0, -1.0, 1.0, 1.0, -1.0, -1.0])
    old_mean, std = torch.zeros(8, 1), torch.ones(8, 1)
    ratio = (common.gaussian_logprob(new_mean, std, actions) - common.gaussian_logprob(old_mean, std, actions)).exp()
    kl = common.gaussian_kl(old_mean, std, new_mean, std).detach()
    return new_mean, ratio, advantages, kl


def test_tr_ppo_rb_rolls_back_exactly_where_kl_reaches_delta_and_r_moved_in_the_improving_direction():
    new_mean, ratio, advantages, kl = hand_picked_states()
    torch.testing.assert_close(kl, torch.tensor([0.18] * 4 + [0.02] * 4))  # mu^2 / 2
    assert (ratio[[0, 2, 4, 6]] > 1).all() and (ratio[[1, 3, 5, 7]] < 1).all()
    loss, rollback = tr_ppo_rb.tr_ppo_rb_loss(ratio, advantages, kl, delta=0.1, alpha=0.2, loss_denom=8)
    # rolled back: KL >= delta and (A > 0, r > 1) or (A < 0, r < 1); a positive advantage is constrained too
    assert rollback.tolist() == [True, False, False, True, False, False, False, False]
    r = ratio.detach()
    objective = torch.where(rollback, -0.2 * r * advantages + 1.2 * advantages, r * advantages)
    assert loss.item() == pytest.approx(-objective.mean().item())
    # gradients: the plain objective's gradient, times -alpha where rolled back
    (grad_rb,) = torch.autograd.grad(loss, new_mean, retain_graph=True)
    (grad_plain,) = torch.autograd.grad(-(ratio * advantages).mean(), new_mean)
    grad_rb, grad_plain = grad_rb.squeeze(1), grad_plain.squeeze(1)
    assert (grad_plain[rollback] != 0).all()
    torch.testing.assert_close(grad_rb[rollback], -0.2 * grad_plain[rollback])
    assert (torch.sign(grad_rb[rollback]) == -torch.sign(grad_plain[rollback])).all()
    torch.testing.assert_close(grad_rb[~rollback], grad_plain[~rollback])


def test_tr_ppo_rb_boundaries():
    adv = torch.tensor([1.0, -1.0])
    # KL exactly delta counts as outside the trust region; r A = A (r = 1) counts as improving (the authors' >=),
    # where both branches have the same value
    _, rollback = tr_ppo_rb.tr_ppo_rb_loss(torch.tensor([1.3, 0.7]), adv, torch.tensor([0.1, 0.1]), 0.1, 0.2, 2)
    assert rollback.tolist() == [True, True]
    loss, rollback = tr_ppo_rb.tr_ppo_rb_loss(torch.tensor([1.0, 1.0]), adv, torch.tensor([0.5, 0.5]), 0.1, 0.2, 2)
    assert rollback.tolist() == [True, True] and loss.item() == pytest.approx(0.0)
    _, rollback = tr_ppo_rb.tr_ppo_rb_loss(torch.tensor([1.3, 0.7]), adv, torch.tensor([0.099, 0.5]), 0.1, 0.2, 2)
    assert rollback.tolist() == [False, True]
    # continuity where r A = A: the rollback branch just above r = 1 meets the plain one just below
    for a in (1.0, -1.0):
        above, below = 1 + 1e-4 * a, 1 - 1e-4 * a  # r A slightly above A, slightly below A
        rb, plain = (tr_ppo_rb.tr_ppo_rb_loss(torch.tensor([r]), torch.tensor([a]), torch.tensor([0.5]), 0.1, 0.2, 1)
                     for r in (above, below))  # fmt: skip
        assert rb[1].item() and not plain[1].item()
        assert rb[0].item() == pytest.approx(plain[0].item(), abs=1e-3)


# SPU


def test_spu_mask_and_loss_at_hand_picked_states():
    """Old policy N(0, 1); new N(mu, s) with s = 1.2: KL(new || old)(s) = -log s + (s^2 + mu^2)/2 - 1/2, so
    d KL / d mu = mu, and d r / d mu = r (a - mu) / s^2. Masked states (KL >= eps) give no gradient."""
    s = 1.2
    mu = torch.tensor([0.0, 0.06, 0.25, 0.5, -0.05]).unsqueeze(1).requires_grad_()
    actions = torch.tensor([0.5, -1.0, 1.0, 0.3, -0.2]).unsqueeze(1)
    advantages = torch.tensor([1.0, -0.5, 2.0, -1.0, 0.7])
    new_std, old_mean, old_std = torch.full((5, 1), s), torch.zeros(5, 1), torch.ones(5, 1)
    kl = common.gaussian_kl(mu, new_std, old_mean, old_std)  # (5,) KL(pi_theta || pi_old)
    closed = -math.log(s) + (s**2 + mu.detach().squeeze(1) ** 2) / 2 - 0.5
    torch.testing.assert_close(kl.detach(), closed)
    eps, lam = 0.04, 1.9
    mask = closed < eps
    assert mask.tolist() == [True, True, False, False, True]  # 0.0377, 0.0395, 0.0689, 0.1627, 0.0389
    logr = common.gaussian_logprob(mu, new_std, actions) - common.gaussian_logprob(old_mean, old_std, actions)
    ratio = logr.exp()
    loss, stop = spu.spu_loss(ratio, advantages, kl, delta=0.1, kl_eps=eps, lam=lam, loss_denom=5)
    r = ratio.detach()
    expected = ((closed - r * advantages / lam) * mask).mean()
    assert loss.item() == pytest.approx(expected.item()) and stop is False  # mean KL 0.0695 <= 0.1
    (grad,) = torch.autograd.grad(loss, mu)
    m_, a_ = mu.detach().squeeze(1), actions.squeeze(1)
    expected_grad = (m_ - advantages * r * (a_ - m_) / (s**2 * lam)) * mask / 5
    torch.testing.assert_close(grad.squeeze(1), expected_grad)
    assert (grad.squeeze(1)[~mask] == 0).all()


def test_spu_stopping_rule_at_hand_picked_kls():
    ratio, adv = torch.ones(4), torch.tensor([1.0, -1.0, 0.5, -0.5])
    kl = torch.tensor([0.0625, 0.125, 0.25, 0.0625])  # mean 0.125, exact in binary

    def stop(kl, delta):
        return spu.spu_loss(ratio[: len(kl)], adv[: len(kl)], kl, delta=delta, kl_eps=0.04, lam=1.9, loss_denom=1)[1]

    assert stop(kl, 0.125) is False  # stops once the mean is above delta, not at it
    assert stop(kl, 0.12) is True
    assert stop(kl * 0.5, 0.12) is False
    assert stop(torch.tensor([0.0, math.inf]), 0.1) is True  # an infinite KL is far outside: stop
    loss, stop_nan = spu.spu_loss(ratio[:2], adv[:2], torch.tensor([0.0, math.nan]), 0.1, 0.04, 1.9, 1)
    assert stop_nan is False and math.isnan(loss.item())  # a NaN does not stop quietly: the loss check fails on it


# The authors' per-sample estimates (the default --kl-estimate sample of tr_ppo_rb.py and spu.py)


def test_tr_ppo_rb_sample_estimate_fires_exactly_where_the_authors_formula_says():
    """The authors' rule (rbouftini/adappo 527d3cc, algo/trpporb.py): kl = log pi_old - log pi_theta = -log r,
    rolled back where kl >= delta and r A >= A. Written out here for r on both sides of 1 and of e^-delta, for
    both signs of A: it fires only for A < 0 with r <= e^-delta, never for a positive advantage."""
    delta, alpha = 0.1, 0.2
    r = torch.tensor([1.5, 1.05, 0.95, math.exp(-delta), 0.8, 0.5] * 2, dtype=torch.float64)
    a = torch.tensor([1.0] * 6 + [-1.0] * 6, dtype=torch.float64)
    kl = tr_ppo_rb.sample_kl(r.log(), None, None, None, "sample")
    torch.testing.assert_close(kl, -r.log())
    expected = [bool(-math.log(ri) >= delta and ri * ai >= ai) for ri, ai in zip(r.tolist(), a.tolist())]
    assert expected == [False] * 6 + [False, False, False, True, True, True]
    loss, rollback = tr_ppo_rb.tr_ppo_rb_loss(r, a, kl, delta, alpha, 2)
    assert rollback.tolist() == expected
    objective = [-alpha * ri * ai + (1 + alpha) * ai if e else ri * ai for ri, ai, e in zip(r, a, expected)]
    assert loss.item() == pytest.approx(-sum(objective) / 2)


def test_tr_ppo_rb_exact_estimate_fires_for_both_signs():
    """--kl-estimate exact: the per-state KL(pi_old || pi_theta) of the hand-picked states, as before."""
    new_mean, ratio, advantages, _ = hand_picked_states()
    mean, std = new_mean.detach(), torch.ones(8, 1)
    b = {"means": torch.zeros(8, 1), "stds": torch.ones(8, 1)}
    kl = tr_ppo_rb.sample_kl(ratio.log(), b, mean, std, "exact")
    _, rollback = tr_ppo_rb.tr_ppo_rb_loss(ratio.detach(), advantages, kl, 0.1, 0.2, 8)
    assert rollback.tolist() == [True, False, False, True, False, False, False, False]


def test_spu_sample_estimate_is_the_authors():
    """The authors' SPU (algo/spu.py): kl = 0.5 (log r)^2 with its gradient, the mask kl <= eps (a sample exactly
    at eps stays in), the stop on the batch mean > delta; loss sum / N."""
    logr = torch.tensor([0.0, 0.2, -0.2, math.sqrt(0.08), 0.3, -0.5], dtype=torch.float64, requires_grad=True)
    adv = torch.tensor([1.0, -1.0, 2.0, 0.5, 1.0, -2.0], dtype=torch.float64)
    kl = spu.spu_kl(logr, None, None, None, "sample")
    torch.testing.assert_close(kl.detach(), 0.5 * logr.detach() ** 2)  # 0, 0.02, 0.02, 0.04, 0.045, 0.125
    eps, lam = 0.04, 1.9
    loss, stop = spu.spu_loss(logr.exp(), adv, kl, delta=0.05, kl_eps=eps, lam=lam, loss_denom=2)
    keep = torch.tensor([1.0, 1.0, 1.0, 1.0, 0.0, 0.0], dtype=torch.float64)
    r = logr.detach().exp()
    assert loss.item() == pytest.approx((((0.5 * logr.detach() ** 2 - r * adv / lam) * keep).sum() / 2).item())
    assert stop is False  # mean kl 0.25 / 6 = 0.0417 <= 0.05
    assert spu.spu_loss(logr.exp(), adv, kl, delta=0.04, kl_eps=eps, lam=lam, loss_denom=2)[1] is True
    loss.backward()  # d/dl [(0.5 l^2 - e^l A / lambda) keep] / 2: the masked samples give no gradient
    torch.testing.assert_close(logr.grad, (logr.detach() - r * adv / lam) * keep / 2)


# TRPO's step against the explicit-Hessian natural-gradient step


@pytest.mark.parametrize("damping", [0.01, 0.1])
def test_trpo_full_step_is_the_natural_gradient_step_of_the_explicit_hessian(damping):
    """--kl-estimate exact, enough CG iterations to converge (34 parameters) and a max_kl small enough that the
    line search takes the full step: the step is sqrt(2 max_kl / x^T H x) x with x = H^-1 g, H the Hessian of the
    mean exact KL at the old parameters (autograd.functional.hessian) plus damping, g the surrogate's gradient."""
    agent = small_policy()
    b, advantages = synthetic_batch(agent)
    params = agent.policy_parameters()
    theta = trpo.flat(params).detach().clone()
    sizes = [p.numel() for p in params]
    names = [name for name, _ in agent.actor_mean.named_parameters()]

    def policy_at(theta):
        *tensors, logstd = torch.split(theta, sizes)
        shaped = {n: t.view_as(p) for n, t, p in zip(names, tensors, agent.actor_mean.parameters())}
        mean = torch.func.functional_call(agent.actor_mean, shaped, (b["obs"],))
        return mean, logstd.exp().expand_as(mean)

    def mean_kl(theta):
        mean, std = policy_at(theta)
        old = Independent(Normal(b["means"], b["stds"]), 1)
        return torch.distributions.kl_divergence(old, Independent(Normal(mean, std), 1)).mean()

    def surrogate(theta):
        mean, std = policy_at(theta)
        ratio = (Independent(Normal(mean, std), 1).log_prob(b["actions"]) - b["logprobs"]).exp()
        return (ratio * advantages).sum()  # loss_denom 1: g large enough that CG runs to convergence

    h = torch.autograd.functional.hessian(mean_kl, theta) + damping * torch.eye(theta.numel(), dtype=theta.dtype)
    g = torch.autograd.functional.jacobian(surrogate, theta)
    assert torch.linalg.eigvalsh(h).min() >= damping * (1 - 1e-9)  # positive definite: H is a Fisher matrix
    x = torch.linalg.solve(h, g)
    max_kl = 0.002
    expected = (2 * max_kl / (x @ h @ x)) ** 0.5 * x
    _, stats = trpo.trpo_step(agent.policy, params, b, advantages, 1, "exact", max_kl, damping, 100, 0.4, 14)
    assert stats["step_accepted"] == 1 and stats["linesearch_iters"] == 1, stats  # the full step
    step = trpo.flat(agent.policy_parameters()).detach() - theta
    torch.testing.assert_close(step, expected, rtol=1e-5, atol=1e-7)
    # the step is not the gradient's direction: a plain (scaled) gradient step would differ
    cos = (g @ step / (g.norm() * step.norm())).item()
    assert cos < 0.99, cos


# The direction of the exact KL each loss receives (--kl-estimate exact)


def test_exact_kl_directions_tr_ppo_rb_old_to_new_spu_new_to_old():
    """Old N(0.2, 1) and new N(-0.1, 2) per dim: KL(old || new) = 0.4 and KL(new || old) = 1.27 per dim differ."""
    old_mean, old_std = torch.full((4, 2), 0.2), torch.ones(4, 2)
    new_mean, new_std = torch.full((4, 2), -0.1), torch.full((4, 2), 2.0)
    old, new = Independent(Normal(old_mean, old_std), 1), Independent(Normal(new_mean, new_std), 1)
    old_to_new, new_to_old = torch.distributions.kl_divergence(old, new), torch.distributions.kl_divergence(new, old)
    assert (new_to_old - old_to_new).abs().min() > 0.5
    b = {"means": old_mean, "stds": old_std}
    logratio = torch.zeros(4)  # unused by the exact estimates
    torch.testing.assert_close(tr_ppo_rb.sample_kl(logratio, b, new_mean, new_std, "exact"), old_to_new)
    torch.testing.assert_close(spu.spu_kl(logratio, b, new_mean, new_std, "exact"), new_to_old)


@pytest.mark.parametrize("script", ["tr_ppo_rb", "spu"])
def test_exact_kl_reaching_the_loss_of_a_real_run(script, tmp_path, monkeypatch):
    """In process, --kl-estimate exact: at every call of the loss, the kl it receives is, exactly, the per-state KL
    of the batch's behaviour policy and the policy's last output in the script's direction (TR-PPO-RB: KL(pi_old ||
    pi_theta), SPU: KL(pi_theta || pi_old)); the other direction differs once the policy has moved."""
    module = {"tr_ppo_rb": tr_ppo_rb, "spu": spu}[script]
    loss_name = {"tr_ppo_rb": "tr_ppo_rb_loss", "spu": "spu_loss"}[script]
    batches, outputs, checked = [], [], []
    real_flatten, real_policy, real_loss = common.flatten, module.Agent.policy, getattr(module, loss_name)

    def recording_flatten(*a, **k):
        batches.append(real_flatten(*a, **k))
        return batches[-1]

    def recording_policy(self, obs):
        outputs.append(real_policy(self, obs))
        return outputs[-1]

    def recording_loss(ratio, advantages, kl, *a):
        b, (mean, std) = batches[-1], (t.detach() for t in outputs[-1])
        old_new = common.gaussian_kl(b["means"], b["stds"], mean, std)
        new_old = common.gaussian_kl(mean, std, b["means"], b["stds"])
        expected, other = (old_new, new_old) if script == "tr_ppo_rb" else (new_old, old_new)
        assert torch.equal(kl.detach(), expected)
        checked.append(not torch.allclose(kl.detach(), other, rtol=0, atol=1e-9))
        return real_loss(ratio, advantages, kl, *a)

    monkeypatch.setattr(common, "flatten", recording_flatten)
    monkeypatch.setattr(module.Agent, "policy", recording_policy)
    monkeypatch.setattr(module, loss_name, recording_loss)
    args = module.Args(
        env_id="InvertedPendulum-v5", num_envs=2, num_iterations=2, kl_estimate="exact", output_dir=str(tmp_path),
        run_name="r", quiet=True,
    )  # fmt: skip
    module.main(args)
    assert len(checked) > 2 and sum(checked) >= len(checked) // 2, checked  # the directions told apart
