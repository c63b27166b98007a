"""The Quanser 3 DOF Hover rig folder (models/hover): description, read-back, courseware model.

The published numbers below are written here on purpose, once, as the *reference* the rig
folder must reproduce (issue 18; Quanser's 3 DOF Hover user manual and config_hover.m):
the package reads them only from models/hover/hover.xml.
"""

from __future__ import annotations

import fnmatch
import json
import math
import re
import shutil
import string
import tomllib
from pathlib import Path

import control
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
import mujoco
import numpy as np
import pytest

from quadrig_controllers.courseware_lqr import COURSEWARE_Q, COURSEWARE_R, courseware_lqr
from quadrig_mj import resources as qres
from quadrig_mj.errors import QuadrigError
from quadrig_mj.plant.rigdesc import (VoltageRig, builtin_rigs, load_rig_folder,
                                      read_description, rig_folder)
from quadrig_mj.plant.voltage import linear_model

from conftest import REPO

# Published parameters (issue 18 item 2).
M_PROP = 2.85 / 4  # kg, each of four propeller sections
L = 7.75 * 0.0254  # m, pivot to motor
JM = 1.91e-6  # kg m^2, motor rotor
JEQ = JM + M_PROP * L**2
JP = JR = 2 * JEQ
JY = 4 * JEQ
KF, KT = 0.1188, 0.0036  # N/V, N m/V
#: The MJCF's stand-in inertia at the pivot (1e-12 kg m^2 on the yaw and the pitch body,
#: which MuJoCo requires) makes Jy and Jp 1.8e-11 larger than published: the tolerance
#: of comparisons with the published numbers (rounding is 1e-16).
PUBLISHED_RTOL = 1e-10
#: Courseware B rows on (Vf, Vb, Vr, Vl).
YAW_ROW, PITCH_ROW, ROLL_ROW = [-1, -1, 1, 1], [1, -1, 0, 0], [0, 0, 1, -1]


@pytest.fixture(scope="module")
def hover() -> VoltageRig:
    return load_rig_folder("hover")


def courseware_matrices(Kf: float, Kt: float, l: float, Jy: float, Jp: float,
                        Jr: float) -> tuple[np.ndarray, np.ndarray]:
    """Quanser's model as printed: double integrator, B rows Kt/Jy, l Kf/Jp, l Kf/Jr."""
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    B = np.zeros((6, 4))
    B[3], B[4], B[5] = (Kt / Jy * np.array(YAW_ROW), l * Kf / Jp * np.array(PITCH_ROW),
                        l * Kf / Jr * np.array(ROLL_ROW))
    return A, B


