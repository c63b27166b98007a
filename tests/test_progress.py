"""Progress bars (quadrig_mj.progress): shown on a terminal only, never with --no-progress,
and the long commands accept the flag."""

from __future__ import annotations

import fcntl
import io
import os
import pty
import struct
import subprocess
import sys
import termios
from pathlib import Path

import pytest

from quadrig_mj import progress

QUADRIG = str(Path(sys.executable).with_name("quadrig"))


class _Tty(io.StringIO):
    def isatty(self) -> bool:  # a terminal, as far as the helper can tell
        return True


def test_quiet_when_the_stream_is_not_a_terminal():
    s = io.StringIO()
    with progress.bar(10, unit="run", stream=s) as b:
        assert not b.shown
        b.update(3)
        b.note("half")
    assert s.getvalue() == ""


def test_a_terminal_shows_a_bar_with_an_eta():
    s = _Tty()
    with progress.bar(10, unit="run", stream=s) as b:
        assert b.shown
        b.update(4)
        b.note("best 0.5")
    text = s.getvalue()
    assert "4/10" in text and "run" in text and "best 0.5" in text
    assert "<" in text  # elapsed<remaining: tqdm's ETA


def test_no_progress_wins_over_a_terminal():
    s = _Tty()
    with progress.bar(10, stream=s, enabled=False) as b:
        b.update(10)
    assert s.getvalue() == ""


def test_write_goes_to_the_stream_with_or_without_a_bar():
    for s in (io.StringIO(), _Tty()):
        with progress.bar(2, stream=s) as b:
            b.write("generation 1/2")
        assert "generation 1/2\n" in s.getvalue()


@pytest.mark.parametrize("cmd", ["sweep", "tune", "render"])
def test_long_commands_accept_no_progress(cmd):
    from quadrig_mj.cli.main import build_parser

    sub = build_parser()._subparsers._group_actions[0].choices[cmd]
    assert any("--no-progress" in a.option_strings for a in sub._actions)


def _stderr(argv: list[str], tty: bool) -> str:
    """stderr of ``quadrig ARGV`` (which must succeed), on a pseudo-terminal if ``tty``."""
    argv = [QUADRIG, *argv]
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    if not tty:
        r = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=120)
        assert r.returncode == 0, r.stderr
        return r.stderr
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # 100 columns
    try:
        p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=slave, env=env)
        os.close(slave)
        chunks = []
        while True:
            try:
                data = os.read(master, 4096)
            except OSError:  # EIO: the terminal's last writer closed it
                break
            if not data:
                break
            chunks.append(data)
        assert p.wait(120) == 0, b"".join(chunks).decode(errors="replace")
    finally:
        os.close(master)
    return b"".join(chunks).decode(errors="replace")


def _shows_a_bar(argv: list[str], total: int) -> None:
    bar = f"/{total} ["  # tqdm's "n/total [elapsed<remaining, rate]"
    assert bar in _stderr(argv, tty=True)
    assert bar not in _stderr(argv, tty=False)
    assert bar not in _stderr([*argv, "--no-progress"], tty=True)


@pytest.mark.slow
def test_sweep_shows_a_bar_on_a_terminal_only(tmp_path):
    _shows_a_bar(["sweep", "--controllers", "lqr", "--n", "2", "--duration", "0.2",
                  "--workers", "1", "--out-dir", str(tmp_path / "out")], 2)


@pytest.mark.slow
def test_tune_shows_a_bar_of_its_budget_on_a_terminal_only(tmp_path):
    sc = tmp_path / "short.toml"
    sc.write_text('extends = "nominal"\nduration_s = 2.0\n')
    _shows_a_bar(["tune", "lqr", "--max-evaluations", "4", "--grid-points", "1",
                  "--no-regulation-checks", "--workers", "1", "--scenario", str(sc),
                  "--out", str(tmp_path / "t.toml")], 4)


def test_robust_tune_bar_total_is_the_runs_of_a_full_search():
    """The shipped lqr entry ran every generation of its budget with no repeated
    candidate: its run count is the bar's total (the most runs a search of that many
    generations can take)."""
    import dataclasses

    from quadrig_mj.cli.cmd_tune import _robust_runs
    from quadrig_mj.studies import robust, tuning

    entry = tuning.read_tuned_raw(robust.ROBUST_PATH)["lqr"]
    settings = dataclasses.replace(robust.default_robust_settings("lqr"),
                                   generations=entry["search"]["generations"])
    assert entry["candidates"] == 1 + settings.generations * 8  # cma's popsize for 4 gains
    assert _robust_runs("lqr", settings) == entry["runs"]
