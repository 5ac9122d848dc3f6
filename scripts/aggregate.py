"""Turn a folder of runs into the paper's tables and figures, offline (no Weights & Biases).

    python scripts/aggregate.py runs/table2                                   # Table 2, Figure 4, curves
    python scripts/aggregate.py runs/table1 --group-by learning_rate          # Table 1 (returns and mean K)
    python scripts/aggregate.py runs/table3 --group-by value_epochs           # Table 3 (fixed vs adaptive)
    python scripts/aggregate.py runs/figure1 --group-by update_epochs,target_kl --plot-against update_epochs

Reads every run folder below RUNS_DIR, at any depth (a folder holding config.json or result.json, with its
metrics.csv). Runs are grouped by algorithm, and with --group-by also by the values of those arguments in
config.json (`ppo_trajkl learning_rate=1e-05`): one column of the tables, one line of the plots per group. Only
completed runs count: a run whose result.json is missing or says completed: false is listed (in excluded.md,
runs.csv and on stderr) and left out, never averaged in.

Writes to --out (default RUNS_DIR/analysis):
  table.md, table.csv       Table 2: tasks x groups, mean +- std (ddof 0) over seeds of final_score, the best mean
                            per row in bold, the seed count where it differs from the usual one
  aggregate.md, .csv        Figure 4: interquartile mean (IQM) and mean of the normalised score (DMC: score / 1000)
                            over the DMC tasks every group has run, 95% stratified bootstrap CIs (rliable); Tables 1
                            and 3: return (mean over tasks of the per-task mean +- std), the mean policy steps K
  paper.md                  ours beside the paper's Table 2, for each (task, algorithm) that the runs cover
  runs.csv, excluded.md     every run folder found (group, env, seed, status, final score, mean K, the mean-action
                            evaluation, wall time); those left out
  learning_curves.png       per task: mean return_mean over seeds against env steps, 95% bootstrap band
  aggregate.png             Figure-4-style interval plot of IQM and mean per group
  policy_steps.png          per task: K per iteration (mean over seeds, 95% band) of the groups whose K varies
  score_vs_KEY.png          with --plot-against KEY: the mean normalised score (95% CI) against the value of KEY,
                            one line per remaining group (Figure 1)

The CIs resample seeds within each task (rliable's stratified bootstrap), in numpy where the seed counts differ (a
failed run: rliable needs equal counts), so no completed run is dropped. rliable draws from numpy's global generator
whatever random_state it is given, so --bootstrap-seed seeds that generator. Scores of non-DMC tasks (Gymnasium ids
ending in -vN) have no normaliser: in the tables, not in the IQM.
"""

import argparse
import importlib
import importlib.util
import math
import os
import re
import sys
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

try:
    import pandas as pd
except ImportError:  # parse_args names it with the other missing packages, before anything is written
    pd = None

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import sweep_state  # noqa: E402  (env names and the paper's tasks: one spelling for every tool in scripts/)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The paper's 13 tasks (common.PAPER_TASKS, read from its source so that this tool runs without torch)
PAPER_TASKS = tuple(sweep_state.paper_tasks())
# Column order of the tables: the paper's method first, then the baselines in the paper's Table 2 order
ALGO_ORDER = ("ppo_trajkl", "ppo_baseline", "alphappo", "espo", "rpo", "spo", "spu", "trpo", "tr_ppo_rb")
# The paper's Table 2 (mean, std over 10 seeds; PPO is ppo_trajkl) by (task, algo), each number as float() parses it
PAPER_TABLE2 = pd and pd.read_csv(os.path.join(ROOT, "results", "paper_table2.csv"), index_col=["task", "algo"],
                                  dtype={"mean": float, "std": float}, float_precision="round_trip")  # fmt: skip
DMC_MAX_RETURN = 1000.0  # DMC rewards are in [0, 1] per step over 1000 steps


