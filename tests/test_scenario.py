"""F_ex and xi windows of the paper (exact at their open/closed ends), none and custom kinds."""

import math
from pathlib import Path

import pytest

import arssmc
from arssmc.core.errors import SpecError
from arssmc.core.scenario import Disturbances
from arssmc.core.spec import Disturbance, XiTerm, load_spec

PAPER = Path(arssmc.__file__).parent / "profiles" / "paper.toml"
EPS = 1e-9


@pytest.fixture(scope="module")
def disturbance():
    return load_spec(PAPER).experiment.disturbance


def test_f_ex_window_open_start_closed_end(disturbance):
    for traj in ("I", "II"):
        d = Disturbances(disturbance, traj)
        assert d.f_ex(7.0) == 0.0 and d.f_ex(7.0 + EPS) == 1.5
        assert d.f_ex(10.0) == 1.5 and d.f_ex(10.0 + EPS) == 0.0
        assert d.psi_rad == 0.0 and d.lever_m == 0.0


@pytest.mark.parametrize("traj, pulse, t2, t3", [("I", (20.0, 26.0), 40.0, 60.0),
                                                  ("II", (41.2, 47.4), 50.0, 60.0)])
def test_paper_xi_windows(disturbance, traj, pulse, t2, t3):
    d = Disturbances(disturbance, traj)
    a, b = pulse
    assert d.xi(a)[0] == 0.0 and d.xi(a + EPS)[0] == 0.5  # open start
    assert d.xi(b)[0] == 0.5 and d.xi(b + EPS)[0] == 0.0  # closed end
    assert d.xi(t2 - EPS)[1] == 0.0
    assert d.xi(t2)[1] == pytest.approx(0.5 * math.sin(2 * t2))  # "for t >= 40": closed start
    assert d.xi(t2 + 123.4)[1] == pytest.approx(0.5 * math.sin(2 * (t2 + 123.4)))
    assert d.xi(t3 - EPS)[2] == 0.0
    assert d.xi(t3)[2] == pytest.approx(0.5 * math.sin(2 * t3))
    assert d.xi(5.0) == (0.0, 0.0, 0.0)
    if traj == "I":
        assert d.xi(23.0) == (0.5, 0.0, 0.0)


def test_none_is_zero(disturbance):
    import dataclasses

    d = Disturbances(dataclasses.replace(disturbance, kind="none"), "I")
    for t in (0.0, 8.0, 21.0, 45.0, 61.0, 100.0):
        assert d.f_ex(t) == 0.0 and d.xi(t) == (0.0, 0.0, 0.0)
    assert Disturbances.none().xi(23.0) == (0.0, 0.0, 0.0)


def test_custom_terms():
    terms = (XiTerm(1, "step", -0.25, 0.0, 1.0, 2.0), XiTerm(1, "sine", 0.5, 3.0, 0.0, math.inf),
             XiTerm(2, "sine", 1.0, 1.0, 5.0, 6.0))
    d = Disturbances(Disturbance("custom", 2.0, 3.0, 4.0, 0.3, 0.05, terms), "my-path")
    assert d.f_ex(3.5) == 2.0 and d.f_ex(3.0) == 0.0
    assert d.psi_rad == 0.3 and d.lever_m == 0.05
    assert d.xi(1.5)[1] == pytest.approx(-0.25 + 0.5 * math.sin(4.5))
    assert d.xi(1.0)[1] == pytest.approx(0.5 * math.sin(3.0))  # step's start is open
    assert d.xi(0.0)[1] == 0.0  # custom sine window (0, inf) is open at 0
    assert d.xi(6.0)[2] == pytest.approx(math.sin(6.0)) and d.xi(6.0 + EPS)[2] == 0.0


def test_paper_kind_on_another_trajectory_injects_nothing_and_says_so(disturbance):
    d = Disturbances(disturbance, "square")
    for t in (0.0, 8.0, 21.0, 45.0, 61.0, 100.0):
        assert d.f_ex(t) == 0.0 and d.xi(t) == (0.0, 0.0, 0.0)
    assert "I and II only" in d.note and "'square'" in d.note
    assert Disturbances(disturbance, "I").note == ""


def test_custom_injects_exactly_what_it_declares(tmp_path):
    text = PAPER.read_text()
    start = text.index("[experiment.disturbance]")
    end = text.index("\n[", start + 1)
    custom = ('[experiment.disturbance]\nkind = "custom"\n'
              '[[experiment.disturbance.xi]]\naxis = 1\nshape = "step"\namplitude = 0.2\n'
              'start_s = 1.0\nend_s = 2.0\n')
    path = tmp_path / "custom.toml"
    path.write_text(text[:start] + custom + text[end:])
    d = Disturbances(load_spec(path).experiment.disturbance, "my-path")
    assert all(d.f_ex(t) == 0.0 for t in (7.5, 8.0, 9.9))  # no F_ex it did not declare
    assert d.xi(1.5) == (0.0, 0.2, 0.0) and d.xi(2.5) == (0.0, 0.0, 0.0)


def test_disturbance_none_switch(disturbance):
    spec = load_spec(PAPER)
    off = spec.with_disturbance("none")
    assert off.sha256 == spec.sha256 and spec.with_disturbance("spec") is spec
    d = Disturbances(off.experiment.disturbance, "I")
    assert d.f_ex(8.0) == 0.0 and d.xi(23.0) == (0.0, 0.0, 0.0)
    with pytest.raises(SpecError, match=r"^--disturbance: expected none or spec"):
        spec.with_disturbance("some")
