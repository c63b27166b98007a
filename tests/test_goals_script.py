"""scripts/goals.py: its help, its refusal to overwrite, and a small run's JSON."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import REPO

SCRIPT = REPO / "scripts" / "goals.py"


def _run(*argv, cwd):
    return subprocess.run([sys.executable, str(SCRIPT), *argv], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


def test_help_names_every_option(tmp_path):
    r = _run("--help", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for opt in ("--gains", "--controllers", "--mc", "--mc-seed", "--workers", "--json",
                "--force", "--no-starts"):
        assert opt in r.stdout
    assert "default 1000" in r.stdout and "20261216" in r.stdout


def test_json_is_not_overwritten_without_force(tmp_path):
    out = tmp_path / "goals.json"
    out.write_text("keep")
    r = _run("--controllers", "lqr", "--mc", "1", "--json", str(out), cwd=tmp_path)
    # refused before any run: one line naming the file, the file untouched
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip().splitlines()[-1] == (
        f"goals.py: output {out} exists (use --force to overwrite)")
    assert out.read_text() == "keep"
    r = _run("--controllers", "lqr", "--mc", "-1", cwd=tmp_path)
    assert r.returncode == 2 and "--mc -1 must be >= 0" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.slow
def test_small_run_writes_goals_with_force(tmp_path):
    out = tmp_path / "goals.json"
    out.write_text("old")
    md = tmp_path / "goals.md"
    r = _run("--controllers", "lqr", "--mc", "2", "--no-starts", "--workers", "1",
             "--no-progress", "--json", str(out), "--force", "--md", str(md), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    (ev,) = data["evaluations"]
    assert (ev["controller"], ev["gains"], data["mc"]) == ("lqr", "robust", 2)
    assert ev["groups"]["mc"]["runs"] == 2 and "starts-ideal" not in ev["groups"]
    goals = {g["key"]: g for g in ev["goals"]}
    # 2 plants cannot pass the 1,000-plant goal; the skipped starts are not measured
    assert goals["starts"]["passed"] is None and goals["starts"]["measured"] == \
        "starts-ideal not run"
    assert goals["mc_failures"]["passed"] in (None, False)
    # the scenario goals are measured at the scenarios' own horizons: a verdict each,
    # and the one printed in the table
    for k in ("ok:realistic", "ok:uncertain", "back:rotor_loss", "dropout"):
        assert isinstance(goals[k]["passed"], bool)
    assert "lqr (robust gains)" in r.stdout and "goals met" in r.stdout
    # the Markdown tables: one row per goal, the same verdicts; --from-json rebuilds them
    text = md.read_text()
    assert "## lqr (robust gains; 2 Monte-Carlo plants" in text
    assert text.count("\n| ") == len(ev["goals"]) + 1
    again = tmp_path / "again.md"
    r = _run("--from-json", str(out), "--md", str(again), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert again.read_text() == text
    # a later file's controller and gain set replaces an earlier one's (a re-measurement)
    later = json.loads(out.read_text())
    later["mc"] = 7
    (tmp_path / "later.json").write_text(json.dumps(later))
    r = _run("--from-json", str(out), str(tmp_path / "later.json"), "--md",
             str(tmp_path / "joined.md"), cwd=tmp_path)
    joined = (tmp_path / "joined.md").read_text()
    assert r.returncode == 0 and joined.count("## lqr (robust gains") == 1
    assert "## lqr (robust gains; 7 Monte-Carlo plants" in joined
    r = _run("--from-json", str(md), "--md", str(tmp_path / "x.md"), cwd=tmp_path)
    assert r.returncode == 2 and str(md) in r.stderr and "Traceback" not in r.stderr
