"""alphappo.py: D_alpha and the loss against direct formulas and hand values, continuity across alpha = 1 and
alpha = 0, non-negativity in expectation under the old policy (against quadrature), and overflow safety."""

import math
import sys

import numpy as np
import pytest
import torch
from conftest import ROOT
from surrogate_helpers import policy_batch

sys.path.insert(0, str(ROOT))
import alphappo  # noqa: E402


def d_alpha(logratio, alpha, divergence="centred"):
    """D_alpha per sample, read off the loss: beta = 1, advantages 0 and loss_denom 1 leave D_alpha of one sample."""
    l = torch.as_tensor([logratio], dtype=torch.float64)
    return alphappo.alphappo_loss(l, torch.zeros(1, dtype=torch.float64), alpha, 1.0, 1, divergence).item()


def direct(r, alpha):
    """The centred formula of the header, term by term in plain floats."""
    if alpha == 1:
        return r - 1 - math.log(r)
    if alpha == 0:
        return r * math.log(r) - r + 1
    return (r ** (1 - alpha) - 1) / (alpha * (alpha - 1)) + (r - 1) / alpha


def authors(r, alpha):
    """The authors' code (rbouftini/adappo 527d3cc, algo/alphappo.py), branch by branch in plain floats."""
    if abs(alpha - 1) < 1e-4:
        return -math.log(r)
    if abs(alpha) < 1e-4:
        return r * math.log(r)
    r = min(max(r, 1e-8), 1e8)
    return (r ** (1 - alpha) - 1) / (alpha * (alpha - 1))


@pytest.mark.parametrize(
    "r, alpha, expected",
    [
        (2.0, 2.0, 0.25),
        (0.5, 2.0, 0.25),
        (2.0, -1.0, 0.5),
        (math.e, 1.0, math.e - 2),
        (math.e, 0.0, 1.0),
        (1.0, 2.5, 0.0),
    ],
)
def test_centred_hand_values(r, alpha, expected):
    # (2^-1 - 1)/2 + 1/2 = 0.25; (2 - 1)/2 - 0.5/2 = 0.25; (4 - 1)/2 - 1 = 0.5; e - 1 - 1; e - e + 1; 0 at r = 1
    assert d_alpha(math.log(r), alpha) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(
    "r, alpha, expected",
    [(2.0, 2.0, -0.25), (0.5, 2.0, 0.5), (2.0, -1.0, 1.5), (math.e, 1.0, -1.0), (math.e, 0.0, math.e), (1.0, 2.5, 0.0),
     (1e12, 2.5, (1e8**-1.5 - 1) / 3.75), (1e-12, -2.0, ((1e-8) ** 3 - 1) / 6)],
)  # fmt: skip
def test_authors_hand_values(r, alpha, expected):
    # (2^-1 - 1)/2; (2 - 1)/2; (4 - 1)/2; -log e; e log e; 0 at r = 1; r clamped to [1e-8, 1e8] as the authors do
    assert d_alpha(math.log(r), alpha, "authors") == pytest.approx(expected, rel=1e-10, abs=1e-12)


@pytest.mark.parametrize("alpha", [-2.0, -0.5, 0.3, 1.7, 2.5, 4.0, 1.0, 0.0, 1 + 5e-5, -5e-5])
def test_against_the_direct_formulas(alpha):
    for r in [0.05, 0.4, 0.9, 1.0, 1.3, 3.0, 20.0]:
        assert d_alpha(math.log(r), alpha, "authors") == pytest.approx(authors(r, alpha), rel=1e-6, abs=1e-9)
        if alpha in (-2.0, -0.5, 0.3, 1.7, 2.5, 4.0, 1.0, 0.0):
            assert d_alpha(math.log(r), alpha) == pytest.approx(direct(r, alpha), rel=1e-10, abs=1e-12)


@pytest.mark.parametrize("limit", [0.0, 1.0])
def test_centred_is_continuous_across_alpha_0_and_1(limit):
    for r in [0.1, 0.5, 0.99, 1.5, 4.0]:
        at = d_alpha(math.log(r), limit)
        assert at == pytest.approx(direct(r, limit), rel=1e-12)
        for h in [1e-2, 1e-4, 1e-6, 1e-8]:
            for a in (limit - h, limit + h):
                # D_alpha is smooth in alpha: |D(alpha) - D(limit)| = O(h), and no blow-up from the 0/0 form
                assert abs(d_alpha(math.log(r), a) - at) <= 10 * h * max(1.0, abs(at)), (r, a)


