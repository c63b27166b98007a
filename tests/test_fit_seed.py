"""quadrig fit on a rotor-speed rig (the seed's OS4 rig, ``--rig seed``): every segment is
stepped with the rotor law by the compiled control-period kernel
(``quadrig_mj.sim.wholerun.physics_sample``), the logged rotor-speed commands as the motor
commands.

The log is a quadrig run itself: the seed's ``nominal`` scenario under the LQR with a
``[plant]`` perturbation b x 1.1, d x 0.9 (the loop's own perturbation code, not the fit's),
2 s at 1 kHz; the angles are the loop's sensed ones (no encoders; white angle noise of
1e-4 rad, so the intervals are the noise's, not the rollout's 1e-6 modelling error) and the commands the rotor speeds after the board. The fit sees 0-1.5 s; 1.5-2 s
is held out.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import pytest

from quadrig_mj import api
from quadrig_mj.errors import QuadrigError
from quadrig_mj.fit import DEFAULT_PARAMS_ROTOR, core
from quadrig_mj.fit.logs import Log, input_columns
from quadrig_mj.plant.model import Perturbation, load_rig
from quadrig_mj.plant.rigdesc import ANGLE_ROLES, load_rig_folder, read_description
from quadrig_mj.sim.scenarios import builtin_path

SEED = read_description("seed")
B_FACTOR, D_FACTOR = 1.1, 0.9
NOISE_RAD = 1e-4


def make_seed_log() -> Log:
    """The log of the module doc (also docs/fit.md's seed example, as CSV)."""
    with tempfile.TemporaryDirectory() as tmp:
        sc = Path(tmp) / "fit_seed.toml"
        sc.write_text(f'extends = "{builtin_path("nominal")}"\nname = "fit_seed"\n'
                      "duration_s = 3.0\nseed = 1\n"
                      f"[plant]\nb = {B_FACTOR}\nd = {D_FACTOR}\n"
                      f"[hardware]\nangle_noise_std_rad = {NOISE_RAD!r}\n")
        r = api.run(sc, "lqr").result
    n = len(r.omega_cmd)
    order = [SEED.state.index(role) for role in ANGLE_ROLES]
    u = r.omega_cmd if r.omega_out is None else r.omega_out[:n]
    return Log(source="seed nominal, b x 1.1, d x 0.9", t=np.asarray(r.t[:n], dtype=float),
               angles=np.asarray(r.x_sensed[:n, :3][:, order], dtype=float),
               inputs=np.asarray(u, dtype=float),
               input_names=input_columns(SEED.kind, SEED.actuators), reference=None)


@pytest.fixture(scope="module")
def seed_log() -> Log:
    return make_seed_log()


@pytest.fixture(scope="module")
def seed_fit(seed_log: Log) -> core.FitResult:
    return core.fit("seed", seed_log.window(0.0, 1.5), DEFAULT_PARAMS_ROTOR,
                    holdout={"held out": seed_log.window(1.5, 3.0)})


def test_the_seed_fit_recovers_b_and_d_within_their_intervals(seed_fit: core.FitResult
                                                             ) -> None:
    # the truth read back by the loader from the perturbed MJCF (not by the fit's code)
    true = load_rig(SEED.mjcf, perturbation=Perturbation(b=B_FACTOR, d=D_FACTOR)).params
    got = {e.key: e for e in seed_fit.estimates}
    assert set(got) == {"b", "d"}
    for key, value in (("b", true.b), ("d", true.d)):
        e = got[key]
        assert abs(e.value - value) <= e.half_width, (key, e)
        # and the interval says something: the unfitted value (10 % off) is far outside it
        # (d, from the small yaw motion of 2 s, is the weaker: about 2 % here)
        assert abs(e.nominal - value) > 3 * e.half_width, (key, e)


def test_the_seed_fit_predicts_the_held_out_span_better(seed_fit: core.FitResult) -> None:
    # The unfitted rig's error is the 10 % thrust and drag error, the fitted one's the
    # angle noise's (1e-4 rad) in the measured end angle and the state estimate. On the
    # held-out span the loop has settled (the b, d error shows mostly in yaw): measured
    # 2.98e-4 -> 1.19e-4 rad there, 1.21e-2 -> 1.49e-4 rad on the fit span.
    for label, factor in (("fit span", 0.05), ("held out", 0.5)):
        before, after = seed_fit.predictions[label]
        assert after.rms_all_rad < min(factor * before.rms_all_rad, 2 * NOISE_RAD), \
            (label, before.line(), after.line())


def test_the_written_seed_folder_loads_as_a_rig(seed_fit: core.FitResult, tmp_path: Path
                                               ) -> None:
    from quadrig_mj.fit.write import write_fit

    write_fit(seed_fit, tmp_path / "fitted", False, rig_text="seed", log_text="log.csv",
              command="test")
    rig = load_rig_folder(tmp_path / "fitted")
    got = {e.key: e.value for e in seed_fit.estimates}
    # MjSpec.to_xml writes 6 significant digits
    assert rig.params.b == pytest.approx(got["b"], rel=1e-5)
    assert rig.params.d == pytest.approx(got["d"], rel=1e-5)
    assert "| b [N s^2] |" in (tmp_path / "fitted" / "fit.md").read_text()


def test_a_rotor_speed_rig_has_its_own_parameters() -> None:
    assert core.parse_params(None, SEED.kind) == DEFAULT_PARAMS_ROTOR == ("b", "d")
    assert core.parse_params("b,damping", SEED.kind) == ("b", "damping")
    with pytest.raises(QuadrigError, match="'Kf' is not a parameter of a rotor-speed rig"):
        core.parse_params("Kf", SEED.kind)
    with pytest.raises(QuadrigError, match="'d' is not a parameter of a voltage rig"):
        core.parse_params("d", "voltage")
