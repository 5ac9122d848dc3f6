"""The README's taste command learns as the README says: the command line is read from the README (the fenced block
after its `<!-- taste -->` marker), run exactly as written with only `--output-dir` added, and the score it reaches is
checked, so that the README's Quickstart cannot drift from what the code does.

The command is ppo_trajkl.py at every default (cheetah-run, N = 16, per-env normaliser), 8 iterations. Measured on a
2-core machine loaded by a training grid and other work: iteration 1's return (a random policy) 4.6, 4.7, 4.9 for
seeds 1-3, the final score (the mean return of iterations 7-8) 70.5, 67.8, 77.4; K at its cap of 100 in 2, 3 and 2
of the 8 iterations; 76-96 s of CPU time (`time`), 5-7.5 minutes of wall time. With the sign of the advantages
flipped (a plausible bug), seed 1's return fell from 4.6 to 0.3 (final score 0.30) and the floor failed. The floor
(final score > 30 and > 5x iteration 1) holds with a margin of 2x; a random policy stays near 5.
"""

import re
import shlex
import subprocess
import sys

import pytest
from conftest import ROOT, read_json, read_metrics

MARKER = "<!-- taste -->"


def taste_command(readme):
    """argv of the first line of the fenced block after MARKER (a trailing # comment dropped)."""
    after = readme.split(MARKER, 1)[1]
    block = re.search(r"```[a-z]*\n(.*?)```", after, re.S)
    assert block, f"no fenced block after {MARKER}"
    return shlex.split(block.group(1).splitlines()[0], comments=True)


def sample_output(readme):
    """The README's sample of the taste run's progress (the ```text block after the taste command)."""
    return re.search(r"```text\n(.*?)```", readme.split(MARKER, 1)[1], re.S).group(1)


def test_taste_command_is_read_from_the_readme():
    argv = taste_command((ROOT / "README.md").read_text())
    assert argv[0] == "python" and argv[1].endswith(".py") and (ROOT / argv[1]).is_file(), argv
    # the sample shown beside the command is of that command: its header names the same budget
    header = sample_output((ROOT / "README.md").read_text()).splitlines()[0]
    iterations = argv[argv.index("--num-iterations") + 1] if "--num-iterations" in argv else "400"
    assert header.startswith("run folder ") and header.endswith(f", {iterations} iterations"), header


def test_taste_command_parser_reads_the_block_after_the_marker():
    text = "```bash\npython wrong.py\n```\n" + MARKER + "\n```bash\npython a.py --x 1   # a comment\npython b.py\n```\n"
    assert taste_command(text) == ["python", "a.py", "--x", "1"]


@pytest.mark.slow
def test_readme_taste_command_learns(tmp_path):
    argv = taste_command((ROOT / "README.md").read_text())
    proc = subprocess.run(
        [sys.executable, *argv[1:], "--output-dir", str(tmp_path)],
        cwd=ROOT, capture_output=True, text=True, timeout=3600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (run_dir,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    result = read_json(run_dir / "result.json")
    returns = [float(r["return_mean"]) for r in read_metrics(run_dir)]
    assert result["completed"] is True
    # the score the progress output prints is result.json's
    assert re.search(r"done: final score (\S+) ", proc.stdout).group(1) == f"{result['final_score']:.2f}"
    first, final = returns[0], result["final_score"]
    assert first < 10, returns  # a random policy
    assert final > 30 and final > 5 * first, returns


def table_rows(text, header):
    """The rows (lists of cells) of the markdown table whose header line matches the regex `header`."""
    m = re.search(rf"^({header}.*)\n\|[-| ]+\|\n((?:\|.*\n)*)", text, re.M)
    assert m, f"no table with header {header!r}"
    return [[c.strip() for c in line.strip().strip("|").split("|")] for line in m.group(2).splitlines()]


def test_readme_headline_table_is_copied_from_paper_md():
    """The README's Table 2 headline (copied by hand) says what results/table2/analysis/paper.md says: per algorithm
    the same runs, training score, mean action and paper cell, `*` exactly where the cell is more than 2 of the
    paper's std away, and no completed cell of that task left out."""
    readme = (ROOT / "README.md").read_text()
    paper_md = (ROOT / "results" / "table2" / "analysis" / "paper.md").read_text()
    task = re.search(r"^\| (\S+) \| training score \| mean action \|", readme, re.M).group(1)
    cells = {row[1]: row for row in table_rows(paper_md, r"\| Environment \| group \| ours \|") if row[0] == task}
    rows = table_rows(readme, rf"\| {re.escape(task)} \| training score \| mean action \|")
    assert [row[0].split()[0] for row in rows] == list(cells), "the README's rows are not paper.md's groups"
    for name, training, mean_action, paper in rows:
        _, _, ours, ours_mean_action, runs, paper_cell, diff, *_ = cells[name.split()[0]]
        assert re.search(rf"\b{runs} seeds?\b", name), (name, runs)
        assert (training.rstrip("*"), mean_action.rstrip("*"), paper) == (ours.split()[0], ours_mean_action, paper_cell)
        mean, std = map(float, paper_cell.split(" ± "))
        assert training.endswith("*") == (abs(float(diff)) > 2), (name, training, diff)
        assert mean_action.endswith("*") == (abs(float(ours_mean_action) - mean) > 2 * std), (name, mean_action)
