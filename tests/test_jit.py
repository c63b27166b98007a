"""The compiled kernels' cache directory and first-compile notice (quadrig_mj.jitcache, .jit)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from quadrig_mj import jit, jitcache

# A kernel from quadrig's own code, compiled (or loaded) in a fresh process.
_SNIPPET = """
import numpy as np
from quadrig_controllers.integral import integrate_rows
z = np.zeros((2, 3)); g = np.zeros((2, 3), dtype=bool)
integrate_rows(z, np.ones((2, 3)), np.zeros((2, 3), dtype=bool), 0.5, 1e9, g)
assert (z == 0.5).all() and g.all()
import numba
print(numba.config.CACHE_DIR)
"""


def _run(env_cache: Path | None, tmp: Path, **extra: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != jitcache.ENV}
    if env_cache is not None:
        env[jitcache.ENV] = str(env_cache)
    env.update(extra)
    return subprocess.run([sys.executable, "-c", _SNIPPET], capture_output=True, text=True,
                          env=env, cwd=tmp, timeout=300)


def test_notice_once_on_compile_then_cached(tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    first = _run(cache, tmp_path)
    assert first.returncode == 0, first.stderr
    assert first.stderr.count(jit.NOTICE) == 1
    assert first.stdout.strip() == str(cache)
    assert any(cache.rglob("*.nbi"))  # numba's cache index files
    second = _run(cache, tmp_path)
    assert second.returncode == 0, second.stderr
    assert jit.NOTICE not in second.stderr


def test_user_cache_dir_when_package_dir_is_not_writable(tmp_path: Path, monkeypatch) -> None:
    blocker = tmp_path / "site-packages"
    blocker.write_text("a file where the package's directory would be")
    monkeypatch.setattr(jitcache, "package_dir", lambda package: blocker / package)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.delenv(jitcache.ENV, raising=False)
    want = str(tmp_path / "xdg" / "quadrig" / "numba" / jitcache.fingerprint())
    assert jitcache.cache_dir() == want
    assert jitcache.configure() == want
    monkeypatch.setenv(jitcache.ENV, str(tmp_path / "mine"))
    assert jitcache.configure() == str(tmp_path / "mine")  # the user's choice is kept


def test_the_cache_is_per_kernel_source(tmp_path: Path) -> None:
    # numba checks only the defining file: a caller's cached copy of a changed callee in
    # another file would be kept; the cache's subdirectory follows every kernel module
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "kernels.py").write_text("import numba\n@numba.njit\ndef f(x):\n    return x\n")
    (pkg / "plain.py").write_text("X = 1\n")
    before = jitcache.fingerprint([pkg])
    (pkg / "plain.py").write_text("X = 2\n")  # no kernel in it: the same cache
    assert jitcache.fingerprint([pkg]) == before
    (pkg / "kernels.py").write_text("import numba\n@numba.njit\ndef f(x):\n    return 2 * x\n")
    assert jitcache.fingerprint([pkg]) != before
    assert len(jitcache.fingerprint()) == 16 and jitcache.fingerprint() != before


def test_borrow_is_a_view_of_the_same_buffer_in_any_layout() -> None:
    """``mjc.borrow`` (the whole-run loop's reference-free views) keeps the data pointer,
    shape and strides: writes through it land in the caller's array, also for a strided
    (layout 'A') column slice."""
    import numba
    import numpy as np

    from quadrig_mj.sim import mjc

    @numba.njit
    def fill(a, v):  # type: ignore[no-untyped-def]
        b = mjc.borrow(a)
        for i in range(b.shape[0]):
            for j in range(b.shape[1]):
                b[i, j] = v * (10 * i + j)
        return b.shape[0], b.shape[1], b.strides[0], b.strides[1]

    base = np.zeros((5, 3, 4))
    strided = base[:, 1]  # (5, 4), not contiguous
    assert fill(strided, 1.0) == (5, 4, strided.strides[0], strided.strides[1])
    assert np.array_equal(base[:, 1], 10 * np.arange(5)[:, None] + np.arange(4))
    assert not base[:, 0].any() and not base[:, 2].any()
    c = np.zeros((2, 2))
    fill(c, 2.0)
    assert np.array_equal(c, [[0.0, 2.0], [20.0, 22.0]])
