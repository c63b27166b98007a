"""Stated limits on what quadrig accepts, checked before anything is read or allocated.

Over a limit is a one-line :class:`QuadrigError` that names the value and the limit.
They are far above every real use (the paper's runs are 10 s at 1 kHz) and far below what
would exhaust a workstation. ``Scenario.__post_init__`` (``quadrig_mj/sim/loop.py``) may
import :func:`check_horizon` too; today the scenario loader and the CLI call it.
"""

from __future__ import annotations

import math

from quadrig_mj.errors import QuadrigError

MiB = 1 << 20

#: Longest horizon of one run [s] (simulated time).
MAX_DURATION_S = 3600.0
#: Most control steps in one run: the loop and the recorder keep about 400 bytes per step
#: in memory, so this is about 400 MB.
MAX_CONTROL_STEPS = 1_000_000
#: Most random plants in one ``quadrig sweep`` (``--n``).
MAX_SWEEP_PLANTS = 100_000
#: Most worker processes (``--workers``).
MAX_WORKERS = 1024
#: Most tuning runs (``tune --max-evaluations``) and grid points per parameter.
MAX_TUNE_EVALUATIONS = 100_000
MAX_GRID_POINTS = 100

#: Largest scenario file (and each file it ``extends``) [bytes], checked before reading.
MAX_SCENARIO_BYTES = 1 * MiB
#: Deepest nesting of tables and arrays in a scenario file.
MAX_TOML_DEPTH = 16
#: Longest chain of ``extends`` (a file extending a file extending ...).
MAX_EXTENDS_DEPTH = 16
#: Largest rig description (a rig folder's ``rig.toml``) [bytes], checked before reading.
MAX_RIG_DESCRIPTION_BYTES = 64 * 1024
#: Largest CSV log that ``quadrig fit`` reads [bytes] (20 s at 500 Hz is about 1 MB).
MAX_LOG_CSV_BYTES = 256 * MiB

#: Largest MJCF attached to a recording that ``render --attached-model`` compiles [bytes],
#: most XML elements in it, and most geoms / bodies in the compiled model.
MAX_MJCF_BYTES = 1 * MiB
MAX_MJCF_ELEMENTS = 5_000
MAX_MODEL_GEOMS = 2_000
#: What one chunk of a recording may inflate to, and all chunks of one read together.
MAX_CHUNK_BYTES = 256 * MiB
MAX_DECOMPRESSED_BYTES = 8192 * MiB
#: Most a chunk declaring more than MAX_CHUNK_SMALL_BYTES may inflate per compressed byte:
#: quadrig's chunks inflate 1.6x (a run) to 11x (a rig at rest, the most compressible one
#: measured), a decompression bomb thousands of times (24 KB to 200 MiB: 8,700x).
MAX_CHUNK_RATIO = 200
MAX_CHUNK_SMALL_BYTES = 1 * MiB
#: Memory one closed loop's histories may take [bytes] (refused before allocating).
MAX_LOOP_BYTES = 8192 * MiB


def check_count(option: str, value: int, limit: int, minimum: int = 1) -> int:
    """``minimum <= value <= limit`` or a one-line error naming ``option``."""
    if value < minimum:
        raise QuadrigError(f"{option} {value} must be >= {minimum}")
    if value > limit:
        raise QuadrigError(f"{option} {value} is more than the limit of {limit} "
                           "(quadrig_mj/limits.py)")
    return value


def check_duration(option: str, value: float) -> float:
    """A finite horizon in (0, MAX_DURATION_S] [s]."""
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise QuadrigError(f"{option} {value!r} must be a finite number > 0")
    if value > MAX_DURATION_S:
        raise QuadrigError(f"{option} {value!r} s is longer than the limit of "
                           f"{MAX_DURATION_S:g} s (quadrig_mj/limits.py)")
    return float(value)


def check_horizon(where: str, duration_s: float, control_steps: int) -> None:
    """A run's horizon and its number of control steps within the limits."""
    check_duration(f"{where}: duration_s =", duration_s)
    if control_steps > MAX_CONTROL_STEPS:
        raise QuadrigError(f"{where}: {duration_s:g} s is {control_steps} control steps, "
                           f"more than the limit of {MAX_CONTROL_STEPS} "
                           "(quadrig_mj/limits.py)")
