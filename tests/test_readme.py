"""The README's front page holds: its Python example runs, its links resolve."""

from __future__ import annotations

import contextlib
import io
import re

from conftest import REPO

README = (REPO / "README.md").read_text()


def test_readme_starts_with_the_two_commands():
    block = README.split("```sh\n", 1)[1].split("```", 1)[0].splitlines()
    assert block[0].endswith(".venv/bin/quadrig compare")
    assert ".venv/bin/python -m pytest -q" in block[1]
    ci = (REPO / ".ci" / "run").read_text().splitlines()
    assert block[1] in ci  # .ci/run runs the README's test command, word for word


def test_readme_python_example_runs_and_prints_both_gain_sets():
    code = README.split("```python\n", 1)[1].split("```", 1)[0]
    assert len(code.strip().splitlines()) <= 10
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(compile(code, "README.md", "exec"), {})
    lines = buf.getvalue().splitlines()
    assert lines[0].startswith("paper  ITSE ") and lines[1].startswith("robust ITSE ")
    assert lines[2].startswith("final (phi, theta, psi) [rad]:")


def test_readme_links_resolve_inside_the_repository():
    links = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", README)
    assert links
    for link in links:
        if "://" in link:
            continue
        target = (REPO / link).resolve()
        assert target.is_relative_to(REPO.resolve()), link  # nothing outside a clone
        assert target.exists(), link
