"""Every script's and every scripts/ tool's --help: each flag has a help text, says its default at most once,
is listed once, and `-- ARGS` (which takes everything after it) comes last."""

import importlib
import re
import subprocess
import sys

import pytest
import tyro
from conftest import ALGOS, ROOT

SCRIPTS = ALGOS
TOOLS = sorted(p.name for p in (ROOT / "scripts").iterdir() if p.suffix in (".py", ".sh"))
LIBRARIES = {"sweep_lib.sh", "search_spaces.py"}  # sourced or imported, no command line
SUBCOMMANDS = {"sweep_state.py": ["grid", "check", "pending", "report", "name", "collect"]}
sys.path.insert(0, str(ROOT))


def flag_entries(text):
    """[(flag spec, help text)] of the option lines of a help text: argparse's, tyro's (box borders
    stripped) or a hand-written usage: an entry starts with `-` 1 to 4 columns in (prose starts at 0), its help text is
    what follows two spaces, then the lines indented deeper (the help's continuation)."""
    entries = []
    for raw in text.splitlines():
        if not re.search(r"\w", raw):
            continue  # a box border or a rule
        line = re.sub(r"^│ ?|\s*│$", "", raw)
        indent = len(line) - len(line.lstrip())
        if re.match(r"^ {1,4}(--?[A-Za-z]|-- )", line):
            spec, _, help_text = line.strip().partition("  ")
            entries.append([spec, help_text.strip()])
        elif entries and line.strip() and indent > 4 and entries[-1] is not None:
            entries[-1][1] = (entries[-1][1] + " " + line.strip()).strip()
        elif entries and entries[-1] is not None:
            entries.append(None)  # the entry ended
    return [tuple(e) for e in entries if e is not None]


def problems(text):
    found, seen, entries = [], set(), flag_entries(text)
    for i, (spec, help_text) in enumerate(entries):
        if help_text.count("(default:") > 1:
            found.append(f"{spec}: doubled default: {help_text}")
        if not re.sub(r"\((default|required)[^)]*\)+|[\s.,;:]", "", help_text):
            found.append(f"{spec}: no help text")
        for flag in re.findall(r"(?:^|, )(--?[\w-]+|--)(?=\s|,|$)", spec):
            if flag in seen:
                found.append(f"{flag} listed twice")
            seen.add(flag)
        if spec.startswith("-- ") and i != len(entries) - 1:
            found.append(f"{spec} is not the last flag (it takes everything after it)")
    return found, entries


def test_the_checker_finds_what_it_should():
    text = """options:
  -h, --help            show this help message and exit
  --run-name STR        run folder name (default: {env}) (default: None)
  --tasks ENV [ENV ...]
  --seed INT            (default: 1)
  --dry-run             print the commands
  -- ARGS...            passed to every run
  --dry-run             print the sbatch script
                        and nothing else
"""
    found, entries = problems(text)
    assert entries[1] == ("--run-name STR", "run folder name (default: {env}) (default: None)")
    assert entries[-1] == ("--dry-run", "print the sbatch script and nothing else")
    assert found == [
        "--run-name STR: doubled default: run folder name (default: {env}) (default: None)",
        "--tasks ENV [ENV ...]: no help text", "--seed INT: no help text",
        "-- ARGS...: is not the last flag (it takes everything after it)".replace(": is", " is"),
        "--dry-run listed twice",
    ]  # fmt: skip
    assert problems("  --all    list every run\n  -h, --help  this text\n") == ([], [("--all", "list every run"),
                    ("-h, --help", "this text")])  # fmt: skip