def test_authors_is_continuous_across_alpha_1_sample_by_sample():
    for r in [0.1, 0.5, 0.99, 1.5, 4.0]:
        at = d_alpha(math.log(r), 1.0, "authors")
        assert at == pytest.approx(-math.log(r), rel=1e-12)
        for h in [1e-2, 1e-3, 1e-4 + 1e-6, 5e-5]:  # both sides of the authors' branch at |alpha - 1| < 1e-4
            for a in (1 - h, 1 + h):
                assert abs(d_alpha(math.log(r), a, "authors") - at) <= 10 * h * max(1.0, abs(at)), (r, a)


def test_authors_at_alpha_0_is_continuous_in_expectation_only():
    """Near alpha = 0 the authors' formula is the centred one minus (r - 1) / alpha: it diverges sample by sample
    (no formula can be continuous there and keep the limit r log r), but its expectation under pi_old, where
    E[r - 1] = 0, is continuous through 0 and equals KL(pi_theta || pi_old) at 0 (quadrature)."""
    r = 1.5
    assert abs(d_alpha(math.log(r), 1e-3, "authors")) > 100 * abs(d_alpha(math.log(r), 0.0, "authors"))
    at = gaussian_expectation(0.0, 0.0, 1.0, 0.3, 0.95, authors)
    kl_new_old = -math.log(0.95) + (0.95**2 + 0.3**2) / 2 - 0.5
    assert at == pytest.approx(kl_new_old, rel=1e-6)
    for a in (-1e-3, 1e-3):
        assert gaussian_expectation(a, 0.0, 1.0, 0.3, 0.95, authors) == pytest.approx(at, abs=1e-2)


def test_centred_is_the_authors_loss_with_shifted_advantages():
    """The issue's identity: sum[(1-b)(-r A) + b (D_authors + (r-1)/a)] = authors' loss at A - b/(a(1-b)), minus
    b/a per sample. So the centred form is not a zero-mean change of the minimised batch loss."""
    params, logprob, adv = policy_batch()
    alpha, beta = 2.5, 0.45
    logratio = logprob() - logprob().detach() + 0.1 * torch.randn(len(adv), generator=torch.Generator().manual_seed(1))
    centred = alphappo.alphappo_loss(logratio, adv, alpha, beta, 16, "centred")
    shifted = alphappo.alphappo_loss(logratio, adv - beta / (alpha * (1 - beta)), alpha, beta, 16, "authors")
    assert centred.item() == pytest.approx(shifted.item() - beta / alpha * len(adv) / 16, rel=1e-5)


def test_loss_and_gradient_by_hand():
    """alpha 2, beta 0.25, r = (2, 0.5), A = (1, -1), loss_denom 2 (a trajectory of 2 steps... averaged over 2):
    centred D = (0.25, 0.25): loss = [0.75 * (-2 + 0.5) + 0.25 * 0.5] / 2 = -0.5. d/dl: [(1-beta)(-r A) + beta
    (r - r^(1-alpha)) / alpha] / 2. authors' D = (-0.25, 0.5): loss = [0.75 * -1.5 + 0.25 * 0.25] / 2."""
    logratio = torch.tensor([math.log(2.0), math.log(0.5)], requires_grad=True)
    loss = alphappo.alphappo_loss(logratio, torch.tensor([1.0, -1.0]), 2.0, 0.25, 2, "centred")
    assert loss.item() == pytest.approx(-0.5, abs=1e-6)
    loss.backward()
    assert logratio.grad.tolist() == pytest.approx([(-1.5 + 0.1875) / 2, (0.375 - 0.1875) / 2], abs=1e-6)
    logratio.grad = None
    loss = alphappo.alphappo_loss(logratio, torch.tensor([1.0, -1.0]), 2.0, 0.25, 2, "authors")
    assert loss.item() == pytest.approx((0.75 * -1.5 + 0.25 * 0.25) / 2, abs=1e-6)
    loss.backward()  # d/dl of D_authors = -r^(1-alpha) / alpha
    assert logratio.grad.tolist() == pytest.approx([(-1.5 - 0.25 * 0.25) / 2, (0.375 - 0.25 * 1.0) / 2], abs=1e-6)


