"""Faults during a run are reported, never silent (issue 5): non-finite values name the quantity, the
step, the time and the particle count; unconverged CG is counted (strict mode stops); fluid leaving
the domain is removed and reported; bad arguments are named errors before any compilation."""

import numpy as np
import pytest

from jaxsph import Params, SimulationError, dam_break, make_grid, simulate
from jaxsph.stability import QUICK_CASES, run_case

SMALL = dict(column=(0.05, 0.1), tank=(0.15, 0.12), dr=0.01, nu=0.0)


def test_nonfinite_names_quantity_step_time_and_count():
    scene = dam_break(**SMALL)
    with pytest.raises(SimulationError) as err:
        simulate(scene, Params(h_ratio=float("nan"), nu=0.0), t_end=0.02, progress=False)
    msg = str(err.value)
    assert "non-finite" in msg and "step 1," in msg and "t = " in msg
    assert "particle(s)" in msg and ("position" in msg or "pressure" in msg)
    import re

    count = int(re.search(r"in (\d+) particle", msg).group(1))
    assert 0 < count <= scene.counts()["total"]
    r = err.value.result
    assert r.completed is False and r.state is not None and len(r.t) >= 1


def test_unconverged_cg_is_reported_and_strict_mode_stops():
    scene = dam_break(**SMALL)
    r = simulate(scene, t_end=0.02, progress=False, maxiter=2)
    assert r.cg_stats()["unconverged_steps"] == r.n_steps > 0
    assert any("CG did not reach tol" in n for n in r.notes)
    assert np.all(r.steps["cg_iterations"] <= 2) and np.all(r.steps["cg_residual"] > 1e-6)
    with pytest.raises(SimulationError, match=r"CG did not converge at step \d+.*2 iterations.*strict"):
        simulate(scene, t_end=0.02, progress=False, maxiter=2, strict=True)


def test_fluid_leaving_the_domain_is_removed_and_reported():
    scene = dam_break(**SMALL)
    g = scene.grid()
    # a grid whose top is below the column's top rows: those particles leave it in the first step
    low = make_grid(g.origin, (g.origin[0] + g.cell * g.shape[0], 0.075), g.cell, scene.dr)
    r = simulate(scene, t_end=0.01, progress=False, grid=low)
    removed = int(np.sum(r.steps["removed"]))
    assert removed > 0 and any("left the domain" in n for n in r.notes)
    assert r.summary()["fluid_removed"] == removed
    assert r.fluid_count[0] - r.fluid_count[-1] == removed


@pytest.mark.parametrize("kw, word", [({"cfl": 0.0}, "cfl"), ({"cfl": 1.0}, "cfl"), ({"t_end": -1.0}, "t_end"),
                                      ({"dt_out": 0.0}, "dt_out")])
def test_bad_run_arguments_are_named_errors(kw, word):
    with pytest.raises(ValueError, match=word):
        simulate(dam_break(**SMALL), progress=False, **{"t_end": 0.02, **kw})


def test_energy_and_mass_series():
    """The fluid's mass is carried exactly and its mechanical energy never grows (the projection only
    removes energy); at t = 0 it is all potential."""
    r = simulate(dam_break(**SMALL), t_end=0.1, progress=False)
    np.testing.assert_array_equal(r.fluid_mass, r.fluid_mass[0])
    assert r.kinetic[0] == 0.0 and r.kinetic[-1] > 0
    e = r.kinetic + r.potential
    assert np.max(e - e[0]) <= 1e-9 * abs(e[0])
    assert r.potential[-1] < r.potential[0]


@pytest.mark.parametrize("name", ["cfl 1.0", "coarse (5 across)", "slow gate 0.1 m/s", "wide shallow (aspect 0.25)"])
def test_quick_stability_cases(name):
    case = next(c for c in QUICK_CASES if c.name == name)
    rec = run_case(case)
    if name == "cfl 1.0":
        assert rec["status"].startswith("error: cfl")
    else:
        assert rec["status"] == "stable", rec["status"]
        assert rec["density_error_max"] < 0.05
