"""rpo.py: the reflective loss against a hand computation, and its pairs: never across an episode end or padding."""

import sys

import pytest
import torch
from conftest import ROOT
from surrogate_helpers import padded_episodes, policy_batch

sys.path.insert(0, str(ROOT))
import common  # noqa: E402
import rpo  # noqa: E402

# Two episodes in the flat batch: samples 0-2 are episode 0, samples 3-4 episode 1 (the end is between 2 and 3).
TRAJ = torch.tensor([0, 0, 0, 1, 1])
RATIO = [1.3, 0.9, 1.05, 0.7, 1.15]
ADV = [1.0, -1.0, 2.0, 0.5, -0.5]


def test_loss_and_gradient_by_hand():
    """eps 0.2, eps1 0.1, beta 0.15.
    L0 = min(r A, clip(r, 0.8, 1.2) A): 1.2 (clipped), -0.9, 2.1, 0.35, -0.575; mean 0.435.
    L1 on the pairs (0,1), (1,2), (3,4): min(1.17 * -1, 1.08 * -1) = -1.17; 0.945 * 2 = 1.89 (both branches);
    min(0.805 * -0.5, 0.8 * 1.1 * -0.5) = -0.44 (clipped); mean 0.28 / 3. The pair (2, 3) crosses the end.
    """
    ratio = torch.tensor(RATIO, dtype=torch.float64, requires_grad=True)
    loss = rpo.rpo_loss(ratio, torch.tensor(ADV, dtype=torch.float64), TRAJ, 2, 0.2, 0.1, 0.15, "sample")
    assert loss.item() == pytest.approx(-(0.435 + 0.15 * 0.28 / 3), abs=1e-12)  # -0.449
    loss.backward()
    # d/dr of -(mean L0 + beta/3 sum L1): r0: pair (0,1) gives r1 A1 = -0.9; r1: A1 / 5 and pairs r0 A1 + r2 A2;
    # r2: A2 / 5 and r1 A2; r3 and r4: A / 5 only (their pair is clipped); nothing flows across the end.
    expected = [-0.05 * -0.9, -(-0.2 + 0.05 * (-1.3 + 2.1)), -(0.4 + 0.05 * 1.8), -0.1, 0.1]
    assert ratio.grad.tolist() == pytest.approx(expected, abs=1e-12)


def test_no_pair_crosses_an_episode_end():
    """Changing only the samples on either side of the end changes nothing that couples them: the loss is the
    sum of the two episodes' losses, each computed alone (weighted by their share of samples and pairs)."""
    ratio, adv = torch.tensor(RATIO), torch.tensor(ADV)
    whole = rpo.rpo_loss(ratio, adv, TRAJ, 2, 0.2, 0.1, 0.15, "sample")
    first = rpo.rpo_loss(ratio[:3], adv[:3], TRAJ[:3], 1, 0.2, 0.1, 0.0, "sample") * 3 / 5
    second = rpo.rpo_loss(ratio[3:], adv[3:], TRAJ[3:], 2, 0.2, 0.1, 0.0, "sample") * 2 / 5
    pairs = [(0, 1), (1, 2), (3, 4)]
    l1 = [min(RATIO[i] * RATIO[j] * ADV[j], clip(RATIO[i], 0.2) * clip(RATIO[j], 0.1) * ADV[j]) for i, j in pairs]
    assert whole.item() == pytest.approx((first + second).item() - 0.15 * sum(l1) / 3, abs=1e-6)
    # the same batch read as ONE episode has the crossing pair (2, 3): a different loss
    assert rpo.rpo_loss(
        ratio, adv, torch.zeros(5, dtype=torch.long), 1, 0.2, 0.1, 0.15, "sample"
    ).item() != pytest.approx(whole.item(), abs=1e-4)


def clip(r, eps):
    return min(max(r, 1 - eps), 1 + eps)


