"""Checks of controller configuration values (the keys are checked by the base class)."""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from typing import Any

from quadrig_mj.errors import QuadrigError


def checked(name: str, defaults: Mapping[str, Any], config: Mapping[str, Any],
            zero_ok: Collection[str] = (), integer: Collection[str] = (),
            choices: Mapping[str, Collection[str]] | None = None) -> dict[str, Any]:
    """Validate merged config values against the types of ``defaults``.

    Bool defaults take only bools; keys in ``choices`` (string defaults) take one of their
    strings; every other key takes a finite real number > 0 (>= 0 for keys in ``zero_ok``;
    a whole number for keys in ``integer``), returned as float. Raises
    :class:`QuadrigError` naming the first bad value.
    """
    out: dict[str, Any] = {}
    choices = choices or {}
    for key, default in defaults.items():
        v = config[key]
        if key in choices:
            if not isinstance(v, str) or v not in choices[key]:
                raise QuadrigError(f"controller {name}: {key} = {v!r} must be one of "
                                   f"{', '.join(repr(c) for c in choices[key])}")
            out[key] = v
            continue
        if isinstance(default, bool):
            if not isinstance(v, bool):
                raise QuadrigError(f"controller {name}: {key} = {v!r} must be true or false")
            out[key] = v
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise QuadrigError(f"controller {name}: {key} = {v!r} must be a finite number")
        if v < 0 or (v == 0 and key not in zero_ok):
            bound = ">= 0" if key in zero_ok else "> 0"
            raise QuadrigError(f"controller {name}: {key} = {v!r} must be {bound}")
        if key in integer and not float(v).is_integer():
            raise QuadrigError(f"controller {name}: {key} = {v!r} must be a whole number")
        out[key] = float(v)
    return out
