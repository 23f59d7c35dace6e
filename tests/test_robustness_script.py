"""scripts/robustness.py: the model-error classes are what its docstring says, and a cell
runs every method over every link on one plant."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def rob():
    spec = importlib.util.spec_from_file_location("robustness", ROOT / "scripts" / "robustness.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["robustness"] = mod
    spec.loader.exec_module(mod)
    return mod


def _model(path: str) -> mujoco.MjModel:
    from telerecon.robot import resolve_mjcf

    return mujoco.MjModel.from_xml_path(str(resolve_mjcf(path)))


def test_the_error_classes_change_only_what_they_name(rob, tmp_path):
    models = rob.make_models(tmp_path)
    arm7, two = _model("arm7.xml"), _model("two_link_arm.xml")
    pay, fric, full = (_model(models["arm7", k]) for k in ("payload", "friction", "all"))
    moving = arm7.body_mass[1:].sum()
    assert math.isclose(pay.body_mass[1:].sum() - moving, 0.35) and 0.05 < 0.35 / moving < 0.15
    np.testing.assert_array_equal(pay.dof_damping, arm7.dof_damping)
    np.testing.assert_array_equal(pay.dof_armature, arm7.dof_armature)
    assert math.isclose(fric.body_mass[1:].sum(), moving)  # no payload
    assert (fric.dof_damping > 0).all() and (fric.dof_frictionloss > 0).all()
    assert not np.array_equal(fric.dof_armature, arm7.dof_armature)
    assert math.isclose(full.body_mass[1:].sum() - moving, 0.35)
    assert (full.dof_frictionloss > 0).all()
    p2 = _model(models["two_link", "payload"])
    assert math.isclose(p2.body_mass[1:].sum() - two.body_mass[1:].sum(), 0.15)
    assert not p2.dof_frictionloss.any()
    a2 = _model(models["two_link", "all"])
    assert (a2.dof_frictionloss > 0).all() and math.isclose(a2.body_mass[2], 0.65)
    for arm in ("two_link", "arm7"):
        assert rob.cell_overrides(arm, "mass", models) == {"nominal.mass_scale": 0.8}
        assert set(rob.cell_overrides(arm, "sensor", models)) == set(rob.SENSOR)
        allk = rob.cell_overrides(arm, "all", models)
        assert allk["nominal.mass_scale"] == 0.8 and allk["robot.mjcf"] == models[arm, "all"]


def test_a_cell_runs_every_method_on_every_link(rob, tmp_path, monkeypatch):
    models = rob.make_models(tmp_path)
    preset, base = rob.ARMS["two_link"]
    monkeypatch.setitem(rob.ARMS, "two_link", (preset, {**base, "sim.T": 3.0,
                                                        "channel.delay": 0.5}))
    rows = rob.run_cell(("two_link", "all", 0, models))
    assert len(rows) == len(rob.LINKS) * len(rob.METHODS)
    assert {r["link"] for r in rows} == set(rob.LINKS)
    twin = {r["link"]: r["ise_q"] for r in rows if r["method"] == "twin"}
    assert all(math.isfinite(v) and v > 0 for v in twin.values())
    assert len(set(twin.values())) == len(twin)  # the links differ
    order, table = rob.summarize(rows)
    rob.write_markdown(tmp_path / "r.md", order, table, 1)
    text = (tmp_path / "r.md").read_text()
    assert text.count("| two_link | all |") == len(rob.LINKS)
    assert "adaptive ≤ twin in" in text
