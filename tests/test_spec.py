"""The spec loader validates every field and names it in the error."""

import tomllib
from pathlib import Path

import pytest

from arssmc.core.errors import SpecError
from arssmc.core.spec import load_spec, parse_spec

PAPER = Path(__file__).resolve().parents[1] / "profiles" / "paper.toml"


def paper_doc() -> dict:
    return tomllib.loads(PAPER.read_text())


def test_paper_profile_loads_table1_and_both_gain_sets():
    spec = load_spec(PAPER)
    assert spec.robot.mass_kg == 6.0 and spec.robot.lever_m == pytest.approx(0.29)
    assert spec.robot.alpha_n_per_v == 0.087 and spec.robot.beta_kg_per_s == 11.4
    g1 = spec.controller.gains_for("arssmc", "I")
    g2 = spec.controller.gains_for("arssmc", "II")
    assert g1.kp == (121.4, 134.7, 56.0) and g1.delta == (0.1, 0.1, 0.1)
    assert g2.kp == (142.6, 167.8, 136.7) and g2.delta == (0.08, 0.08, 0.08)
    assert spec.controller.plant_substeps == 4
    assert len(spec.sha256) == 64


def test_same_file_same_hash_and_spec():
    assert load_spec(PAPER) == load_spec(PAPER)


@pytest.mark.parametrize(
    "mutate, field, expected",
    [
        (lambda d: d["robot"].update(mass_kg=-6.0), "robot.mass_kg", "> 0"),
        (lambda d: d["controller"]["arssmc"].update(delta=0.0), "controller.arssmc.delta[0]", "> 0"),
        (lambda d: d["controller"].update(kind="lqr"), "controller.kind", "arssmc, arsmc, pid"),
        (lambda d: d["controller"].update(plant_rate_hz=3000.0), "controller.plant_rate_hz", "whole multiple"),
        (lambda d: d["controller"]["arssmc"].update(kp=[1.0, 2.0]), "controller.arssmc.kp", "3 numbers"),
        (lambda d: d["controller"]["arssmc"].pop("gamma"), "controller.arssmc.gamma", "missing"),
        (lambda d: d["robot"].update(mass="6"), "robot.mass", "unknown field"),
        (lambda d: d["controller"].update(failsafe_periods=0), "controller.failsafe_periods", ">= 1"),
        (lambda d: d["board"]["wheels"].pop(), "board.wheels", "expected 4"),
        (lambda d: d["board"]["wheels"][1].update(dir="x"), "board.wheels[1].dir", "pin number"),
        (lambda d: d["motor"].update(gear_ratio=30.0), "motor", "not both"),
        (lambda d: d["controller"].update(estimator_cutoff_hz=1500.0), "controller.estimator_cutoff_hz", "rate_hz/2"),
        (lambda d: d["controller"]["arssmc"].update(sigma_max=0.0), "controller.arssmc.sigma_max[0]", "> 0"),
        (lambda d: d["controller"]["arssmc"].update(error_max=[1.0, -1.0, 1.0]), "controller.arssmc.error_max[1]",
         "> 0"),
        (lambda d: d["controller"]["arssmc"].update(leakage=float("inf")), "controller.arssmc.leakage[0]", "finite"),
        (lambda d: d["controller"]["arssmc"].update(lambda_min=-0.5), "controller.arssmc.lambda_min[0]", ">= 0"),
        (lambda d: d["controller"]["arssmc"].update(lambda_min=[0.0, 0.0, 0.2]), "controller.arssmc.lambda_min[2]",
         "lambda_min <= lambda0 <= lambda_max"),
        (lambda d: d["controller"]["arsmc"].update(integral_max=0.0), "controller.arsmc.integral_max[0]", "> 0"),
        (lambda d: d["controller"]["pid"].update(sigma_max=1.0), "controller.pid.sigma_max", "unknown field"),
    ],
)
def test_invalid_field_raises_spec_error_naming_it(mutate, field, expected):
    doc = paper_doc()
    mutate(doc)
    with pytest.raises(SpecError) as err:
        parse_spec(doc)
    assert err.value.field == field
    assert expected in str(err.value)


def test_motor_constants_give_alpha_beta_of_eqs_14_15():
    doc = paper_doc()
    doc["motor"] = {"torque_const_nm_per_a": 0.25, "back_emf_v_s_per_rad": 0.35,
                    "gear_ratio": 1.0, "armature_ohm": 2.0}
    robot = parse_spec(doc).robot
    assert robot.alpha_n_per_v == pytest.approx(0.25 / (0.05 * 2.0))
    assert robot.beta_kg_per_s == pytest.approx(0.25 * 0.35 / (0.05**2 * 2.0))


def test_with_rate_keeps_plant_steps_whole():
    spec = load_spec(PAPER).with_rate(200.0)
    assert spec.controller.rate_hz == 200.0
    assert spec.controller.plant_rate_hz / spec.controller.rate_hz == spec.controller.plant_substeps


def test_unreadable_and_invalid_toml_name_the_file(tmp_path):
    with pytest.raises(SpecError, match="cannot read"):
        load_spec(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot\n")
    with pytest.raises(SpecError, match="not valid TOML"):
        load_spec(bad)


def test_bounds_default_to_the_paper_law_and_parse_when_given():
    spec = load_spec(PAPER)
    g = spec.controller.gains_for("arssmc", "I")
    assert g.lambda_min == (0.0, 0.0, 0.0) and g.leakage == (0.0, 0.0, 0.0)
    assert all(v == float("inf") for v in g.sigma_max + g.error_max)
    doc = paper_doc()
    doc["controller"]["arssmc"].update(sigma_max=[1.0, 2.0, 3.0], error_max=0.1, leakage=0.5, lambda_max=10.0)
    g = parse_spec(doc).controller.gains_for("arssmc", "I")
    assert g.sigma_max == (1.0, 2.0, 3.0) and g.error_max == (0.1,) * 3 and g.leakage == (0.5,) * 3
