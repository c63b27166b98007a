"""Shared fixtures: a scratch working directory, the compiled rig, MuJoCo-side evaluations."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import mujoco
import numpy as np
import pytest

from quadrig_mj.plant.model import Rig, load_rig
from quadrig_mj.plant.rotor import RotorDrive

#: The source checkout the tests run from (for its committed docs and scripts only; the
#: package's own files are found through quadrig_mj.resources).
REPO = Path(__file__).resolve().parents[1]


_HYPOTHESIS_HOME: str | None = None


def pytest_configure(config: pytest.Config) -> None:
    """Hypothesis caches into ``<cwd at import>/.hypothesis`` (already fixed when pytest
    starts, and written during collection): a scratch directory instead of the checkout."""
    global _HYPOTHESIS_HOME
    from hypothesis.configuration import set_hypothesis_home_dir

    _HYPOTHESIS_HOME = tempfile.mkdtemp(prefix="quadrig-tests-hypothesis-")
    set_hypothesis_home_dir(_HYPOTHESIS_HOME)
    _warm_kernels(config)


def _warm_kernels(config: pytest.Config) -> None:
    """With xdist workers (``-n``), compile the kernels once before they start: the
    whole-run kernel and the per-sample ones in two processes at once (``warm_kernels.py``),
    instead of every worker compiling all of them (on a cold cache that was ~80 s of CPU
    per worker). Nothing to do in a worker, without ``-n``, or when the cache is warm
    (then both load in ~2 s); a failed warm-up only leaves the compiling to the workers."""
    import subprocess
    import sys

    n = config.getoption("numprocesses", default=None)
    if hasattr(config, "workerinput") or not n:
        return
    script = Path(__file__).with_name("warm_kernels.py")
    procs = [subprocess.Popen([sys.executable, str(script), part], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL) for part in ("loop", "rows")]
    for p in procs:
        try:
            p.wait(timeout=600)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


#: What quadrig (and MuJoCo) write into the current directory by default.
DEFAULT_OUTPUTS = ("runs", "compare", "sweep", "tuned.toml", "robust.toml", "MUJOCO_LOG.TXT", ".hypothesis")
_PRESENT_AT_START = {name for name in DEFAULT_OUTPUTS if (REPO / name).exists()}


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    """Fail the run if a test left a default output in the checkout."""
    left = [n for n in DEFAULT_OUTPUTS if (REPO / n).exists() and n not in _PRESENT_AT_START]
    if left:
        session.config.get_terminal_writer().line(
            f"\nthe tests left {', '.join(left)} in {REPO}: write to tmp_path", red=True)
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_unconfigure(config: pytest.Config) -> None:
    if _HYPOTHESIS_HOME is not None:
        shutil.rmtree(_HYPOTHESIS_HOME, ignore_errors=True)


@pytest.fixture(autouse=True, scope="session")
def _session_in_a_scratch_directory(tmp_path_factory: pytest.TempPathFactory):
    """Session- and module-scoped fixtures run in a scratch directory, not the checkout:
    default outputs (``runs/``, ``compare/``, ``sweep/``, ``tuned.toml``) and MuJoCo's
    ``MUJOCO_LOG.TXT`` go to the current directory."""
    old = os.getcwd()
    os.chdir(tmp_path_factory.mktemp("cwd"))
    yield
    os.chdir(old)


@pytest.fixture(autouse=True)
def _in_a_scratch_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every test runs with its own ``tmp_path`` as the current directory."""
    monkeypatch.chdir(tmp_path)


@pytest.fixture(scope="session")
def rig() -> Rig:
    """The default rig (models/rig.xml), compiled once per test session."""
    return load_rig()


