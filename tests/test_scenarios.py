"""Scenario files: the built-ins, the schema checks and what the controllers get to know."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from quadrig_mj import QuadrigError
from quadrig_mj.plant.analytic import LumpedParams
from quadrig_mj.sim.scenarios import (BUILTINS, REFERENCES, builtin_path, controllers_model,
                                     load_file, load_scenario)

GOOD = """\
name = "mine"
duration_s = 2.0
control_period_s = 0.002
motor_lag = true
[initial]
angles_rad = [0.1, -0.2, 0.3]
rates_rad_s = [0.0, 0.5, 0.0]
[plant]
inertia = [1.1, 1.0, 0.9]
b = 0.95
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_builtins_load_with_the_seed_initial_state() -> None:
    for name in BUILTINS:
        if name in REFERENCES:  # reference tracking starts level (docs/references.md)
            spec = load_scenario(name)
            assert spec.scenario.initial_angles_rad == (0.0, 0.0, 0.0)
            assert not spec.scenario.reference.is_zero
            continue
        spec = load_scenario(name)
        assert spec.name == name
        assert spec.scenario.initial_angles_rad == (0.5, 0.3, -0.2)  # seed section 2.5
        assert spec.scenario.initial_rates_rad_s == (0.0, 0.0, 0.0)
        assert spec.controller is None
        # Loading by path gives the same scenario (one source of truth: the file).
        assert load_scenario(builtin_path(name)).scenario == spec.scenario


def test_nominal_plant_is_the_controllers_model() -> None:
    sc = load_scenario("nominal").scenario
    assert sc.perturbation.is_identity
    assert LumpedParams.from_rig(sc.build_rig().params) == controllers_model(sc)


def test_uncertain_plant_is_off_while_the_controllers_keep_the_nominal_model() -> None:
    nom, unc = load_scenario("nominal").scenario, load_scenario("uncertain").scenario
    assert controllers_model(unc) == controllers_model(nom)
    p = unc.perturbation
    assert not p.is_identity
    plant = unc.build_rig().params
    ref = nom.build_rig().params
    # load_rig scales exactly the assembly inertias, Jp, b and d by the file's factors
    # (rel 1e-9: the MJCF edit and the read-back are exact up to rounding).
    for name, k in (("Ix", p.inertia[0]), ("Iy", p.inertia[1]), ("Iz", p.inertia[2]),
                    ("Jp", p.jp), ("b", p.b), ("d", p.d)):
        assert getattr(plant, name) == pytest.approx(k * getattr(ref, name), rel=1e-9)
        assert k != 1.0, f"uncertain scenario leaves {name} exact"


def test_user_file_round_trip(tmp_path: Path) -> None:
    spec = load_file(_write(tmp_path, GOOD))
    sc = spec.scenario
    assert (sc.name, sc.duration_s, sc.control_period_s, sc.motor_lag) == ("mine", 2.0, 0.002,
                                                                           True)
    assert sc.initial_angles_rad == (0.1, -0.2, 0.3)
    assert sc.initial_rates_rad_s == (0.0, 0.5, 0.0)
    assert sc.perturbation.inertia == (1.1, 1.0, 0.9) and sc.perturbation.b == 0.95
    assert sc.perturbation.jp == 1.0 and sc.perturbation.d == 1.0
    assert sc.substeps(0.001) == 2 and sc.control_steps() == 1000


def test_overrides_are_checked_again() -> None:
    spec = load_scenario("nominal").with_overrides(initial_angles_rad=(0.1, 0.2, 0.3),
                                                   duration_s=3.0)
    assert spec.scenario.initial_angles_rad == (0.1, 0.2, 0.3)
    assert spec.scenario.duration_s == 3.0
    with pytest.raises(QuadrigError, match="duration_s = 0.0015 is not a whole multiple of control_period_s"):
        load_scenario("nominal").with_overrides(duration_s=0.0015)


BAD = [
    # (replace this line of GOOD, by this, expected words in the message)
    ("duration_s = 2.0", "durations = 2.0", "unknown key 'durations'"),
    ("duration_s = 2.0", "duration_s = 0.0", "duration_s = 0.0 must be a finite number > 0"),
    ("duration_s = 2.0", "duration_s = -1.0", "duration_s = -1.0 must be"),
    ("duration_s = 2.0", "duration_s = nan", "duration_s = nan must be"),
    ("duration_s = 2.0", "duration_s = inf", "duration_s = inf must be"),
    ("duration_s = 2.0", 'duration_s = "2"', "duration_s = '2' must be"),
    ("duration_s = 2.0", "duration_s = true", "duration_s = True must be"),
    ("control_period_s = 0.002", "control_period_s = 0.0015",
     "control_period_s = 0.0015 is not a whole multiple of the timestep 0.001"),
    ("control_period_s = 0.002", "control_period_s = 0.002\ntimestep_s = 0.0",
     "timestep_s = 0.0 must be"),
    ("motor_lag = true", "motor_lag = 1", "motor_lag = 1 must be true or false"),
    ("angles_rad = [0.1, -0.2, 0.3]", "angles_rad = [0.1, -0.2]",
     "initial.angles_rad = [0.1, -0.2] must be a list of three"),
    ("angles_rad = [0.1, -0.2, 0.3]", "angles_rad = [0.1, nan, 0.3]",
     "initial.angles_rad = [0.1, nan, 0.3]"),
    ("angles_rad = [0.1, -0.2, 0.3]", "angle_rad = [0.1, -0.2, 0.3]",
     "unknown key 'initial.angle_rad'"),
    ("inertia = [1.1, 1.0, 0.9]", "inertia = [1.1, 0.0, 0.9]",
     "plant.inertia = [1.1, 0.0, 0.9] must be a list of three finite numbers > 0"),
    ("b = 0.95", "b = -0.95", "plant.b = -0.95 must be"),
    ("b = 0.95", "kv = 2.0", "unknown key 'plant.kv'"),
    ("[initial]", "initial = 3\n[other]", "unknown key 'other'"),
    ('name = "mine"', 'name = "mine"\nmodel = "nowhere.xml"', "model = 'nowhere.xml'"),
    ('name = "mine"', 'name = "mine"\n[controller]\nname = "no-such-controller"',
     "controller.name = 'no-such-controller': unknown controller"),
    ('name = "mine"', 'name = "mine"\n[controller]\nname = "lqr"\nconfig = { gain = 1.0 }',
     "unknown key 'controller.config.gain' for lqr"),
]


@pytest.mark.parametrize("old,new,words", BAD)
def test_bad_input_is_one_line_naming_key_and_value(tmp_path: Path, old: str, new: str,
                                                    words: str) -> None:
    assert old in GOOD
    text = GOOD.replace(old, new, 1)
    if new.startswith('name = "mine"\n['):  # a new table must come after the others
        text = GOOD + new.removeprefix('name = "mine"\n')
    with pytest.raises(QuadrigError) as e:
        load_file(_write(tmp_path, text))
    msg = str(e.value)
    assert words in msg
    assert "\n" not in msg


def test_not_toml_and_not_a_scenario(tmp_path: Path) -> None:
    with pytest.raises(QuadrigError, match="not valid TOML"):
        load_file(_write(tmp_path, "duration_s = = 2"))
    with pytest.raises(QuadrigError, match="neither a built-in"):
        load_scenario("nominl")
    with pytest.raises(QuadrigError, match="scenario file not found"):
        load_scenario(tmp_path / "absent.toml")


def test_scenario_dataclass_is_frozen() -> None:
    spec = load_scenario("nominal")
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.scenario.duration_s = 1.0  # type: ignore[misc]