def _common_module(name):
    """common/NAME.py loaded from its file: flags.py and files.py need no torch, the common package does."""
    spec = importlib.util.spec_from_file_location(f"common_{name}", os.path.join(ROOT, "common", f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# Arguments ignored when telling why two runs of one key are duplicates: the run flags outside an experiment's
# identity (declared in common/flags.py), and env_id, the key (spelt either way)
RUN_LOCAL_ARGS = _common_module("flags").NOT_IDENTITY | {"env_id"}
atomic_write = _common_module("files").atomic_write  # every output: whole or not at all


def save_figure(fig, path, **kwargs):
    """fig.savefig(path) written atomically (a PNG), then closed."""
    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", **kwargs)
    _plt().close(fig)


def write_text(path, text):
    with atomic_write(path) as f:
        f.write(text)


# ---- Reading run folders ---------------------------------------------------------------------------------------
@dataclass
class Run:
    path: str
    algo: str = "?"
    env: str = "?"
    seed: int = -1
    args: dict = field(default_factory=dict)
    result: dict = field(default_factory=dict)
    status: str = "completed"  # or why the run is left out
    group: str = ""
    metrics: dict | None = None  # column -> float array, read on demand

    @property
    def ok(self):
        return self.status == "completed"

    @property
    def final_score(self):
        return self.result.get("final_score")

    @property
    def eval_score(self):
        """Mean return of the saved policy's mean action (eval.json, else result.json's copy), or None."""
        summary, _ = sweep_state.read_json_object(os.path.join(self.path, "eval.json"))
        score = (summary or {}).get("return_mean", self.result.get("eval_return_mean"))
        return score if isinstance(score, (int, float)) and math.isfinite(score) else None


def is_dmc(env):
    """DMC tasks are spelled domain-task; Gymnasium ids end in -vN (Hopper-v5)."""
    return re.search(r"-v\d+$", env) is None


def normalise(env, score):
    """The paper's normalised score: DMC return / 1000; None where no normaliser is known."""
    return score / DMC_MAX_RETURN if is_dmc(env) else None


def find_run_folders(root, skip=()):
    """Every folder below root (root included) holding config.json or result.json; not below a run folder."""
    skip = {os.path.realpath(s) for s in skip}
    found = []
    for here, dirs, files in os.walk(root):
        if os.path.realpath(here) in skip:
            dirs[:] = []
        elif "config.json" in files or "result.json" in files:
            found.append(here)
            dirs[:] = []
        else:
            dirs.sort()
    return sorted(found)


def read_run(path):
    """A Run with its status: `completed`, or why it is left out (an unreadable file included: never a crash)."""
    run = Run(path=path)
    config, problem = sweep_state.read_json_object(os.path.join(path, "config.json"))
    if problem:
        run.status = problem
    elif config is not None:
        run.algo, run.args = config.get("algo", "?"), config.get("args", {})
        if not isinstance(run.args, dict):
            run.args, run.status = {}, "config.json's args is not a JSON object"
    result, problem = sweep_state.read_json_object(os.path.join(path, "result.json"))
    if result is not None:
        run.result = result
    elif run.ok:
        run.status = problem or "no result.json (still running, or killed before it could write one)"
    if config is None and run.ok:
        run.status = "no config.json"
    run.algo = run.result.get("algo", run.algo)
    run.env = sweep_state.env_name(str(run.result.get("env_id", run.args.get("env_id", "?"))))  # as run names spell it
    run.seed = run.result.get("seed", run.args.get("seed", -1))
    if run.ok:
        score = run.final_score
        if run.result.get("completed") is not True:
            run.status = f"not completed: {run.result.get('error') or 'completed is not true'}"
        elif not isinstance(score, (int, float)) or not math.isfinite(score):
            run.status = f"no finite final_score ({score!r})"
    return run


def read_metrics(path, columns=("iteration", "global_step", "return_mean", "policy_steps")):
    """metrics.csv as {column: float array} for the columns present ({} without a row); None if there is no
    metrics.csv. A cell that is not a number is NaN; a malformed line (a write cut short) is skipped."""
    try:
        frame = pd.read_csv(os.path.join(path, "metrics.csv"), usecols=lambda c: c in columns, dtype=str,
                            keep_default_na=False, on_bad_lines="skip")  # fmt: skip
    except FileNotFoundError:
        return None
    except pd.errors.EmptyDataError:  # not even a header
        return {}
    return {col: frame[col].map(_float).to_numpy(dtype=float) for col in columns if col in frame} if len(frame) else {}


def _float(text):  # float() as Python parses it (pd.to_numeric differs in the last bit)
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def format_value(value):
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return ",".join(map(format_value, value))
    return str(value)


def group_label(run, group_by):
    """`algo key=value ...` for the keys of group_by that the run's arguments have."""
    return " ".join([run.algo] + [f"{k}={format_value(run.args[k])}" for k in group_by if k in run.args])


def _value_key(value):
    """Sort None first, numbers by value, the rest as text."""
    if value is None:
        return (0, 0.0, "")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (1, float(value), "")
    return (2, 0.0, str(value))


def load_runs(root, group_by=(), skip=()):
    """(completed runs, left-out runs, group labels in table order). A second run of the same group, env
    and seed (e.g. the same sweep copied twice) is left out as a duplicate."""
    runs = [read_run(p) for p in find_run_folders(root, skip=skip)]
    seen, order = {}, {}
    for run in runs:
        run.group = group_label(run, group_by)
        if not run.ok:
            continue
        first = seen.setdefault((run.group, run.env, run.seed), run)
        if first is run:
            rank = (*ALGO_ORDER, run.algo).index(run.algo)  # the others after the paper's, by name
            order.setdefault(run.group, (rank, run.algo, *[_value_key(run.args.get(k)) for k in group_by]))
            continue
        run.status = f"duplicate of {os.path.relpath(first.path, root)} (same group, env and seed)"
        differ = sorted(k for k in set(run.args) | set(first.args)
                        if k not in RUN_LOCAL_ARGS and run.args.get(k) != first.args.get(k))  # fmt: skip
        if differ:
            run.status += f"; their args differ in {', '.join(differ)}: split them with --group-by"
    groups = sorted(order, key=lambda g: (order[g], g))
    return [r for r in runs if r.ok], [r for r in runs if not r.ok], groups


# ---- Statistics ------------------------------------------------------------------------------------------------
def iqm(scores):
    """Interquartile mean of all scores pooled (rliable.metrics.aggregate_iqm: 25% trimmed mean)."""
    from scipy.stats import trim_mean

    return float(trim_mean(np.asarray(scores, dtype=float), proportiontocut=0.25, axis=None))


def bootstrap_ci(per_task, reps=5000, seed=0, size=0.95):
    """{"iqm": (point, lo, hi), "mean": (...)}: 95% percentile stratified-bootstrap CIs over all scores of per_task
    (one array of normalised scores per task): rliable's with equal seed counts, else the same resampling in numpy."""
    per_task = [np.asarray(t, dtype=float) for t in per_task]
    if len({len(t) for t in per_task}) == 1:
        from rliable import library as rly
        from rliable.metrics import aggregate_iqm, aggregate_mean

        np.random.seed(seed)  # rliable's StratifiedBootstrap samples from numpy's global generator
        point, ci = rly.get_interval_estimates({"x": np.stack(per_task, axis=1)},  # (seeds, tasks)
                                               lambda x: np.array([aggregate_iqm(x), aggregate_mean(x)]),
                                               reps=reps, confidence_interval_size=size)  # fmt: skip
        point, ci = point["x"], ci["x"]
    else:
        point, ci = ragged_stratified_bootstrap(per_task, reps=reps, seed=seed, size=size)
    return {stat: (float(point[i]), float(ci[0, i]), float(ci[1, i])) for i, stat in enumerate(["iqm", "mean"])}


def ragged_stratified_bootstrap(per_task, reps=5000, seed=0, size=0.95):
    """Stratified percentile bootstrap of (IQM, mean) when tasks have different seed counts: each replicate
    draws len(task) scores with replacement within every task and pools them. Returns (point (2,), ci (2, 2))
    laid out as rliable's: ci[0] lower bounds, ci[1] upper bounds."""
    from scipy.stats import trim_mean

    rng = np.random.default_rng(seed)
    pooled = np.concatenate(per_task)
    samples = np.concatenate([t[rng.integers(0, len(t), size=(reps, len(t)))] for t in per_task], axis=1)
    stats = np.stack([trim_mean(samples, 0.25, axis=1), samples.mean(axis=1)], axis=1)  # (reps, 2)
    alpha = 100 * (1 - size) / 2
    return np.array([iqm(pooled), pooled.mean()]), np.percentile(stats, [alpha, 100 - alpha], axis=0)


def mean_band(curves, reps=1000, seed=0):
    """curves (seeds, T) -> mean (T,), and the 2.5% and 97.5% percentiles of the bootstrap mean over seeds."""
    curves = np.asarray(curves, dtype=float)
    mean = curves.mean(axis=0)
    if len(curves) < 2:
        return mean, mean, mean
    idx = np.random.default_rng(seed).integers(0, len(curves), size=(reps, len(curves)))
    return mean, *np.percentile(curves[idx].mean(axis=1), [2.5, 97.5], axis=0)


def align(xs, ys, points=200):
    """Curves on a common x grid: as they are if every run logged the same steps, else interpolated on
    `points` steps over the range all runs cover. Returns (x (T,), ys (runs, T)) or None."""
    if all(len(x) == len(xs[0]) and np.array_equal(x, xs[0]) for x in xs):
        return xs[0], np.stack(ys)
    lo, hi = max(x[0] for x in xs), min(x[-1] for x in xs)
    if hi <= lo:
        return None
    grid = np.linspace(lo, hi, points)
    return grid, np.stack([np.interp(grid, x, y) for x, y in zip(xs, ys)])


# ---- Tables ----------------------------------------------------------------------------------------------------
def np_mean(values):
    """np.mean of a group's values: pandas' groupby mean (a compensated sum) and std differ from numpy's in the last
    bit, and table.csv and aggregate.csv print every bit."""
    return float(np.mean(np.asarray(values, dtype=float)))


def np_std(values):
    return float(np.std(np.asarray(values, dtype=float)))  # ddof 0, as the paper's np.std


def mean_policy_steps(run):
    """Mean K per iteration of one run (policy_steps column of metrics.csv), or None."""
    k = (run.metrics or {}).get("policy_steps")
    return float(np.nanmean(k)) if k is not None and np.isfinite(k).any() else None


def run_frame(runs, groups):
    """The completed runs, one row each in folder order. env and group are categoricals in table order (the
    paper's tasks, ALGO_ORDER), so that every groupby below returns its rows in the order the tables print them."""
    envs = sorted({r.env for r in runs}, key=lambda e: ((*PAPER_TASKS, e).index(e), e))  # the paper's, then by name
    return pd.DataFrame({
        "group": pd.Categorical([r.group for r in runs], categories=groups),
        "env": pd.Categorical([r.env for r in runs], categories=envs),
        "dmc": [is_dmc(r.env) for r in runs],
        "algo": [r.algo for r in runs],
        "seed": [r.seed for r in runs],
        "score": pd.Series([r.final_score for r in runs], dtype=float),
        "eval": pd.Series([r.eval_score for r in runs], dtype=float),  # NaN: no mean-action evaluation
        "k": pd.Series([mean_policy_steps(r) for r in runs], dtype=float),  # NaN: no policy_steps logged
        "wall_s": pd.Series([r.result.get("wall_time_s") or math.nan for r in runs], dtype=float),
    })  # fmt: skip


def score_table(frame):
    """mean, std (ddof 0) and n of final_score over seeds (in seed order) per (env, group), in table order."""
    cells = frame.sort_values("seed", kind="stable").groupby(["env", "group"], observed=True)["score"]
    return cells.agg(mean=np_mean, std=np_std, n="size")


def markdown_table(frame):
    """frame's columns as a markdown table, unpadded (DataFrame.to_markdown pads the cells, and needs tabulate)."""
    lines = ["| " + " | ".join(map(str, frame.columns)) + " |", "|---" * frame.shape[1] + "|"]
    return lines + ["| " + " | ".join(map(str, row)) + " |" for row in frame.itertuples(index=False)]


def wide(cells, rows, cols):
    """A (env, group) Series as the table's grid: rows x cols, `—` where a cell is missing, env the first column."""
    grid = cells.unstack("group").reindex(index=rows, columns=cols).fillna("—")
    return grid.rename_axis(index="Environment", columns=None).reset_index()


def table_markdown(table, envs, groups, decimals=0):
    counts = table["n"].value_counts()  # the usual seed count: the most frequent (the larger on a tie)
    n_usual = int(counts[counts == counts.max()].index.max()) if len(counts) else 0
    means = table["mean"].groupby(level="env", observed=True)
    best = means.transform("max").where(means.transform("size") > 1)  # nothing to compare in a row of one cell
    f = f"{{:.{decimals}f}}".format
    text = table["mean"].map(f) + " ± " + table["std"].map(f)
    text = text.mask(table["mean"] == best, "**" + text + "**")
    text = text.mask(table["n"] != n_usual, text + " (n=" + table["n"].astype(str) + ")")
    lines = [f"Final score (mean return of the last 15% of iterations), mean ± std over {n_usual} "
             f"seed{'' if n_usual == 1 else 's'} unless shown (n=...); best mean per task in bold.", "",
             *markdown_table(wide(text, envs, groups))]  # fmt: skip
    return "\n".join(lines) + "\n"


def write_table_csv(path, table, envs, groups):
    """One row per env: `GROUP mean`, `GROUP std` (every bit, empty where no run) and `GROUP n` (0) per group."""
    grid = pd.concat([table[["mean", "std"]].unstack("group"), table[["n"]].unstack("group", fill_value=0)], axis=1)
    grid = grid.reindex(index=envs, columns=pd.MultiIndex.from_product([groups, ["mean", "std", "n"]]).swaplevel())
    grid.columns = [f"{g} {stat}" for stat, g in grid.columns]
    with atomic_write(path, newline="") as f:
        grid.rename_axis("env").to_csv(f, lineterminator="\r\n")  # CRLF, as the csv module writes


def paper_markdown(table, frame, envs, groups):
    """Table 2 as the paper prints it (tasks x algorithms), ours beside the paper's, then per cell; None without one."""
    from scipy.stats import spearmanr

    # our cells that the paper's Table 2 has (a group matched by its algorithm) in table order, beside paper_mean and
    # paper_std; eval is NaN unless every run of the cell has a mean-action evaluation
    per_cell = frame.groupby(["env", "group"], observed=True).agg(
        eval=("eval", lambda s: np_mean(s) if s.notna().all() else math.nan),
        k=("k", lambda s: f"{np_mean(s.dropna()):.1f} ± {np_std(s.dropna()):.1f}" if s.notna().any() else "—"),
        wall_min=("wall_s", lambda s: np_mean(s) / 60),
    )
    cells = table.join(per_cell).reset_index().astype({"env": str, "group": str})
    cells["algo"] = cells["group"].str.split(" ").str[0]
    paper = PAPER_TABLE2.add_prefix("paper_").rename_axis(["env", "algo"]).reset_index()
    cells = cells.merge(paper, on=["env", "algo"]).set_index(["env", "group"])  # inner: the paper's, in our order
    if cells.empty:
        return None
    cols = [g for g in groups if g in cells.index.get_level_values("group")]
    rows = [e for e in envs if e in cells.index.get_level_values("env")]
    lines = [
        "Ours beside the paper's Table 2 (mean ± std over 10 seeds): each cell `ours (paper)`, ours the mean over "
        "our completed runs; `*` marks a cell more than 2 of the paper's std from it. Training: the final score (mean "
        "return of the N training episodes, stochastic actions, over the last 15% of iterations). Mean action: the "
        "saved final policy's deterministic mean action, 16 episodes, observation statistics frozen (eval.json). "
        "rho: Spearman's rank correlation of the algorithms' order in that row with the paper's.",
        "",
    ]
    paper_text = cells["paper_mean"].map("{:.0f}".format) + " ± " + cells["paper_std"].map("{:.0f}".format)
    has_eval = cells["eval"].notna().any()
    for name, score in [("Training score", "mean")] + ([("Mean-action evaluation", "eval")] if has_eval else []):
        scored = cells[cells[score].notna()]
        far = (scored[score] - scored["paper_mean"]).abs() > 2 * scored["paper_std"]
        text = scored[score].map("{:.0f}".format) + far.map({True: "*", False: ""})
        grid = wide(text + " (" + paper_text[scored.index] + ")", rows, cols)
        rho = {e: float(spearmanr(c[score], c["paper_mean"]).statistic)
               for e, c in scored.groupby(level="env", sort=False) if len(c) >= 3}  # fmt: skip
        grid["rho"] = [_fmt(rho.get(e), "+.2f") for e in rows]
        ratios = (scored[score] / scored["paper_mean"]).to_numpy()
        lines += [f"**{name}**", "", *markdown_table(grid)]
        lines += ["", f"{name}: {(~far).sum()} of {len(far)} cells within 2 std of the paper's; ours / paper: "
                  f"median {np.median(ratios):.2f}, range {ratios.min():.2f}-{ratios.max():.2f}.", ""]  # fmt: skip
    per_cell = pd.DataFrame({
        "ours": cells["mean"].map("{:.0f}".format) + " ± " + cells["std"].map("{:.0f}".format),
        "mean action": cells["eval"].map(lambda x: "—" if math.isnan(x) else f"{x:.0f}"),
        "runs": cells["n"],
        "paper": paper_text,
        "diff": ((cells["mean"] - cells["paper_mean"]) / cells["paper_std"]).map("{:+.1f}".format),
        "mean K": cells["k"],
        "wall time": cells["wall_min"].map("{:.0f} min".format),
    }).rename_axis(["Environment", "group"]).reset_index()  # fmt: skip
    lines += [
        "Per cell: ours (mean ± std over runs), diff = (ours - paper) / paper std, mean K (policy steps per iteration, "
        "mean over iterations and runs, ± std over runs), wall time (mean per run).",
        "",
        *markdown_table(per_cell),
    ]
    return "\n".join(lines) + "\n"


# aggregate.csv: the bootstrap's columns (IQM and mean of the training score, IQM of the mean action), and all
CI_COLUMNS = ["iqm", "iqm_ci_low", "iqm_ci_high", "mean", "mean_ci_low", "mean_ci_high", "iqm_eval", "iqm_eval_ci_low",
              "iqm_eval_ci_high"]  # fmt: skip
AGGREGATE_COLUMNS = ["group", "algo", "runs", "tasks", "dmc_tasks", "seeds_per_task", *CI_COLUMNS,
                     "paper_iqm_of_means", "return_mean", "return_std", "mean_policy_steps"]  # fmt: skip


def aggregate_rows(frame, reps, seed):
    """One row per group (a dict of AGGREGATE_COLUMNS, envs and pooled_tasks)."""
    # only the DMC tasks that every group has run are pooled, so that no group's IQM is over fewer (or easier) tasks
    groups_per_task = frame[frame["dmc"]].groupby("env", observed=True)["group"].nunique()
    pooled_tasks = list(groups_per_task.index[groups_per_task == len(frame["group"].cat.categories)])
    by_group = frame.groupby("group", observed=True)
    tasks = frame.groupby(["group", "env"], observed=True)["score"].agg(mean=np_mean, std=np_std, n="size")
    by_task = tasks.groupby(level="group", observed=True)
    rows = pd.DataFrame({
        "algo": by_group["algo"].first(),
        "runs": by_group.size(),
        "tasks": by_task.size(),
        "dmc_tasks": len(pooled_tasks),  # pooled in the IQM
        "seeds_per_task": by_task["n"].agg(lambda n: f"{n.min()}" if n.min() == n.max() else f"{n.min()}-{n.max()}"),
        "return_mean": by_task["mean"].agg(np_mean),  # over tasks, of the per-task mean
        "return_std": by_task["std"].agg(np_mean),
        "mean_policy_steps": by_group["k"].agg(lambda k: np_mean(k.dropna()) if k.notna().any() else math.nan),
        "envs": by_task.apply(lambda t: list(t.index.get_level_values("env"))),
    })  # fmt: skip
    # the bootstraps: per group, one array of normalised scores per pooled task (its runs in folder order)
    stats = {}
    for g, mine in frame[frame["env"].isin(pooled_tasks)].groupby("group", observed=True):
        per_task = mine.groupby("env", observed=True)
        ci = bootstrap_ci([s.to_numpy() / DMC_MAX_RETURN for _, s in per_task["score"]], reps=reps, seed=seed)
        stats[g] = dict(zip(CI_COLUMNS, [*ci["iqm"], *ci["mean"]]))
        if mine["eval"].notna().all():
            ci = bootstrap_ci([s.to_numpy() / DMC_MAX_RETURN for _, s in per_task["eval"]], reps=reps, seed=seed)
            stats[g] |= dict(zip(CI_COLUMNS[6:], ci["iqm"]))
    rows = rows.join(pd.DataFrame.from_dict(stats, orient="index", columns=CI_COLUMNS))
    rows["paper_iqm_of_means"] = [paper_iqm(g.split(" ")[0], pooled_tasks) for g in rows.index]
    rows = rows.rename_axis("group").reset_index().astype(object)
    rows = rows.where(rows.notna(), None)  # None: no value, for _fmt and the csv
    return [{**r, "pooled_tasks": pooled_tasks} for r in rows.to_dict("records")]


def paper_iqm(algo, tasks):
    """The IQM of the paper's Table 2 means / 1000 over these tasks (a proxy for its Figure 4, which pools 10 seeds
    a task that the paper does not publish), or None where the paper lacks a task."""
    keys = [(t, algo) for t in tasks]
    if not tasks or not all(k in PAPER_TABLE2.index for k in keys):
        return None
    return iqm(PAPER_TABLE2.loc[keys, "mean"].to_numpy() / DMC_MAX_RETURN)


def _fmt(x, spec=".3f"):
    return "—" if x is None else format(x, spec)


def aggregate_markdown(rows, reps):
    def ci(r, stat):
        return f"{_fmt(r[stat])} [{_fmt(r[f'{stat}_ci_low'])}, {_fmt(r[f'{stat}_ci_high'])}]"

    table = pd.DataFrame({
        "Group": [r["group"] for r in rows],
        "Runs": [r["runs"] for r in rows],
        "Tasks": [r["tasks"] for r in rows],
        "Seeds/task": [r["seeds_per_task"] for r in rows],
        "IQM [95% CI]": [ci(r, "iqm") for r in rows],
        "Mean [95% CI]": [ci(r, "mean") for r in rows],
        "IQM, mean action [95% CI]": ["—" if r["iqm_eval"] is None else ci(r, "iqm_eval") for r in rows],
        "paper: IQM of its means": [_fmt(r["paper_iqm_of_means"]) for r in rows],
        "Return": [f"{r['return_mean']:.0f} ± {r['return_std']:.0f}" for r in rows],
        "Mean K": [_fmt(r["mean_policy_steps"], ".1f") for r in rows],
    })  # fmt: skip
    pooled = rows[0]["pooled_tasks"] if rows else []
    lines = [
        "Normalised score (DMC: final score / 1000) over the tasks below and their seeds; [95% stratified bootstrap "
        f"CI, {reps} replicates]. Return: mean over tasks of the per-task mean final score ± mean over tasks of the "
        "per-task std over seeds (Tables 1 and 3). K: mean policy steps per iteration.",
        "",
        *markdown_table(table),
        "",
        f"IQM and mean pool the {len(pooled)} DMC task(s) that every group has run: {' '.join(pooled) or '—'}. The "
        "paper's column is the IQM of its Table 2 means over the same tasks (its Figure 4 pools the 10 seeds of each "
        "task, which it does not publish).",
    ]
    outside = [(r["group"], [e for e in r["envs"] if is_dmc(e) and e not in pooled]) for r in rows]
    if any(envs for _, envs in outside):
        lines += ["Not pooled (not run by every group): " + "; ".join(f"{g}: {' '.join(e)}" for g, e in outside if e)]
    no_norm = sorted({e for r in rows for e in r["envs"] if not is_dmc(e)})
    if no_norm:
        lines += ["", f"Not in the IQM (no normaliser for non-DMC tasks): {' '.join(no_norm)}"]
    return "\n".join(lines) + "\n"


def write_csv(path, rows, columns):
    """rows (dicts) as csv.DictWriter writes them: CRLF line ends, None an empty field, NaN `nan`, every value as
    str() prints it (object columns: an int stays `500` beside a float)."""
    cells = [["" if r.get(k) is None else r[k] for k in columns] for r in rows]
    with atomic_write(path, newline="") as f:
        pd.DataFrame(cells, columns=columns, dtype=object).to_csv(f, index=False, lineterminator="\r\n", na_rep="nan")


def excluded_markdown(excluded, root):
    if not excluded:
        return "No run was left out.\n"
    lines = [f"{len(excluded)} run(s) left out of every table and plot:", ""]
    return "\n".join(lines + [f"- `{os.path.relpath(r.path, root)}`: {r.status}" for r in excluded]) + "\n"


def left_out_note(excluded):
    """`N run(s) left out (2 duplicate, 1 not completed): see excluded.md`: the reasons by kind."""
    # "duplicate", "not completed", "no result.json", in the order first seen
    kinds = Counter(re.split(r" of |:| \(", r.status, maxsplit=1)[0] for r in excluded)
    reasons = ", ".join(f"{n} {kind}" for kind, n in kinds.items())
    return f"\n{len(excluded)} run(s) left out ({reasons}): see excluded.md\n"


# ---- Plots -----------------------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def group_colors(groups):
    cmap = _plt().get_cmap("tab10" if len(groups) <= 10 else "tab20")
    return {g: cmap(i % cmap.N) for i, g in enumerate(groups)}


def plot_per_task(path, runs, groups, envs, column, ylabel, x_column, title, colors=None, paper=None):
    """One subplot per task: per group, the mean of `column` over seeds, a 95% band, the paper's score as a marker."""
    plt = _plt()
    colors = colors or group_colors(groups)
    ncols = min(4, len(envs))
    nrows = (len(envs) + ncols - 1) // ncols
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.2 * nrows), squeeze=False)
    drawn = []
    for ax, env in zip(axes.flat, envs):
        for g in groups:
            mine = [r for r in runs if r.group == g and r.env == env and r.metrics and column in r.metrics
                    and len(r.metrics.get(x_column, ())) > 0]  # fmt: skip
            aligned = align([r.metrics[x_column] for r in mine], [r.metrics[column] for r in mine]) if mine else None
            if aligned is None:
                continue
            x, ys = aligned
            mean, lo, hi = mean_band(ys)
            ax.plot(x, mean, color=colors[g], label=f"{g} (n={len(mine)})" if env == envs[0] else None, lw=1.5)
            ax.fill_between(x, lo, hi, color=colors[g], alpha=0.2, lw=0)
            if paper is not None and (env, g.split(" ")[0]) in paper.index:
                p_mean, p_std = paper.loc[(env, g.split(" ")[0])]
                ax.errorbar([x[-1] * 1.02], [p_mean], yerr=[p_std], color=colors[g], marker="D", ms=4, capsize=2, lw=1)
            if g not in drawn:
                drawn.append(g)
        ax.set_title(env, fontsize=10)
        ax.set_xlabel("env steps" if x_column == "global_step" else x_column, fontsize=8)
        ax.set_ylabel(ylabel, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(envs) :]:
        ax.axis("off")
    handles = [plt.Line2D([], [], color=colors[g], lw=2) for g in drawn]
    labels = list(drawn)
    if paper is not None and any((env, g.split(" ")[0]) in paper.index for env in envs for g in drawn):
        handles.append(plt.Line2D([], [], color="gray", marker="D", ls="none", ms=4))
        labels.append("paper, Table 2 (mean ± std)")
    fig.legend(handles, labels, loc="lower center", ncol=min(4, max(1, len(drawn))), fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0.04 + 0.025 * ((len(drawn) + 3) // 4), 1, 0.97))
    save_figure(fig, path, dpi=110, bbox_inches="tight")  # "tight": long group names widen a one-task legend


def split_by_k(runs, groups):
    """(groups whose policy steps K vary, [(group, K)] of those with one fixed K) among the groups that log K."""
    adaptive, fixed = [], []
    for g in groups:
        logged = [r.metrics["policy_steps"] for r in runs if r.group == g and "policy_steps" in (r.metrics or {})]
        ks = np.concatenate([[], *logged])
        ks = ks[np.isfinite(ks)]
        if len(ks):
            (adaptive if ks.min() != ks.max() else fixed).append((g, ks[0]))
    return adaptive, fixed


def plot_aggregate(path, rows):
    """Figure 4: per group, the IQM and the mean of the normalised score with their 95% CIs."""
    rows = [r for r in rows if r["iqm"] is not None]
    colors = group_colors([r["group"] for r in rows])
    fig, axes = _plt().subplots(1, 2, figsize=(9, 0.45 * len(rows) + 1.6), sharey=True, squeeze=False)
    for ax, stat, name in zip(axes[0], ("iqm", "mean"), ("IQM", "Mean")):
        for i, r in enumerate(rows):
            lo, hi = r[f"{stat}_ci_low"], r[f"{stat}_ci_high"]
            ax.barh(i, hi - lo, left=lo, height=0.6, color=colors[r["group"]], alpha=0.75)
            ax.plot([r[stat]] * 2, [i - 0.3, i + 0.3], color="black", lw=1.5)
        ax.set_title(name)
        ax.set_xlabel("normalised score")
        ax.grid(axis="x", alpha=0.3)
    axes[0, 0].set_yticks(range(len(rows)), [r["group"] for r in rows])
    axes[0, 0].invert_yaxis()
    pooled = rows[0]["pooled_tasks"]
    fig.suptitle(f"{len(pooled)} task(s): " + (" ".join(pooled) if len(pooled) <= 4 else "every group's"), fontsize=9)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def plot_against(path, rows, runs, key, group_by):
    """Figure 1: one line per group label without `key`; returns the number of lines drawn."""
    first = {}  # group -> its first run: the value of key, and the label of the series
    for r in runs:
        first.setdefault(r.group, r)
    others = [k for k in group_by if k != key]
    points = pd.DataFrame([(group_label(first[r["group"]], others), first[r["group"]].args.get(key), r["mean"],
                            r["mean_ci_low"], r["mean_ci_high"]) for r in rows if r["mean"] is not None],
                          columns=["series", "x", "y", "lo", "hi"])  # fmt: skip
    numeric = points["x"].map(lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)).astype(bool)
    points = points[numeric].astype({"x": float})
    series = points.groupby("series", sort=False)
    fig, ax = _plt().subplots(figsize=(6, 4))
    colors = group_colors(list(series.groups))
    for label, line in series:
        line = line.sort_values(["x", "y"])
        ax.plot(line["x"], line["y"], "o-", color=colors[label], label=label)
        ax.fill_between(line["x"], line["lo"], line["hi"], color=colors[label], alpha=0.2, lw=0)
    xs = points["x"]
    if len(xs) and xs.min() > 0 and xs.max() / xs.min() > 20:
        ax.set_xscale("log")
    ax.set(xlabel=key, ylabel="mean normalised score (95% CI)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    return series.ngroups


# ---- Main ------------------------------------------------------------------------------------------------------
def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 1)[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("runs_dir", help="folder of run folders (searched at any depth)")
    p.add_argument("--out", help="output folder (default: RUNS_DIR/analysis)")
    p.add_argument("--group-by", default="", help="comma-separated config.json args that split an algorithm "
                   "into groups, e.g. learning_rate or update_epochs,target_kl")  # fmt: skip
    p.add_argument("--plot-against", metavar="KEY", help="also plot the mean normalised score against this "
                   "numeric argument (put first in --group-by)")  # fmt: skip
    p.add_argument("--reps", type=int, default=5000, help="bootstrap replicates of the CIs (default 5000)")
    p.add_argument("--bootstrap-seed", type=int, default=0, help="seed of the bootstrap (default 0)")
    p.add_argument("--decimals", type=int, default=0, help="decimals of table.md (default 0, as the paper)")
    p.add_argument("--no-plots", action="store_true", help="tables only")
    args = p.parse_args(argv)
    args.group_by = [k for k in args.group_by.replace(" ", ",").split(",") if k]
    if args.plot_against and args.plot_against not in args.group_by:
        args.group_by.insert(0, args.plot_against)
    if args.reps < 1:
        p.error(f"--reps must be >= 1, got {args.reps}")
    if not os.path.isdir(args.runs_dir):
        p.error(f"RUNS_DIR {args.runs_dir!r} is not a folder")
    # before any file is written: a missing package would otherwise stop the run with the tables half rewritten
    missing = []
    for module in ["pandas", "scipy", "rliable"] + ([] if args.no_plots else ["matplotlib"]):
        try:
            importlib.import_module(module)
        except ImportError:
            missing.append(module)
    if missing:
        p.error(f"{', '.join(missing)} not installed (pip install -e \".[analysis]\" with {sys.executable}); "
                "nothing was written")  # fmt: skip
    return args


def main(argv=None):
    args = parse_args(argv)
    out = args.out or os.path.join(args.runs_dir, "analysis")
    runs, excluded, groups = load_runs(args.runs_dir, args.group_by, skip=[out])
    for r in excluded:
        print(f"left out: {os.path.relpath(r.path, args.runs_dir)}: {r.status}", file=sys.stderr)
    if not runs:
        print(f"error: no completed run below {args.runs_dir} ({len(excluded)} left out)", file=sys.stderr)
        return 1
    for r in runs:
        r.metrics = read_metrics(r.path)
    os.makedirs(out, exist_ok=True)

    frame = run_frame(runs, groups)
    envs = list(frame["env"].cat.categories)
    note = left_out_note(excluded) if excluded else ""
    table = score_table(frame)
    table_md = table_markdown(table, envs, groups, args.decimals) + note
    write_text(os.path.join(out, "table.md"), table_md)
    write_table_csv(os.path.join(out, "table.csv"), table, envs, groups)
    rows = aggregate_rows(frame, args.reps, args.bootstrap_seed)
    agg_md = aggregate_markdown(rows, args.reps)
    write_csv(os.path.join(out, "aggregate.csv"), rows, AGGREGATE_COLUMNS)
    paper_md = paper_markdown(table, frame, envs, groups)
    if paper_md:
        write_text(os.path.join(out, "paper.md"), paper_md)
    run_rows = [{"path": os.path.relpath(r.path, args.runs_dir), "group": r.group, "algo": r.algo, "env": r.env,
                 "seed": r.seed, "status": r.status, "final_score": r.final_score,
                 "mean_policy_steps": mean_policy_steps(r) if r.ok else None, "eval_score": r.eval_score,
                 "wall_time_s": r.result.get("wall_time_s")}
                for r in sorted(runs + excluded, key=lambda r: r.path)]  # fmt: skip
    write_csv(os.path.join(out, "runs.csv"), run_rows, list(run_rows[0]))
    write_text(os.path.join(out, "excluded.md"), excluded_markdown(excluded, args.runs_dir))

    written = ["table.md", "table.csv", "aggregate.md", "aggregate.csv", "runs.csv", "excluded.md"]
    written += ["paper.md"] if paper_md else []
    if not args.no_plots:
        plot_per_task(os.path.join(out, "learning_curves.png"), runs, groups, envs, "return_mean",
                      "return (mean of N episodes)", "global_step", "Learning curves (mean over seeds, 95% CI)",
                      paper=PAPER_TABLE2)  # fmt: skip
        written.append("learning_curves.png")
        if any(r["iqm"] is not None for r in rows):  # only over tasks every group has run
            plot_aggregate(os.path.join(out, "aggregate.png"), rows)
            written.append("aggregate.png")
        else:
            print("note: no DMC task that every group has run: no aggregate.png", file=sys.stderr)
        adaptive, fixed = split_by_k(runs, groups)  # fixed-K groups would only add flat lines
        if adaptive:
            plot_per_task(os.path.join(out, "policy_steps.png"), runs, [g for g, _ in adaptive], envs,
                          "policy_steps", "policy steps K", "iteration", "Policy steps K per iteration",
                          colors=group_colors(groups))  # fmt: skip
            written.append("policy_steps.png")
            if fixed:
                agg_md += "\npolicy_steps.png leaves out the groups with a fixed K: "
                agg_md += ", ".join(f"{g} (K={k:g})" for g, k in fixed) + "\n"
        else:
            print("note: no group's policy steps K vary: no policy_steps.png", file=sys.stderr)
        if args.plot_against:
            name = f"score_vs_{args.plot_against}.png"
            if plot_against(os.path.join(out, name), rows, runs, args.plot_against, args.group_by):
                written.append(name)
            else:
                print(f"warning: no numeric {args.plot_against} in the runs' config.json: no {name}", file=sys.stderr)
    agg_md += note
    write_text(os.path.join(out, "aggregate.md"), agg_md)

    print(table_md)
    print(agg_md)
    print(f"{len(runs)} completed runs in {len(groups)} group(s), {len(excluded)} left out; wrote to {out}: "
          + " ".join(written))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