def mjcf_linearization(rig: VoltageRig, eps: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time A, B of the compiled MJCF at its keyframe: central differences of
    MuJoCo's forward-dynamics qacc in qpos, qvel and ctrl (state order of the rig).

    ``eps`` [rad, rad/s] balances truncation (eps^2/6 relative for the sine of a gravity
    torque) against rounding (~1e-16 of the N m-sized terms over eps): measured 1.3e-10
    relative at 1e-5, 7e-10 at 1e-6, 1.7e-9 at 1e-4, with the centre of mass 1 cm low."""
    m = rig.model
    d = rig.make_data()
    q0, v0, u0 = d.qpos.copy(), d.qvel.copy(), d.ctrl.copy()

    def qacc(dq=None, dv=None, du=None) -> np.ndarray:
        d.qpos[:], d.qvel[:], d.ctrl[:] = q0, v0, u0
        if dq is not None:
            d.qpos[rig.qpos] += dq
        if dv is not None:
            d.qvel[rig.dof] += dv
        if du is not None:
            d.ctrl[rig.actuator] += du
        mujoco.mj_forward(m, d)
        return d.qacc[rig.dof].copy()

    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    B = np.zeros((6, len(rig.actuator)))
    for i in range(3):
        e = np.eye(3)[i] * eps
        A[3:, i] = (qacc(dq=e) - qacc(dq=-e)) / (2 * eps)
        A[3:, 3 + i] = (qacc(dv=e) - qacc(dv=-e)) / (2 * eps)
    for j in range(B.shape[1]):
        e = np.eye(B.shape[1])[j] * 1.0  # qacc is affine in ctrl: any step is exact
        B[3:, j] = (qacc(du=e) - qacc(du=-e)) / 2.0
    return A, B


def assert_matrix_close(got: np.ndarray, want: np.ndarray, rtol: float) -> None:
    """Every entry within ``rtol`` of its own magnitude, zeros within ``rtol`` of the
    largest entry of its row block (angles' rows are 0/1, accelerations' rows the B scale)."""
    scale = np.abs(want).max(axis=1, keepdims=True)
    tol = rtol * np.maximum(np.abs(want), np.where(want == 0, scale, 0))
    bad = np.abs(got - want) > tol
    assert not bad.any(), f"differ at {np.argwhere(bad).tolist()}:\n{got}\nvs\n{want}"


# ------------------------------------------------------------------------ the rig folder

def test_hover_is_a_builtin_rig_shipped_as_package_data() -> None:
    assert "hover" in builtin_rigs()
    folder = rig_folder("hover")
    assert folder == qres.package_dir("quadrig_models") / "hover"
    patterns = tomllib.loads((REPO / "pyproject.toml").read_text()
                             )["tool"]["setuptools"]["package-data"]["quadrig_models"]
    for p in (REPO / "models" / "hover").rglob("*"):
        if p.is_dir():
            continue
        rel = p.relative_to(REPO / "models").as_posix()
        assert any(fnmatch.fnmatch(rel, pat) for pat in patterns), f"{rel} not package data"
    desc = read_description("hover")
    assert desc.joints == {"yaw": "yaw", "pitch": "pitch", "roll": "roll"}
    assert desc.actuators == ("front", "back", "right", "left")
    assert desc.kind == "voltage" and desc.state == ("yaw", "pitch", "roll")
    assert desc.mjcf == folder / "hover.xml"


def test_parameters_read_back_equal_the_published_ones(hover: VoltageRig) -> None:
    p, m = hover.params, hover.model
    assert p.Kf == KF and p.Kt == KT  # gear values as written
    assert p.arm_m == pytest.approx(L, rel=1e-15)
    np.testing.assert_allclose(p.inertia, [JY, JP, JR], rtol=PUBLISHED_RTOL)
    # The sections carry the published masses and rotor inertia (Jeq = Jm + m_prop l^2).
    for name in ("front", "back", "right", "left"):
        b = m.site_bodyid[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, name)]
        assert m.body_mass[b] == pytest.approx(M_PROP, rel=1e-15)
        assert m.body_inertia[b][2] == pytest.approx(JM, rel=1e-15)
    assert p.moving_mass_kg == pytest.approx(2.85, rel=1e-8)  # + 2 x 1e-9 kg stand-ins
    np.testing.assert_array_equal(np.array(p.lever_m) / L,
                                  [[0, 0, 0, 0], PITCH_ROW, ROLL_ROW])
    np.testing.assert_array_equal(p.spin, [YAW_ROW, [0] * 4, [0] * 4])
    assert (p.v_min, p.v_max) == (-24.0, 24.0)
    assert p.counts_per_rev == (8192, 8192, 8192) and p.encoder_sign == (-1, 1, 1)
    # The stated assumptions at their defaults (docs/rigs.md).
    assert p.com_below_pivot_m == 0 and p.gravity_stiffness == (0, 0, 0)
    assert p.damping == (0, 0, 0) and p.frictionloss == (0, 0, 0)
    assert p.ranges[0] is None
    assert p.ranges[1] == p.ranges[2] == pytest.approx((-math.radians(40), math.radians(40)))


def test_linearization_of_the_mjcf_is_the_courseware_model(hover: VoltageRig) -> None:
    A, B = mjcf_linearization(hover)
    p = hover.params
    # From the read-back parameters: equal to rounding (the FD is exact here: qacc is
    # affine in ctrl, and at level with no offset or damping flat in qpos and qvel).
    Ac, Bc = courseware_matrices(p.Kf, p.Kt, p.arm_m, *p.inertia)
    assert_matrix_close(A, Ac, 1e-9)
    assert_matrix_close(B, Bc, 1e-9)
    # ... which is linear_model(), and the published model up to the stand-ins.
    Al, Bl = linear_model(p)
    assert_matrix_close(Al, Ac, 1e-12)
    assert_matrix_close(Bl, Bc, 1e-12)
    Ap, Bp = courseware_matrices(KF, KT, L, JY, JP, JR)
    assert_matrix_close(B, Bp, PUBLISHED_RTOL)
    assert_matrix_close(A, Ap, 1e-9)


def test_linear_model_carries_the_stated_assumptions_when_set() -> None:
    # Centre of mass 1 cm below the pivot and viscous damping on all three joints: the
    # read-back and linear_model() follow the MJCF (gravity stiffness, damping, inertia).
    def edit(spec: mujoco.MjSpec) -> None:
        spec.body("assembly").pos = [0.0, 0.0, -0.01]
        for name, c in (("yaw", 0.01), ("pitch", 0.02), ("roll", 0.03)):
            spec.joint(name).damping = [c, 0.0, 0.0]  # linear term

    rig = load_rig_folder("hover", edit=edit)
    p = rig.params
    # The 2 x 1e-9 kg stand-ins at the pivot raise the centre of mass by 7e-10 of h.
    assert p.com_below_pivot_m == pytest.approx(0.01, rel=1e-8)
    assert p.damping == (0.01, 0.02, 0.03)
    mgh = 2.85 * 9.81 * 0.01
    np.testing.assert_allclose(p.gravity_stiffness, [0, mgh, mgh], rtol=1e-8, atol=1e-15)
    np.testing.assert_allclose(p.inertia[1:], [JP + 2.85 * 0.01**2] * 2, rtol=PUBLISHED_RTOL)
    A, B = mjcf_linearization(rig)
    Al, Bl = linear_model(p)
    # Central differences in qpos of the gravity torque: 1.3e-10 relative (measured).
    assert_matrix_close(A, Al, 1e-9)
    assert_matrix_close(B, Bl, 1e-9)
    assert A[4, 1] == pytest.approx(-mgh / p.inertia[1], rel=1e-9)


def test_with_gravity_off_a_low_centre_of_mass_exerts_no_torque() -> None:
    def edit(spec: mujoco.MjSpec) -> None:
        spec.body("assembly").pos = [0.0, 0.0, -0.01]
        spec.option.gravity = [0.0, 0.0, 0.0]

    rig = load_rig_folder("hover", edit=edit)
    p = rig.params
    assert p.gravity_m_s2 == 0 and p.gravity_stiffness == (0, 0, 0)
    assert p.com_below_pivot_m == pytest.approx(0.01, rel=1e-8)  # measured along world z
    A, _ = mjcf_linearization(rig)
    assert_matrix_close(A, linear_model(p)[0], 1e-9)


# ------------------------------------------------------------------------ open loop

@pytest.mark.parametrize("volts", [(1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 3.0),
                                   (5.0, 2.0, 7.0, 1.0), (-24.0, 24.0, 12.0, -6.0)])
def test_open_loop_accelerations_at_level_are_kf_kt_l_j(hover: VoltageRig, volts) -> None:
    Vf, Vb, Vr, Vl = volts
    want = [KT * (-Vf - Vb + Vr + Vl) / JY, L * KF * (Vf - Vb) / JP, L * KF * (Vr - Vl) / JR]
    d = hover.make_data()
    d.ctrl[hover.actuator] = volts
    mujoco.mj_forward(hover.model, d)
    np.testing.assert_allclose(d.qacc[hover.dof], want, rtol=PUBLISHED_RTOL, atol=0)


def test_constant_yaw_voltages_integrate_as_a_double_integrator(hover: VoltageRig) -> None:
    # Right and left motors 2 V above front and back: a pure yaw torque 4 Kt V. With
    # implicitfast and no damping the step is semi-implicit Euler, so after N steps
    # yaw = a h^2 N (N + 1) / 2 and the rate a h N exactly (to rounding).
    m, d = hover.model, hover.make_data()
    d.ctrl[hover.actuator] = [3.0, 3.0, 5.0, 5.0]
    n, h = 200, m.opt.timestep
    for _ in range(n):
        mujoco.mj_step(m, d)
    a = KT * 4.0 / JY
    x = hover.state(d)
    assert x[0] == pytest.approx(a * h * h * n * (n + 1) / 2, rel=1e-9)
    assert x[3] == pytest.approx(a * h * n, rel=1e-9)
    assert np.abs(x[[1, 2, 4, 5]]).max() < 1e-12


def test_full_voltage_into_the_stops_steps_without_warnings(hover: VoltageRig) -> None:
    m, d = hover.model, hover.make_data()
    d.ctrl[hover.actuator] = [24.0, -24.0, 24.0, -24.0]  # pitch and roll up, into the stops
    stop, peak = math.radians(40), 0.0
    for _ in range(2000):
        mujoco.mj_step(m, d)
        peak = max(peak, d.qpos[hover.qpos[1]], d.qpos[hover.qpos[2]])
    assert all(w.number == 0 for w in d.warning)
    x = hover.state(d)
    # Soft stops (default solref 0.02 s): measured 2.8 deg past the stop on impact at full
    # voltage and 0.02 deg of steady penetration after 2 s; bounds with margin.
    assert peak < stop + math.radians(4)
    assert stop < x[1] < stop + math.radians(0.1) and stop < x[2] < stop + math.radians(0.1)


# ------------------------------------------------------------------------ courseware LQR

def test_courseware_lqr_poles_are_the_printed_ones(hover: VoltageRig) -> None:
    design = courseware_lqr(hover.params)
    printed = np.array([-26.45, -26.45, -4.24, -4.24, -2.70 - 2.70j, -2.70 + 2.70j])
    np.testing.assert_array_equal(np.round(design.poles, 2), printed)
    # python-control's lqr on the same model: same gain and poles.
    K, _, E = control.lqr(design.A, design.B, np.diag(COURSEWARE_Q),
                          COURSEWARE_R * np.eye(4))
    np.testing.assert_allclose(design.K, K, rtol=1e-8, atol=1e-8 * np.abs(K).max())
    E = np.asarray(E)
    np.testing.assert_allclose(np.sort_complex(design.poles), np.sort_complex(E), rtol=1e-8)


def test_courseware_lqr_on_the_mjcf_costs_what_riccati_predicts(hover: VoltageRig) -> None:
    # Closed loop on the compiled MJCF, u = -K x every physics step, from a small tilt:
    # the measured cost int (x'Qx + u'Ru) dt equals x0' P x0 (dm_control's LQR check).
    # Measured: 3e-5 relative, of which 2.8e-5 is the 1 ms zero-order hold (the same for
    # any amplitude) and the rest the MJCF's nonlinearity (it grows with the amplitude:
    # 2e-3 at 100 times this tilt); 1e-4 bounds it.
    design = courseware_lqr(hover.params)
    m, d = hover.model, hover.make_data()
    x0 = np.radians([0.01, 0.005, -0.005, 0.0, 0.0, 0.0])
    d.qpos[hover.qpos] = x0[:3]
    Q, R = np.diag(COURSEWARE_Q), COURSEWARE_R * np.eye(4)
    cost, dt = 0.0, m.opt.timestep
    for _ in range(int(5.0 / dt)):
        x = hover.state(d)
        u = -design.K @ x
        d.ctrl[hover.actuator] = u
        cost += (x @ Q @ x + u @ R @ u) * dt
        mujoco.mj_step(m, d)
    assert cost == pytest.approx(x0 @ design.P @ x0, rel=1e-4)
    # Regulated: the slowest mode (-2.7 +- 2.7j) is down to e^-13.5 = 1.4e-6 after 5 s;
    # measured 6e-6 of the initial tilt (in the yaw rate).
    assert np.abs(hover.state(d)).max() < 1e-4 * np.abs(x0).max()


def test_courseware_lqr_refuses_bad_weights(hover: VoltageRig) -> None:
    with pytest.raises(QuadrigError, match=r"q = \[1.0, 2.0\]"):
        courseware_lqr(hover.params, q=(1.0, 2.0))
    with pytest.raises(QuadrigError, match="r = 0"):
        courseware_lqr(hover.params, r=0)
    with pytest.raises(QuadrigError, match="q = .*nan"):
        courseware_lqr(hover.params, q=(1, 1, 1, 1, 1, float("nan")))


# ------------------------------------------------------------------------ bad descriptions

def _copy_hover(tmp_path: Path) -> Path:
    folder = tmp_path / "rig"
    shutil.copytree(REPO / "models" / "hover", folder)
    return folder


@pytest.mark.parametrize("file, old, new, message", [
    ("rig.toml", 'kind = "voltage"', 'kind = "thrust"', "input.kind = 'thrust'"),
    ("rig.toml", 'yaw = "yaw"', 'yaw = "spin"', "no joint 'spin'"),
    ("rig.toml", 'pitch = "pitch"', 'pitch = "yaw"', "joints names 'yaw' twice"),
    ("rig.toml", 'roll = "roll"', 'rol = "roll"', "unknown key 'joints.rol'"),
    ("rig.toml", '"front", "back"', '"front", "rear"', "no actuator 'rear'"),
    ("rig.toml", 'counts_per_rev = 8192, sign = -1', 'counts_per_rev = 0, sign = -1',
     "encoders.yaw.counts_per_rev = 0"),
    ("rig.toml", 'counts_per_rev = 8192, sign = -1', 'counts_per_rev = 8192, sign = 2',
     "encoders.yaw.sign = 2"),
    ("rig.toml", 'sensor = "enc_pitch"', 'sensor = "rate_pitch"',
     "sensor 'rate_pitch' (pitch) must be"),
    ("rig.toml", 'state = ["yaw", "pitch", "roll"]', 'state = ["yaw", "pitch"]',
     "model.state"),
    ("rig.toml", 'keyframe = "level"', 'keyframe = "hover"', "no keyframe 'hover'"),
    ("rig.toml", 'mjcf = "hover.xml"', 'mjcf = "missing.xml"',
     "mjcf = 'missing.xml': file not found"),
    ("rig.toml", 'name = "hover"', 'name = "Hover Rig"', "name = 'Hover Rig'"),
    ("rig.toml", '[model]', '[model]\nextra = 1', "unknown key 'model.extra'"),
    ("rig.toml", '[joints]', '[joints', "not valid TOML"),
    ("hover.xml", 'gear="0 0 0.1188 0 0 0.0036"', 'gear="0 0 0.1 0 0 0.0036"',
     "thrust gear Kf differs"),
    ("hover.xml", 'class="ccw" site="front"/>',
     'class="ccw" site="front" gear="0.1 0 0.1188 0 0 -0.0036"/>',
     "actuator 'front' gear [0.1, 0.0, 0.1188"),
    ("hover.xml", 'pos="0 0.19685 0"', 'pos="0 0.2 0"', "pivot-to-motor distance differs"),
    ("hover.xml", '<inertial pos="0 0 0" mass="0.7125"',
     '<inertial pos="0.01 0 0" mass="0.7125"', "the moving centre of mass"),
    ("hover.xml", '<inertial pos="0 0 0" mass="0.7125"',
     '<inertial pos="0 0 0.01" mass="0.7125"', "must be diagonal in the angle joints"),
    ("hover.xml", '<joint name="roll" class="pivot"',
     '<joint name="roll" class="pivot" stiffness="1"', "joint 'roll' (roll) has a spring"),
    ("hover.xml", 'range="-40 40"/>\n        <inertial',
     'range="-40 40"/>\n        <joint name="extra"/>\n        <inertial',
     "exactly the three angle joints"),
    ("hover.xml", 'ctrl="0 0 0 0"', 'ctrl="2 2 2 2"', "keyframe 'level' must be at rest"),
    ("hover.xml", '<motor name="left" class="cw" site="left"/>',
     '<motor name="left" class="cw" site="left"/><motor name="spare" site="left"/>',
     "the model has 5 actuators"),
    ("hover.xml", '<mujoco model', '<mujoco model="x"><bad/></mujoco><mujoco model',
     "cannot compile"),
])
def test_a_bad_rig_folder_is_a_one_line_error_naming_it(tmp_path: Path, file: str, old: str,
                                                        new: str, message: str) -> None:
    folder = _copy_hover(tmp_path)
    text = (folder / file).read_text()
    assert old in text
    (folder / file).write_text(text.replace(old, new, 1))
    with pytest.raises(QuadrigError, match=re.escape(message)) as e:
        load_rig_folder(folder)
    assert "\n" not in str(e.value)


def _toml(v) -> str:
    """A TOML value (inline tables and arrays; JSON string escapes are TOML's)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {_toml(x)}" for k, x in v.items()) + "}"


def _leaves(t: dict, path: tuple = ()) -> list[tuple]:
    out = []
    for k, v in t.items():
        out.extend(_leaves(v, path + (k,)) if isinstance(v, dict) else [path + (k,)])
    return out


HOVER_TOML = tomllib.loads((REPO / "models" / "hover" / "rig.toml").read_text())
SCALARS = (st.integers(-10**6, 10**6) | st.floats(allow_nan=False, allow_infinity=False)
           | st.booleans() | st.text(string.printable, max_size=12) | st.sampled_from(
               ["yaw", "pitch", "roll", "front", "enc_yaw", "voltage", "level", "hover.xml"]))
VALUES = st.recursive(SCALARS, lambda c: st.lists(c, max_size=4)
                      | st.dictionaries(st.sampled_from(["sensor", "sign", "x"]), c, max_size=3),
                      max_leaves=6)


@settings(derandomize=True, database=None, deadline=None, max_examples=60,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(leaf=st.sampled_from(_leaves(HOVER_TOML)), value=VALUES)
def test_any_value_anywhere_loads_or_is_a_one_line_error(tmp_path: Path, leaf: tuple,
                                                         value) -> None:
    data = json.loads(json.dumps(HOVER_TOML))  # a deep copy
    t = data
    for k in leaf[:-1]:
        t = t[k]
    t[leaf[-1]] = value
    folder = tmp_path / "fuzz"
    if not folder.exists():
        shutil.copytree(REPO / "models" / "hover", folder)
    (folder / "rig.toml").write_text("\n".join(f"{k} = {_toml(v)}" for k, v in data.items()))
    try:
        load_rig_folder(folder)
    except QuadrigError as e:
        assert "\n" not in str(e)


def test_an_unknown_rig_names_the_builtins(tmp_path: Path) -> None:
    with pytest.raises(QuadrigError, match=r"unknown rig 'nowhere'.*hover"):
        load_rig_folder("nowhere")
    folder = _copy_hover(tmp_path)
    assert load_rig_folder(folder / "rig.toml").params.Kf == KF  # the file itself works too


def test_an_oversized_or_non_utf8_rig_description_is_one_line(tmp_path) -> None:
    import shutil

    from quadrig_mj.errors import QuadrigError
    from quadrig_mj.limits import MAX_RIG_DESCRIPTION_BYTES
    from quadrig_mj.plant.rigdesc import load_rig_folder
    from conftest import REPO

    folder = tmp_path / "r"
    shutil.copytree(REPO / "models" / "hover", folder)
    (folder / "rig.toml").write_bytes(b"name = \"\xff\"\n")
    with pytest.raises(QuadrigError, match=r"^rig .*rig\.toml is not UTF-8 \(invalid start byte"):
        load_rig_folder(folder)
    (folder / "rig.toml").write_bytes(b"#" * (MAX_RIG_DESCRIPTION_BYTES + 1))
    with pytest.raises(QuadrigError, match=rf"is longer than the limit of "
                                           rf"{MAX_RIG_DESCRIPTION_BYTES} bytes"):
        load_rig_folder(folder)
