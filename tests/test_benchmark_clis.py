"""The command lines of the benchmark scripts and of two examples (tyro): the defaults, ``--help`` and the
usage lines of their docstrings. Nothing is run."""

from __future__ import annotations

import dataclasses
import functools
import os
import re
import shlex

import pytest
from example_loader import load_example

BENCHMARKS = ("bench_collection", "bench_env", "bench_evaluation", "bench_finetune", "bench_forward_sim", "bench_gym", "bench_planner",
              "bench_traffic", "bench_worker_start", "core_equivalence", "episode_fingerprint", "scenario_table", "soak")
EXAMPLES = ("compare_reports", "dual_clip_probe")
SCRIPTS = [(name, "benchmarks") for name in BENCHMARKS] + [(name, "examples") for name in EXAMPLES]
REQUIRED = {"bench_collection": ["--baseline-tree", "/tmp/before"], "compare_reports": ["a.json", "b.json"],
            "episode_fingerprint": ["record", "out.json"]}
"""The scripts with a required argument (positional or subcommand): a minimal valid command line."""


@functools.cache
def script(name: str, folder: str):
    """The module, imported once; the environment variables it sets on import (bench_forward_sim pins
    numba and BLAS to one thread) are restored, so that the other tests run as before."""
    before = os.environ.copy()
    try:
        return load_example(name, folder=folder)
    finally:
        for key in set(os.environ) - set(before):
            del os.environ[key]
        os.environ.update(before)


def help_text(module, argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        module.parse_args([*argv, "--help"])
    assert exit_info.value.code == 0
    return capsys.readouterr().out


def names_every_field(text: str, cls) -> None:
    """Every field of the dataclass ``cls`` appears in ``text``: its flag, or a positional's metavar."""
    for field in dataclasses.fields(cls):
        positional = "Positional" in str(field.type)
        name = field.name.upper() if positional else "--" + field.name.replace("_", "-")
        assert re.search(rf"(?<![\w-]){re.escape(name)}(?![\w-])", text), f"{cls.__name__}: {name} not in --help"


@pytest.fixture(autouse=True)
def wide_terminal(monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")  # no flag broken over two lines of the help


@pytest.mark.parametrize(("name", "folder"), SCRIPTS)
def test_the_defaults_and_the_help(name, folder, capsys):
    module = script(name, folder)
    if name in REQUIRED:
        with pytest.raises(SystemExit) as exit_info:  # the required argument is missing
            module.parse_args([])
        assert exit_info.value.code == 2
        capsys.readouterr()
    else:
        assert module.parse_args([]) == module.Args()
    text = help_text(module, [], capsys)
    if name != "episode_fingerprint":  # its fields are in its subcommands' help (below)
        names_every_field(text, module.Args)


def test_the_positional_reports_of_compare_reports(capsys):
    module = script("compare_reports", "examples")
    assert module.parse_args(["a.json", "b.json"]) == module.Args(a="a.json", b="b.json")
    args = module.parse_args(["a.json", "b.json", "--labels", "x", "y", "--common", "--output", "c.json"])
    assert args == module.Args(a="a.json", b="b.json", labels=("x", "y"), output="c.json", common=True)
    assert module.command_line(args) == "examples/compare_reports.py a.json b.json --labels x y --output c.json --common"
    assert module.parse_args(shlex.split(module.command_line(args))[1:]) == args


def test_the_recorded_command_of_core_equivalence_reproduces_its_arguments():
    module = script("core_equivalence", "benchmarks")
    for argv in ([], ["--seeds", "3", "--scenarios", "merge", "town", "--output", "eq.json"]):
        args = module.parse_args(argv)
        assert module.parse_args(shlex.split(module.command_line(args))[1:]) == args


def test_the_subcommands_of_episode_fingerprint(capsys):
    module = script("episode_fingerprint", "benchmarks")
    assert module.parse_args(["record", "out.json"]) == module.Args(module.Record("out.json"))
    assert module.parse_args(["record", "out.json", "--seeds", "3", "4", "--cycles", "5"]) == module.Args(
        module.Record("out.json", seeds=(3, 4), cycles=5))
    assert module.parse_args(["compare", "a.json", "b.json"]) == module.Args(module.Compare("a.json", "b.json"))
    text = help_text(module, [], capsys)
    assert "record" in text and "compare" in text
    names_every_field(help_text(module, ["record"], capsys), module.Record)
    names_every_field(help_text(module, ["compare"], capsys), module.Compare)


def test_flags_whose_meaning_depends_on_others():
    bench_env = script("bench_env", "benchmarks")
    quick = bench_env.settings(bench_env.parse_args(["--quick"]))
    assert (quick.steps, quick.warmup) == (100, 20)
    assert (bench_env.settings(bench_env.Args()).steps, bench_env.settings(bench_env.Args()).warmup) == (600, 50)
    with pytest.raises(ValueError, match="unknown scenario"):
        bench_env.settings(bench_env.parse_args(["--scenarios", "nowhere"]))
    forward = script("bench_forward_sim", "benchmarks")
    assert forward.resolved(forward.parse_args(["--quick", "--calls", "7"])) == forward.Args(calls=7, loop_calls=1,
                                                                                             quick=True)
    traffic = script("bench_traffic", "benchmarks")
    assert traffic.parse_args(["--no-sumo", "--env-cases"]) == traffic.Args(sumo=False, env_cases=())
    soak = script("soak", "benchmarks")
    assert soak.parse_args(["--scenarios"]).scenarios == ()  # none given: every scenario, as before


def usage_lines(name: str, folder: str, doc: str) -> list[list[str]]:
    """The arguments of every command line of ``folder/name.py`` in ``doc`` (continuation lines joined,
    comments dropped)."""
    text = doc.replace("\\\n", " ")
    found = []
    for match in re.finditer(rf"{folder}/{name}\.py((?: [^\n#`]*)?)", text):
        found.append(shlex.split(match.group(1)))
    return found


@pytest.mark.parametrize(("name", "folder"), SCRIPTS)
def test_the_usage_lines_of_the_docstring_parse(name, folder):
    module = script(name, folder)
    lines = usage_lines(name, folder, module.__doc__)
    assert lines, f"{name}: no usage line in the module docstring"
    for argv in lines:
        module.parse_args(argv)
