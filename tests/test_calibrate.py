"""Calibration (float64): the low-passed gradient against finite differences on a short run, the fit's record,
the baseline's sampling, and a fit's result applied by ``jaxsph run --params``."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph.calibrate import PARAMETERS, calibrate, gradient_check, latin_hypercube, objective, swept_losses
from jaxsph.cli import main

FIT = ("gate_speed", "nu", "kernel_weight")


@pytest.fixture(scope="module")
def short():
    """Case 1 at dr = 0.016 to 0.05 s (72 steps) behind a gate, low-passed after every frame."""
    return objective(0.016, 0.05, FIT + ("h_ratio",))


def test_low_pass_leaves_the_run_unchanged(short):
    """The low-passed model runs the same trajectory as the exact one: equal losses, bit for bit. Catches a filter
    that changes the value (a forward smoothing, or ``v + S v - S v`` rounding)."""
    exact = dataclasses.replace(short, model=dataclasses.replace(short.model, filter_every=0))
    u = jnp.asarray([0.6, 0.25, 0.5, 0.33])
    assert float(jax.jit(lambda u: short(u)[0])(u)) == float(jax.jit(lambda u: exact(u)[0])(u))


def _central(loss, u0, step):
    return np.asarray(gradient_check(loss, np.ones(len(u0)), u0, step)["fd"])


def test_gradients_on_a_short_run_against_finite_differences(short):
    """On a short run (72 steps): the exact gradient of the fit's loss in the four box coordinates equals central
    differences of step 1e-5 to 1 % per component (measured 3e-8 on the gate speed; a step of 1e-4 crosses a switch of
    the run there, 2.3 %); the low-passed gradient, which the fit uses, points
    the way of the run's response: cosine >= 0.97 with differences of step 0.05 and >= 0.85 with the exact gradient
    (measured 0.989 and 0.880: the filter lowers the h_ratio component to a third). Catches a parameter whose derivative is lost (the gate's traced speed), a filter whose
    smoothing weights carry h_ratio's derivative, or a wrong sign."""
    exact = dataclasses.replace(short, model=dataclasses.replace(short.model, filter_every=0))
    u0 = np.array([0.6, 0.25, 0.5, 0.33])
    loss = jax.jit(lambda u: exact(u)[0])
    g_exact = np.asarray(jax.jit(jax.grad(lambda u: exact(u)[0]))(jnp.asarray(u0)))
    g = np.asarray(jax.jit(jax.grad(lambda u: short(u)[0]))(jnp.asarray(u0)))
    small, large = _central(loss, u0, 1e-5), _central(loss, u0, 0.05)
    np.testing.assert_allclose(g_exact, small, rtol=0.01)

    def cos(a, b):
        return a @ b / (np.linalg.norm(a) * np.linalg.norm(b))

    assert cos(g, small) >= 0.85 and cos(g, large) >= 0.97, (g, small, large)


def test_latin_hypercube_has_one_point_in_each_slice():
    """Every axis of a Latin hypercube has exactly one point in each of its ``n`` slices. Catches a plain random
    sample (clusters) or points outside the box."""
    pts = latin_hypercube(17, 3, seed=4)
    assert pts.shape == (17, 3) and np.all((pts >= 0) & (pts < 1))
    for k in range(3):
        assert sorted(np.floor(pts[:, k] * 17).astype(int)) == list(range(17))


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A two-step fit of three parameters on case 1 at dr = 0.016 to 0.05 s, with its baseline."""
    out = calibrate(dr=0.016, t_end=0.05, fit=FIT, steps=2, baseline=True, transfer=False, progress=lambda m: None)
    path = tmp_path_factory.mktemp("fit") / "calibration.json"
    path.write_text(json.dumps(out))
    return out, path


@pytest.mark.slow
def test_calibration_record_has_every_key(fitted):
    """The record names the fit, its history, best, cost, gradient check and a baseline at equal cost; every
    iterate stays in the box and the best is the lowest loss of the history. Catches a key dropped, a baseline that
    spends a different budget, or an iterate leaving the box."""
    out, _ = fitted
    for key in ("t_end", "data_points", "fitted", "history", "best", "evaluations", "gradient_check", "baseline"):
        assert key in out
    assert out["fitted"] == list(FIT) and len(out["history"]) == 3 and out["data_points"] >= 1
    assert out["best"]["loss"] == min(h["loss"] for h in out["history"])
    assert out["baseline"]["evaluations"] == round(out["evaluations"]) and out["evaluations"] > 3
    assert {"cosine", "fd_step"} <= set(out["gradient_check"])
    for h in out["history"]:
        for k in FIT:
            assert PARAMETERS[k].lo <= h["params"][k] <= PARAMETERS[k].hi


@pytest.mark.slow
def test_params_file_reproduces_the_fitted_parameters(fitted, tmp_path):
    """``jaxsph run koshizuka-oka --params calibration.json`` runs with the fit's best parameters and kernel: its
    summary carries them, and its front equals a ``simulate`` run of those parameters bit for bit. Catches a
    parameter of the file not applied (the gate, the kernel's weight) or applied to the wrong flag."""
    from jaxsph import koshizuka_oka, simulate

    out, path = fitted
    best = out["best"]["params"]
    assert main(["run", "koshizuka-oka", "--dr", "0.016", "--t-end", "0.05", "--params", str(path), "--quiet",
                 "--out", str(tmp_path)]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["kernel"] == "cubic+wendland" and s["gate_speed"] == best["gate_speed"] and s["nu"] == best["nu"]
    r = simulate(koshizuka_oka(dr=0.016, kernel="cubic+wendland", kernel_weight=best["kernel_weight"],
                               nu=best["nu"], gate_speed=best["gate_speed"], h_ratio=best["h_ratio"]),
                 t_end=0.05, progress=False, snapshot_times=[])
    assert s["front"] == [float(v) for v in r.front]


@pytest.mark.parametrize("argv, word", [
    (["calibrate", "--fit", "gravity"], "--fit: unknown parameter 'gravity'"),
    (["calibrate", "--fit", "nu,nu"], "--fit: name each parameter once"),
    (["calibrate", "--dr", "0.001"], "--dr: 0.001 outside"),
    (["calibrate", "--fd-step", "0.9"], "--fd-step: 0.9 outside"),
    (["calibrate", "--kernel", "cubic", "--fit", "kernel_weight"], "--kernel: fitting kernel_weight"),
])
def test_bad_calibrate_input_is_a_named_error(argv, word, capsys, tmp_path):
    """Bad ``jaxsph calibrate`` flags return 2 with one line naming the flag. Catches a flag not checked before
    the fit starts."""
    assert main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert word in err and err.count("\n") == 1


def test_bad_params_file_is_a_named_error(tmp_path, capsys):
    """A parameter file with an unknown key, a wrong type or no JSON returns 2 naming ``--params``."""
    for text, word in (('{"gravity": 9.8}', "unknown key 'gravity'"), ('{"nu": "water"}', "expected a number"),
                       ("not json", "not valid JSON")):
        f = tmp_path / "p.json"
        f.write_text(text)
        assert main(["run", "koshizuka-oka", "--params", str(f), "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert "--params" in err and word in err, err


@pytest.mark.slow
def test_a_sweep_whose_members_overflow_regrows_and_gives_their_losses():
    """The Latin-hypercube baseline's sweep (``swept_losses``) on a model whose neighbour capacity is too small for
    the lattice: the members overflow, are re-run on a grown grid and give the losses of the model with enough
    capacity, to 1e-9 relative; without the regrow (``max_regrow=0``) the sweep stops. Catches a baseline that keeps
    the loss of a run that overflowed."""
    obj = objective(0.016, 0.02, ("nu", "kernel_weight"), filter_every=0)
    small = dataclasses.replace(obj, model=dataclasses.replace(
        obj.model, grid=dataclasses.replace(obj.model.grid, max_neighbours=8)))
    pts = np.array([[0.2, 0.5], [0.8, 0.1]])
    with pytest.raises(RuntimeError, match="still exceed a capacity after 0 growths"):
        swept_losses(small, pts, max_regrow=0)
    want = [float(jax.jit(lambda u: obj(u)[0])(jnp.asarray(p))) for p in pts]
    np.testing.assert_allclose(swept_losses(small, pts), want, rtol=1e-9, atol=0)
