"""spo.py: SPO's loss against hand-computed values, its gradient at r = 1, and its trust-region maximum."""

import sys

import pytest
import torch
from conftest import ROOT
from surrogate_helpers import policy_batch

sys.path.insert(0, str(ROOT))
import spo  # noqa: E402

RATIO = [0.5, 1.2, 1.0, 2.0]
ADV = [1.0, -2.0, 0.5, 3.0]


def test_loss_and_gradient_by_hand():
    # per sample r A - |A| (r - 1)^2 / (2 * 0.45): 0.5 - 0.25/0.9, -2.4 - 0.08/0.9, 0.5, 6 - 3/0.9; they sum to 0.9
    ratio = torch.tensor(RATIO, requires_grad=True)
    loss = spo.spo_loss(ratio, torch.tensor(ADV), 0.45, 4)
    assert loss.item() == pytest.approx(-0.225, abs=1e-6)
    loss.backward()
    # d loss / d r_i = -(A_i - |A_i| (r_i - 1) / eps) / 4
    assert ratio.grad.tolist() == pytest.approx([-19 / 36, 13 / 18, -1 / 8, 11 / 12], abs=1e-6)


def test_objective_is_maximal_at_the_trust_region_edge():
    """For fixed A the SPO objective is a parabola in r with its top at r = 1 + sign(A) eps."""
    eps = 0.3
    for a, r_star in [(2.0, 1 + eps), (-0.7, 1 - eps)]:
        ratio = torch.tensor([r_star], dtype=torch.float64, requires_grad=True)
        spo.spo_loss(ratio, torch.tensor([a], dtype=torch.float64), eps, 1).backward()
        assert ratio.grad.item() == pytest.approx(0.0, abs=1e-12)
        grid = torch.linspace(r_star - 0.5, r_star + 0.5, 101, dtype=torch.float64)
        losses = torch.stack([spo.spo_loss(g[None], torch.tensor([a], dtype=torch.float64), eps, 1) for g in grid])
        assert grid[losses.argmin()].item() == pytest.approx(r_star, abs=1e-9)


def test_gradient_at_r_equal_1_is_the_policy_gradient():
    params, logprob, adv = policy_batch()
    logp = logprob()
    ratio = (logp - logp.detach()).exp()  # r = 1 with the graph of pi_theta
    grads = torch.autograd.grad(spo.spo_loss(ratio, adv, 0.45, 16), params)
    pg = torch.autograd.grad(-(logprob() * adv).sum() / 16, params)
    for g, h in zip(grads, pg):
        torch.testing.assert_close(g, h)
