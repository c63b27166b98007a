"""One set of CLI conventions: help of every subcommand without markup, listing the
registry's controllers and the shipped scenarios; quadrig --help fast and MuJoCo-free."""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import pytest

import quadrig_controllers
from quadrig_mj.cli.main import build_parser
from quadrig_mj.cli.names import scenario_names


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


SUBCOMMANDS = sorted(_subparsers())


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_help_has_no_markup(name: str) -> None:
    text = _subparsers()[name].format_help()
    assert "``" not in text and ":class:" not in text and ":func:" not in text, text


def test_top_level_help_has_no_markup_and_every_command() -> None:
    text = build_parser().format_help()
    assert "``" not in text
    for name in ("hover", "run", "compare", "tune", "sweep", "plot", "export"):
        assert name in text


def test_help_lists_every_scenario_and_controller() -> None:
    subs = _subparsers()
    # (argparse wraps lines after hyphens: "feedback- linearization")
    flat = {n: " ".join(p.format_help().split()).replace("- ", "-") for n, p in subs.items()}
    for name in quadrig_controllers.names():
        for cmd in ("run", "compare", "sweep", "tune"):
            assert name in flat[cmd], (cmd, name)
    shipped = scenario_names()
    assert {"nominal", "uncertain", "realistic"} <= set(shipped) and len(shipped) >= 7
    for name in shipped:
        for cmd in ("run", "compare", "sweep"):
            assert name in flat[cmd], (cmd, name)


def test_out_means_one_file_and_directories_are_dir_options() -> None:
    """-o/--out is one output file wherever it is shown; directories are --...-dir (or a
    format option naming DIR, as export's --csv DIR)."""
    for name, p in _subparsers().items():
        for a in p._actions:
            if "--out" in a.option_strings and a.help != argparse.SUPPRESS:
                assert "DIR" not in str(a.metavar) and "directory" not in (a.help or ""), name
            if any(o.endswith("-dir") for o in a.option_strings):
                assert a.metavar in (None, "DIR"), (name, a.option_strings)


def test_quadrig_help_is_fast_and_imports_no_mujoco() -> None:
    code = ("import sys, time; t0 = time.perf_counter()\n"
            "from quadrig_mj.cli.main import build_parser\n"
            "build_parser().format_help()\n"
            "print(time.perf_counter() - t0)\n"
            "heavy = [m for m in ('mujoco', 'numpy', 'scipy', 'matplotlib') if m in sys.modules]\n"
            "assert not heavy, heavy\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "quadrig_mj.cli.main", "--help"],
                       capture_output=True, text=True, timeout=60)
    wall = time.perf_counter() - t0
    assert r.returncode == 0 and "usage: quadrig" in r.stdout
    # The budget is 0.5 s on an idle machine; the test allows for a loaded CI runner.
    assert wall < 2.0, wall


def test_every_command_that_runs_a_controller_takes_gains() -> None:
    """run, compare, sweep and view: one --gains option (paper|robust|defaults|FILE), the
    same help text; hover runs an open-loop hover command, no controller gains."""
    from quadrig_mj.cli.gains import HELP

    subs = _subparsers()
    for cmd in ("run", "compare", "sweep", "view"):
        a = next(a for a in subs[cmd]._actions if "--gains" in a.option_strings)
        assert a.metavar == "paper|robust|defaults|FILE" and a.default is None, cmd
        assert a.help.startswith(HELP) and "(default " in a.help, cmd
    assert not any("--gains" in a.option_strings for a in subs["hover"]._actions)
