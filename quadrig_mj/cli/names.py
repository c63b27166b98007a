"""Names for help texts, read without importing numpy or MuJoCo (``quadrig --help`` is fast).

Controllers come from the registry (:func:`quadrig_controllers.names`: built-ins and entry
points), scenarios from the ``*.toml`` files of the scenarios package.
"""

from __future__ import annotations

import argparse  # noqa: F401 - annotations

from quadrig_mj.resources import SCENARIOS, package_dir


def scenario_names() -> list[str]:
    """Built-in scenarios: the stems of the shipped ``*.toml`` files, sorted."""
    try:
        return sorted(p.stem for p in package_dir(SCENARIOS).glob("*.toml"))
    except Exception:  # help must never fail
        return []


def controller_names() -> list[str]:
    """Registered controllers (built-ins, then entry points)."""
    import quadrig_controllers

    try:
        return list(quadrig_controllers.all_names())
    except Exception:  # a broken installed plug-in must not break --help
        return list(quadrig_controllers.NAMES)


def scenarios_help() -> str:
    return "built-in " + ", ".join(scenario_names()) + "; or a scenario .toml file"


def controllers_help() -> str:
    return ", ".join(controller_names()) + "; or module:Class or file.py:Class"


def plain(text: str | None) -> str | None:
    """Help text without reStructuredText markup: ``x`` -> x, :role:`x` -> x, ~ dropped."""
    import re

    if not text:
        return text
    text = re.sub(r":[a-z]+:`~?([^`]*)`", r"\1", text)
    return text.replace("``", "")


def strip_markup(parser: "argparse.ArgumentParser") -> None:
    """:func:`plain` on the description and every option's help of ``parser`` and its
    subcommands (their docstrings are written for Sphinx)."""
    import argparse

    stack = [parser]
    while stack:
        p = stack.pop()
        p.description = plain(p.description)
        for a in p._actions:
            if a.help is not argparse.SUPPRESS:
                a.help = plain(a.help)
            if isinstance(a, argparse._SubParsersAction):
                stack.extend(a.choices.values())
                for c in a._choices_actions:
                    c.help = plain(c.help)


def add_rig_argument(p: "argparse.ArgumentParser") -> None:
    """``--rig seed|hover|PATH`` (docs/rigs.md)."""
    import tomllib

    from quadrig_mj.resources import MODELS, package_dir

    # the names without importing the loader (and MuJoCo): quadrig --help stays light
    root = package_dir(MODELS)
    default = tomllib.loads((root / "rig.toml").read_text()).get("name", "?")
    subs = [d.name for d in sorted(root.iterdir()) if (d / "rig.toml").is_file()]
    p.add_argument("--rig", default=None, metavar="RIG",
                   help=f"the rig: built-in {', '.join(sorted([default, *subs]))} or a rig "
                   "folder (a folder with a rig.toml; docs/rigs.md); default: the "
                   f"scenario's, else {default}")
