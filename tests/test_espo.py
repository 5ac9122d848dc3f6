"""espo.py: the unclipped surrogate and its stopping statistic by hand, the gradient at r = 1, and the stopping
rule of a real (in-process) run: each iteration stops after (the authors' code) or before the first step whose
deviation exceeds delta."""

import sys

import pytest
import torch
from conftest import ROOT, read_metrics
from surrogate_helpers import policy_batch

sys.path.insert(0, str(ROOT))
import espo  # noqa: E402


def test_loss_and_deviation_by_hand():
    ratio = torch.tensor([0.5, 1.2, 1.0, 2.0], requires_grad=True)
    loss, deviation = espo.espo_loss(ratio, torch.tensor([1.0, -2.0, 0.5, 3.0]), 4)
    assert loss.item() == pytest.approx(-(0.5 - 2.4 + 0.5 + 6.0) / 4, abs=1e-6)  # -sum r A / 4 = -1.15
    assert espo.espo_loss(ratio, torch.tensor([1.0, -2.0, 0.5, 3.0]), 2)[0].item() == pytest.approx(-2.3, abs=1e-6)
    assert deviation == pytest.approx((0.5 + 0.2 + 0.0 + 1.0) / 4, abs=1e-6)  # mean |r - 1| = 0.425
    loss.backward()
    assert ratio.grad.tolist() == pytest.approx([-0.25, 0.5, -0.125, -0.75], abs=1e-7)  # -A / M


def test_gradient_at_r_equal_1_is_the_policy_gradient():
    params, logprob, adv = policy_batch()
    logp = logprob()
    loss, deviation = espo.espo_loss((logp - logp.detach()).exp(), adv, 16)
    assert deviation == 0.0
    pg = torch.autograd.grad(-(logprob() * adv).sum() / 16, params)
    for g, h in zip(torch.autograd.grad(loss, params), pg):
        torch.testing.assert_close(g, h)


@pytest.mark.parametrize("stop_check", ["after-step", "before-step"])
def test_stops_at_the_first_step_beyond_delta(tmp_path, monkeypatch, stop_check):
    """Record the deviation espo_loss reports at every pass of the epoch loop of a real run, then replay the
    rule per iteration against the policy_steps the run logged. after-step (the authors' code): the step from the
    first parameters beyond delta is taken, then the epochs stop; before-step: they stop without it."""
    seen = []

    def recording_loss(ratio, advantages, loss_denom):
        loss, deviation = real_loss(ratio, advantages, loss_denom)
        seen.append(deviation)
        return loss, deviation

    real_loss = espo.espo_loss
    monkeypatch.setattr(espo, "espo_loss", recording_loss)
    args = espo.Args(
        env_id="InvertedPendulum-v5", num_envs=2, num_iterations=4, learning_rate=3e-3, lr_warmup_iterations=0,
        delta=0.03, output_dir=str(tmp_path), run_name="espo_stop", quiet=True, stop_check=stop_check,
    )  # fmt: skip
    espo.main(args)
    rows = read_metrics(tmp_path / "espo_stop")
    k_max, stopped_early, i = args.update_epochs, 0, 0
    for row in rows:
        steps = int(row["policy_steps"])
        assert steps >= 1  # the first pass is at r = 1, deviation 0
        if stop_check == "before-step":
            assert all(d <= args.delta for d in seen[i : i + steps]), "a step was taken beyond delta"
            if steps < k_max:
                assert seen[i + steps] > args.delta, "stopped although the deviation was within delta"
                stopped_early += 1
            i += steps + (steps < k_max)
        else:
            assert all(d <= args.delta for d in seen[i : i + steps - 1]), "went on after a step from beyond delta"
            if steps < k_max or seen[i + steps - 1] > args.delta:
                assert seen[i + steps - 1] > args.delta, "stopped although the deviation was within delta"
                stopped_early += 1
            i += steps
    assert i == len(seen)  # every pass accounted for
    assert stopped_early >= 1 and any(int(r["policy_steps"]) > 1 for r in rows), [r["policy_steps"] for r in rows]