class MujocoEval:
    """Evaluate MuJoCo's own dynamics of ``rig`` at a given state (no time stepping).

    Every quantity here comes from MuJoCo's ``mj_forward``: ``qacc``, the dense inertia
    matrix ``mj_fullM(model, data, M)`` and ``qfrc_smooth = qfrc_passive + qfrc_actuator +
    qfrc_applied - qfrc_bias`` (the generalized force without constraints).
    """

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        self.model = rig.model
        self.data = rig.make_data("hover")
        self.drive = RotorDrive(rig, self.data)
        self._M = np.zeros((rig.model.nv, rig.model.nv))

    def forward(self, x: np.ndarray, omega: np.ndarray,
                motor_ctrl: np.ndarray | None = None) -> mujoco.MjData:
        """Set frame state ``x`` (seed order) and rotor speeds, aero ctrl = Omega^2, forward.

        ``motor_ctrl`` (raw servo ctrl) defaults to the rotor model's command for ``omega``.
        """
        d = self.data
        d.qpos[self.rig.prop_qpos] = 0.0
        if motor_ctrl is None:
            self.drive.command(omega)
        else:
            d.ctrl[self.rig.motor] = motor_ctrl
        d.qvel[self.rig.prop_dof] = omega
        d.ctrl[self.rig.aero] = np.asarray(omega, dtype=float) ** 2
        self.rig.set_state(d, x)  # writes the angles and rates, then mj_forward
        return d

    def mass_matrix(self) -> np.ndarray:
        """Dense joint-space inertia of the current state (MuJoCo order)."""
        mujoco.mj_fullM(self.model, self.data, self._M)
        return self._M.copy()

    def locked_accel(self, x: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """Speed-locked frame accelerations (seed order) from MuJoCo's own M and forces.

        The seed takes the rotor speeds as inputs held by ideal speed control: the
        propellers do not accelerate relative to the frame. Setting their rows' q_ddot to
        zero in ``M q_ddot = Q - c`` leaves the frame rows ``M_ff q_ddot_f = (Q - c)_f``;
        the motor torque that enforces the lock acts only in the propeller rows (it is a
        joint torque between frame and propeller), so it does not enter the frame rows.
        """
        self.forward(x, omega)
        M = self.mass_matrix()
        f = self.rig.angle_dof  # seed order (phi, theta, psi) -> MuJoCo dof indices
        return np.linalg.solve(M[np.ix_(f, f)], self.data.qfrc_smooth[f])

    def locked_jacobian(self, x: np.ndarray, omega: np.ndarray,
                        h: float = 1e-4) -> np.ndarray:
        """d(locked accel)/d(x, omega) (3 x 10) by central differences of MuJoCo."""
        z0 = np.concatenate([x, omega]).astype(float)
        J = np.zeros((3, 10))
        for k in range(10):
            e = np.zeros(10)
            e[k] = h
            zp, zm = z0 + e, z0 - e
            J[:, k] = (self.locked_accel(zp[:6], zp[6:])
                       - self.locked_accel(zm[:6], zm[6:])) / (2 * h)
        return J


@pytest.fixture()
def mj(rig: Rig) -> MujocoEval:
    """A fresh MuJoCo evaluator (own MjData) for one test."""
    return MujocoEval(rig)


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """Compile the numba kernels (or load them from the cache) once, before any test: the
    first process to use a kernel compiles it and prints the one-time notice
    (:data:`quadrig_mj.jit.NOTICE`), which would otherwise land in the stderr of whichever
    test's subprocess happens to run first. One short run of every built-in controller on
    both paths of the loop, on the ideal and the realistic rig, reaches every kernel."""
    import dataclasses

    import quadrig_controllers as qc
    from quadrig_mj.sim.loop import simulate
    from quadrig_mj.sim.scenarios import controllers_model, load_scenario

    for scenario in ("nominal", "realistic", "nominal_seed"):
        sc = dataclasses.replace(load_scenario(scenario).scenario, duration_s=0.01)
        for name in qc.NAMES:
            for compiled in (None, False):
                simulate(sc, qc.make(name, controllers_model(sc)), compiled=compiled,
                         keep="metrics")
