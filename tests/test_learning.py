"""Learning check: ppo_trajkl.py improves clearly on an easy task within a small budget (conftest.LEARNING_ARGS).

Measured at the current defaults (this check's arguments, seeds 1-2): return_mean at iteration 1 was 7.5 and 10.2,
the mean over iterations 18-20 473 and 247 (over 23-25 of a longer run: 969 and 830, but those last iterations'
1000-step episodes tripled the check's time). With the sign of the advantages flipped, seed 1 fell to 2. The floor
(> 50 and > 5x the first iteration) holds with a margin of 5x; a random policy stays near 10.
"""

import pytest
from conftest import LEARNING_ARGS, read_metrics, run_script


@pytest.mark.parametrize("seed", [1, 2])
def test_ppo_trajkl_learns_inverted_pendulum(seed, runs_dir):
    run_script(
        "ppo_trajkl.py", *LEARNING_ARGS, "--num-iterations", "20", "--seed", seed, "--quiet", "--output-dir", runs_dir,
        "--run-name", "r",
    )  # fmt: skip
    returns = [float(r["return_mean"]) for r in read_metrics(runs_dir / "r")]
    first, last = returns[0], sum(returns[-3:]) / 3
    assert first < 15, returns
    assert last > 50 and last > 5 * first, returns