@pytest.mark.parametrize("script", SCRIPTS)
def test_script_help(script, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    module = importlib.import_module(script)
    with pytest.raises(SystemExit) as exit_info:
        tyro.cli(module.Args, args=["--help"], prog=f"{script}.py")
    assert exit_info.value.code == 0
    found, entries = problems(capsys.readouterr().out)
    fields = [f.replace("_", "-") for f in module.Args.__dataclass_fields__]
    assert {f"--{f}" for f in fields} <= {f for s, _ in entries for f in re.findall(r"--[\w-]+", s)}  # every field
    assert not found, "\n".join(found)


def test_run_flags_are_defined_once_and_each_script_lists_them(capsys, monkeypatch):
    """The run flags live in common.RunFlags only: no script's Args declares one again, and every script's --help
    lists each of them with RunFlags' help text (tyro reads the inherited fields and their docstrings)."""
    import dataclasses

    import common

    monkeypatch.setenv("COLUMNS", "200")
    run_flags = [f.name for f in dataclasses.fields(common.RunFlags)]
    assert len(run_flags) == 19 and {"seed", "output_dir", "threads", "resume", "bf16", "track"} <= set(run_flags)
    helps = {}
    for script in SCRIPTS:
        module = importlib.import_module(script)
        assert issubclass(module.Args, common.RunFlags)
        own = set(vars(module.Args).get("__annotations__", {}))
        assert not own & set(run_flags), f"{script} declares run flags again: {sorted(own & set(run_flags))}"
        with pytest.raises(SystemExit):
            tyro.cli(module.Args, args=["--help"], prog=f"{script}.py")
        helps[script] = {f: h for s, h in flag_entries(capsys.readouterr().out) for f in re.findall(r"--[\w-]+", s)}
    for name in run_flags:
        flag = "--" + name.replace("_", "-")
        texts = {helps[script].get(flag) for script in SCRIPTS}
        assert len(texts) == 1 and None not in texts, f"{flag}: {texts}"  # the same text in all nine
    assert helps["spo"]["--threads"].startswith("CPU threads of torch")
    assert helps["spo"]["--wandb-project"] == helps["spo"]["--wandb-project-name"]  # CleanRL's name, and the old one


@pytest.mark.parametrize("script", SCRIPTS)
def test_no_help_text_breaks_mid_sentence(script):
    """A field's docstring is one paragraph over several source lines; tyro (1.0) kept the break before each indented
    continuation line, so --help broke sentences at the source's line ends (common.flags joins them)."""
    docstrings = pytest.importorskip("tyro._docstrings")
    module = importlib.import_module(script)
    for name in module.Args.__dataclass_fields__:
        text = docstrings.get_field_docstring(module.Args, name, ())
        assert text and "\n" not in text, f"--{name}: {text!r}"


def test_flag_properties_are_read_from_the_fields():
    """Which flags may change on --resume (common.run) and which are outside an experiment's identity (aggregate.py)
    come from the fields' metadata in common/flags.py, not from lists of names."""
    import dataclasses

    sys.path.insert(0, str(ROOT / "scripts"))
    import aggregate

    import common.checks
    import common.flags

    fields = {f.name: f.metadata for f in dataclasses.fields(common.flags.RunFlags)}
    assert common.checks.RESUME_FREE == {n for n, m in fields.items() if m["resume_free"]}
    assert aggregate.RUN_LOCAL_ARGS == {n for n, m in fields.items() if not m["identity"]} | {"env_id"}
    assert (
        "run_name" in common.checks.RESUME_FREE and "threads" not in common.checks.RESUME_FREE
    )  # a renamed folder resumes
    assert "bf16" not in aggregate.RUN_LOCAL_ARGS and "output_dir" in aggregate.RUN_LOCAL_ARGS


@pytest.mark.parametrize("tool", [t for t in TOOLS if t not in LIBRARIES])
def test_tool_help(tool):
    runner = ["bash"] if tool.endswith(".sh") else [sys.executable]
    for sub in [[]] + [[s] for s in SUBCOMMANDS.get(tool, [])]:
        proc = subprocess.run(
            [*runner, str(ROOT / "scripts" / tool), *sub, "--help"], capture_output=True, text=True, timeout=120,
            cwd=ROOT, env={"COLUMNS": "120", "PATH": "/usr/bin:/bin", "PYTHON": sys.executable},
        )  # fmt: skip
        assert proc.returncode == 0 and not proc.stderr, proc.stderr  # e.g. a backquote run by a heredoc
        found, entries = problems(proc.stdout)
        assert any(spec.startswith("-h, --help") for spec, _ in entries), proc.stdout
        assert not found, f"{tool} {' '.join(sub)}:\n" + "\n".join(found)