def test_pairs_from_a_padded_rollout():
    """Episodes of unequal length (env 0 ends after 3 of T = 5 steps, env 2 after 1): common.flatten drops the
    padding, and the loss equals a loop over each env's valid steps of the padded (T, N) layout."""
    g = torch.Generator().manual_seed(3)
    t_max, n = 5, 3
    lengths = torch.tensor([3, 5, 1])
    mask = (torch.arange(t_max)[:, None] < lengths[None]).float()  # (T, N)
    logratio = 0.3 * torch.randn(t_max, n, generator=g)
    adv = torch.randn(t_max, n, generator=g)
    logratio[mask == 0], adv[mask == 0] = 5.0, 100.0  # padding values that would dominate any pair using them
    episodes = padded_episodes(mask)
    b = common.flatten(episodes, advantages=adv, logratio=logratio)
    eps, eps1, beta = 0.2, 0.1, 0.5
    loss = rpo.rpo_loss(b["logratio"].exp(), b["advantages"], b["traj"], n, eps, eps1, beta, "sample").item()

    l0, l1 = [], []
    for j in range(n):
        r, a = logratio[: lengths[j], j].exp().tolist(), adv[: lengths[j], j].tolist()
        l0 += [min(r[t] * a[t], clip(r[t], eps) * a[t]) for t in range(len(r))]
        for t in range(len(r) - 1):
            l1.append(min(r[t] * r[t + 1] * a[t + 1], clip(r[t], eps) * clip(r[t + 1], eps1) * a[t + 1]))
    assert len(l0) == 9 and len(l1) == 6  # 9 valid samples, (3-1) + (5-1) + (1-1) pairs
    assert loss == pytest.approx(-(sum(l0) / len(l0) + beta * sum(l1) / len(l1)), rel=1e-5)

    # the authors' scale: each trajectory's mean L0 plus beta times the mean L1 over its pairs, summed over the
    # trajectories; the 1-step trajectory has no pair and contributes its L0 alone
    loss = rpo.rpo_loss(b["logratio"].exp(), b["advantages"], b["traj"], n, eps, eps1, beta, "trajectory").item()
    expected, k0, k1 = 0.0, 0, 0
    for j in range(n):
        t = int(lengths[j])
        expected += sum(l0[k0 : k0 + t]) / t + (beta * sum(l1[k1 : k1 + t - 1]) / (t - 1) if t > 1 else 0.0)
        k0, k1 = k0 + t, k1 + t - 1
    assert loss == pytest.approx(-expected, rel=1e-5)


def test_authors_scale_by_hand():
    """The example of test_loss_and_gradient_by_hand on the authors' scale: episode 0 has mean L0 (1.2 - 0.9 +
    2.1) / 3 = 0.8 and mean L1 (-1.17 + 1.89) / 2 = 0.36; episode 1 has mean L0 (0.35 - 0.575) / 2 = -0.1125 and
    L1 -0.44: loss = -(0.8 + 0.15 * 0.36 - 0.1125 + 0.15 * -0.44) = -0.6755."""
    ratio, adv = torch.tensor(RATIO, dtype=torch.float64), torch.tensor(ADV, dtype=torch.float64)
    assert rpo.rpo_loss(ratio, adv, TRAJ, 2, 0.2, 0.1, 0.15, "trajectory").item() == pytest.approx(-0.6755, abs=1e-12)


def test_beta_0_is_ppo_clip_and_gradients_flow_through_both_ratios():
    params, logprob, adv = policy_batch(m=6)
    traj = torch.tensor([0, 0, 0, 1, 1, 1])
    logp_old = logprob().detach() - 0.02 * torch.arange(6.0)  # r = exp(0.02 t) <= 1.11: inside both clip ranges
    ratio = (logprob() - logp_old).exp()
    clipped = torch.clamp(ratio, 0.8, 1.2)
    ppo = -torch.min(ratio * adv, clipped * adv).mean()
    assert rpo.rpo_loss(ratio, adv, traj, 2, 0.2, 0.1, 0.0, "sample").item() == pytest.approx(ppo.item(), abs=1e-7)
    # with beta > 0 and all ratios inside the clip ranges, L1 is the product term: its gradient involves both ratios
    r = ratio.detach().clone().requires_grad_()
    (
        -(
            rpo.rpo_loss(r, adv, traj, 2, 0.2, 0.5, 1.0, "sample")
            - rpo.rpo_loss(r, adv, traj, 2, 0.2, 0.5, 0.0, "sample")
        )
    ).backward()
    pairs = [(0, 1), (1, 2), (3, 4), (4, 5)]
    expected = torch.zeros(6)
    for i, j in pairs:
        expected[i] += r[j].item() * adv[j].item() / len(pairs)
        expected[j] += r[i].item() * adv[j].item() / len(pairs)
    torch.testing.assert_close(r.grad, expected)