def test_gradient_at_r_equal_1():
    """At pi_theta = pi_old the centred D_alpha has zero slope, so only (1 - beta) times the policy gradient is left;
    the authors' has slope -1/alpha in r, which adds -beta/alpha times the gradient of sum log pi."""
    params, logprob, adv = policy_batch()
    logp = logprob()
    pg = torch.autograd.grad(-(logprob() * adv).sum() / 8, params)
    dlogp = torch.autograd.grad(logprob().sum() / 8, params)
    grads = torch.autograd.grad(alphappo.alphappo_loss(logp - logp.detach(), adv, 2.5, 0.45, 8, "centred"), params)
    for g, h in zip(grads, pg):
        torch.testing.assert_close(g, 0.55 * h)
    logp = logprob()
    grads = torch.autograd.grad(alphappo.alphappo_loss(logp - logp.detach(), adv, 2.5, 0.45, 8, "authors"), params)
    for g, h, d in zip(grads, pg, dlogp):
        torch.testing.assert_close(g, 0.55 * h - 0.45 / 2.5 * d)


def gaussian_expectation(alpha, mu_old, std_old, mu_new, std_new, formula=None):
    """E_{a ~ pi_old}[D_alpha(pi_new(a) / pi_old(a))] for 1-D Gaussians by quadrature on a fine grid (float64)."""
    x = np.linspace(-12, 12, 200_001)
    p_old = np.exp(-0.5 * ((x - mu_old) / std_old) ** 2) / (std_old * np.sqrt(2 * np.pi))
    p_new = np.exp(-0.5 * ((x - mu_new) / std_new) ** 2) / (std_new * np.sqrt(2 * np.pi))
    d = direct_np(p_new / p_old, alpha) if formula is None else np.vectorize(formula)(p_new / p_old, alpha)
    return float(np.trapezoid(p_old * d, x))


def direct_np(r, alpha):
    if alpha == 1:
        return r - 1 - np.log(r)
    if alpha == 0:
        return r * np.log(r) - r + 1
    return (r ** (1 - alpha) - 1) / (alpha * (alpha - 1)) + (r - 1) / alpha


@pytest.mark.parametrize("alpha", [-2.0, -0.5, 0.0, 0.5, 1.0, 2.5])
def test_nonnegative_in_expectation_under_the_old_policy(alpha):
    """Actions sampled from pi_old = N(0, 1); pi_theta = N(0.3, 0.95^2) (std in (0.87, 1.09) keeps the variance of
    r^(1-alpha) finite for alpha in [-2, 2.5]). The sample mean of D_alpha matches the quadrature value, which is
    > 0 (and equals the closed-form KLs at alpha = 1 and 0)."""
    g = torch.Generator().manual_seed(0)
    a = torch.randn(200_000, generator=g, dtype=torch.float64)
    new = torch.distributions.Normal(0.3, 0.95)
    logratio = new.log_prob(a) - torch.distributions.Normal(0.0, 1.0).log_prob(a)
    mc = alphappo.alphappo_loss(logratio, torch.zeros_like(a), alpha, 1.0, len(a), "centred").item()
    exact = gaussian_expectation(alpha, 0.0, 1.0, 0.3, 0.95)
    assert exact > 0.02
    se = direct_np(logratio.exp().numpy(), alpha).std() / math.sqrt(len(a))
    assert mc == pytest.approx(exact, abs=4 * se + 1e-4), (mc, exact, se)
    kl_old_new = math.log(0.95) + (1 + 0.3**2) / (2 * 0.95**2) - 0.5  # KL(N(0, 1) || N(0.3, 0.95^2))
    kl_new_old = -math.log(0.95) + (0.95**2 + 0.3**2) / 2 - 0.5
    if alpha == 1:
        assert exact == pytest.approx(kl_old_new, rel=1e-6)
    if alpha == 0:
        assert exact == pytest.approx(kl_new_old, rel=1e-6)


def test_huge_log_ratios_stay_finite():
    """Summed over 38 action dims (dog-walk) a log-ratio can be huge: the loss and its gradient stay finite."""
    for alpha in (-2.0, 0.0, 1.0, 2.5):
        logratio = torch.tensor([-300.0, -40.0, 0.0, 40.0, 80.0], requires_grad=True)
        for divergence in ("authors", "centred"):
            logratio.grad = None
            loss = alphappo.alphappo_loss(
                logratio, torch.tensor([0.1, -0.2, 0.3, 0.0, 0.0]), alpha, 0.45, 1, divergence
            )
            loss.backward()
            assert torch.isfinite(loss) and torch.isfinite(logratio.grad).all(), (alpha, divergence)
