"""Differentiable rollouts and calibration against measured surge fronts (``jaxsph calibrate``).

The forward model is the same pure step as ``simulate`` (``step.make_step``), rolled out by
``lax.scan`` over frames, each frame a checkpointed (``jax.checkpoint``) scan over its steps, so that
reverse mode stores one state per frame and recomputes the steps inside a frame: memory grows with the
number of frames, not with the number of steps times their neighbour lists.

What the gradient sees, deliberately:

- the PPE solve is differentiated implicitly (``lax.custom_linear_solve``, ``symmetric=True``): one
  adjoint CG solve with the same SPD operator, never through the CG iterations;
- cell assignment and neighbour lists are integer-valued: no gradient flows through them, which is
  exact, because the kernel and its derivative vanish at the support radius (a pair entering or leaving
  the list contributes zero);
- the free-surface flag ``rho* < beta rho0`` is a step function: its derivative is zero almost
  everywhere, and a particle that switches between ``theta`` and ``theta + d theta`` makes the loss
  jump. Over short rollouts this does not happen for small parameter changes; over long, splashing
  rollouts switches accumulate and the gradient stops predicting finite differences
  (``gradient_vs_length``, run by ``experiments/calibrate.py``, draws this);
- the front is a *soft* maximum of the fluid particles' x (``smooth_front``): the hard maximum has
  a gradient through one particle only and jumps whenever the leading particle changes; the soft
  maximum is continuous in time and in the parameters, and differs from the hard one by less than
  the spacing.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .diagnostics import DATASETS
from .particles import FLUID
from .simulate import rollout
from .step import Params, State, make_step, with_neighbours

__all__ = ["smooth_front", "FrontModel", "front_model", "front_error", "front_loss", "calibrate", "main"]


def smooth_front(pos, kind, dr: float, tau: float | None = None):
    """Soft leading edge ``sum_i x_i e^{x_i/tau} / sum_i e^{x_i/tau} + dr/2`` over fluid particles.

    ``tau`` (default ``dr/4``) sets how many of the leading particles share the front; the result
    lies between the hard maximum ``max x + dr/2`` minus about ``tau`` and that maximum.
    """
    tau = 0.25 * dr if tau is None else tau
    x = jnp.where(kind == FLUID, pos[:, 0], -jnp.inf)
    w = jax.nn.softmax(x / tau)
    return jnp.sum(jnp.where(kind == FLUID, w * pos[:, 0], 0.0)) + 0.5 * dr


class FrontModel(eqx.Module):
    """A pure ``params -> (front per frame, flags)`` model of one scene (built by ``front_model``).

    Attributes: ``t`` (the ``n_frames + 1`` frame times [s]); ``dt``; static shapes and the step.
    """

    t: tuple = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    n_sub: int = eqx.field(static=True)
    scene: object = eqx.field(static=True)
    physics: object = eqx.field(static=True)
    grid: object = eqx.field(static=True)
    capacity: int = eqx.field(static=True)
    checkpoint: bool = eqx.field(static=True)

    def __call__(self, params: Params):
        """``(front, info)``: ``front`` ``(n_frames + 1,)`` [m] (soft maximum, see ``smooth_front``);
        ``info``: ``overflow`` (a capacity was exceeded: the result is not valid), ``cg_converged``
        (all solves), ``max_cg_iterations``."""
        step = make_step(self.physics, self.grid, self.dt)
        P0 = self.scene.particles(params.h_ratio, self.capacity, None, params.kernel_weight)
        state = with_neighbours(State(P0, jnp.zeros(())), self.physics, self.grid, params)
        dr = self.scene.dr

        def frame(state, _):
            state, info = rollout(step, state, params, self.n_sub)
            flags = (jnp.any(info.overflow), jnp.all(info.cg_converged), jnp.max(info.cg_iterations))
            return state, (smooth_front(state.particles.pos, state.particles.kind, dr), flags)

        if self.checkpoint:
            frame = jax.checkpoint(frame)
        _, (fronts, (ovf, conv, its)) = jax.lax.scan(frame, state, None, length=len(self.t) - 1)
        f0 = smooth_front(P0.pos, P0.kind, dr)
        info = {"overflow": jnp.any(ovf), "cg_converged": jnp.all(conv), "max_cg_iterations": jnp.max(its)}
        return jnp.concatenate([f0[None], fronts]), info


def front_model(scene, t_end: float, dt_out: float = 0.005, cfl: float | None = None, checkpoint: bool = True,
                h_ratio_max: float = 1.5, tol: float = 1e-8, **physics_kw) -> FrontModel:
    """A differentiable front model of ``scene`` to ``t_end``, checkpointed per output frame of
    ``dt_out`` (reverse mode keeps one frame's steps in memory at a time: keep frames short).

    The neighbour grid is sized for ``h_ratio`` up to ``h_ratio_max`` and its capacities are taken from
    a forward ``simulate`` run at the scene's own parameters, with a margin (capacities cannot grow
    inside a gradient; an overflow is flagged in the model's ``info``).

    The exact gradient of a particle trajectory grows exponentially with the rollout length
    (particle-scale chaos, free-surface switching): on case 1 at dr = 0.008 it is informative over about
    100 steps and useless beyond about 400 (``gradient_vs_length``; the numbers are in docs/validation.md).
    """
    from .simulate import physics_for, setup, simulate

    n_frames, n_sub, dt = setup(scene, t_end, dt_out, cfl, **physics_kw)
    grid = scene.grid(t_end, h_ratio_max)
    r = simulate(scene, t_end=t_end, dt_out=dt_out, cfl=cfl, grid=grid, progress=False, snapshot_times=[],
                 tol=tol, **physics_kw)
    g = r.grid
    grid = type(g)(g.origin, g.cell, g.shape, int(g.cell_capacity * 1.3) + 2, int(g.max_neighbours * 1.3) + 4,
                   min(1.0, g.surface_share * 1.3))
    physics = physics_for(scene, tol=tol, **physics_kw)
    t = tuple(float(v) for v in np.arange(n_frames + 1) * n_sub * dt)
    return FrontModel(t, dt, n_sub, scene, physics, grid, scene.counts()["total"], checkpoint)


def front_error(model: FrontModel, dataset_key: str):
    """``front -> error``: mean squared relative error of a front series at ``model.t`` against a data file,
    ``mean(((x_sim - x_exp) / x_exp)^2)`` over the measured data points inside the run
    (``Dataset.measured``; in the file's units), the smooth counterpart of the MRE (eq. 20)."""
    d = DATASETS[dataset_key]
    W, H = model.scene.column
    td, V = d.measured(W, H, model.t[-1])
    nz = np.abs(V) > 1e-12
    td, V = jnp.asarray(td[nz]), jnp.asarray(V[nz])
    t = jnp.asarray(model.t)

    def error(front):
        sim = d.normalise(jnp.interp(td, t, front), W, H)
        return jnp.mean(((sim - V) / V) ** 2)

    return error


def front_loss(model: FrontModel, dataset_key: str):
    """``params -> (loss, info)``: ``front_error`` of the model's front at ``params``."""
    error = front_error(model, dataset_key)

    def loss(params):
        front, info = model(params)
        return error(front), info

    return loss


def gradient_cost(dr: float = 0.008, n_steps: int = 1000, repeats: int = 3) -> dict:
    """Forward and gradient wall time (medians of ``repeats``) of the front after ``n_steps`` steps of
    case 1 with respect to ``h_ratio``, ``nu`` and the blend weight; peak resident memory of the process."""
    import resource

    from .scenes import koshizuka_oka

    jax.config.update("jax_enable_x64", True)
    scene = koshizuka_oka(dr=dr, kernel="cubic+wendland")
    from .simulate import setup

    _, n_sub, dt = setup(scene, 0.42)
    dt_out = n_sub * dt
    t_end = math.ceil(n_steps / n_sub) * dt_out
    model = front_model(scene, t_end, dt_out=dt_out)

    def f(p):
        return model(p)[0][-1]

    p = Params(1.2, scene.nu, 0.5)
    fwd = jax.jit(f)
    grad = jax.jit(jax.grad(f))
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    fwd(p).block_until_ready()
    fc = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(grad(p))
    gc = time.perf_counter() - t0
    tf, tg = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fwd(p).block_until_ready()
        tf.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        g = jax.block_until_ready(grad(p))
        tg.append(time.perf_counter() - t0)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    steps = (len(model.t) - 1) * model.n_sub
    return {"dr": dr, "steps": steps, "particles": scene.counts()["total"], "forward_s": float(np.median(tf)),
            "gradient_s": float(np.median(tg)), "ratio": float(np.median(tg) / np.median(tf)),
            "forward_compile_s": fc - float(np.median(tf)), "gradient_compile_s": gc - float(np.median(tg)),
            "peak_rss_mb": rss / 1024.0, "rss_before_mb": rss0 / 1024.0,
            "grad": {"h_ratio": float(g.h_ratio), "nu": float(g.nu), "kernel_weight": float(g.kernel_weight)}}


def gradient_vs_length(dr: float = 0.008, frames=(3, 9, 18, 36, 67), eps: float = 1e-3) -> list[dict]:
    """AD against central differences of the soft front with respect to ``h_ratio`` after rollouts of
    increasing length (case 1, ``frames`` of 5 ms): where their ratio leaves 1, the gradient stops
    predicting the response."""
    from .scenes import koshizuka_oka
    from .simulate import setup

    jax.config.update("jax_enable_x64", True)
    scene = koshizuka_oka(dr=dr)
    _, n_sub, dt = setup(scene, 0.42)
    rows = []
    for k in frames:
        # checkpoints are per frame: keep frames short (memory grows with the steps in one frame)
        model = front_model(scene, k * n_sub * dt, dt_out=n_sub * dt, tol=1e-10)

        def f(hr):
            return model(Params(hr, scene.nu))[0][-1]

        ad = float(jax.jit(jax.grad(f))(1.2))
        fj = jax.jit(f)
        fd = float((fj(1.2 + eps) - fj(1.2 - eps)) / (2 * eps))
        rows.append({"steps": k * n_sub, "t": k * n_sub * dt, "ad": ad, "fd": fd,
                     "rel_diff": abs(ad - fd) / max(abs(fd), 1e-300)})
    return rows


# ---------------------------------------------------------------- calibration


PARAM_NAMES = ("h_ratio", "kernel_weight")
BOUNDS = {"h_ratio": (1.0, 1.5), "kernel_weight": (0.0, 1.0)}


def _evaluate(scene_fn, params_dict, kernel, dr, t_end):
    """Front errors of a plain ``simulate`` run against every data file of the scene."""
    from .simulate import simulate

    scene = scene_fn(dr=dr, kernel=kernel)
    p = Params(h_ratio=params_dict["h_ratio"], nu=scene.nu, kernel_weight=params_dict.get("kernel_weight", 0.0))
    r = simulate(scene, p, t_end=t_end, progress=False, snapshot_times=[], grid=scene.grid(t_end, BOUNDS["h_ratio"][1]))
    out = {}
    for e in r.errors():
        if e["quantity"] == "front":
            out[e["file"]] = e["mre"]
    return out, r.runtime_s


def calibrate(dr: float = 0.008, t_end: float = 0.1, kernel: str = "cubic+wendland", steps: int = 15,
              lr: float = 0.2, fit: tuple = PARAM_NAMES, dataset: str = "ko1996_front_pysph",
              evaluate: bool = True, progress=print) -> dict:
    """Fit ``fit`` parameters with Adam on case 1 at ``dr`` against ``dataset``; then evaluate the
    fitted parameters on what they were not fitted to (dr = 0.004, case 2, the other digitization).

    Parameters are optimised in an unconstrained form (a logistic map onto ``BOUNDS``), so every
    iterate is a valid model. The gradient is exact (AD through the whole window), so the window must
    be short enough for it to be informative (``gradient_vs_length``; default 0.1 s, the first ~180
    steps at dr = 0.008); its global norm is clipped to 1, and a non-finite loss or gradient stops the
    fit with a ``FloatingPointError``. Returns a dict with the history, the parameters and the evaluations.
    """
    import optax

    from .scenes import cruchaga, koshizuka_oka

    jax.config.update("jax_enable_x64", True)
    scene = koshizuka_oka(dr=dr, kernel=kernel)
    t0 = time.perf_counter()
    model = front_model(scene, t_end)
    loss = front_loss(model, dataset)
    init = {"h_ratio": 1.2, "kernel_weight": 0.5 if "+" in kernel else 0.0}

    def to_params(z):
        vals = dict(init)
        for k in fit:
            lo, hi = BOUNDS[k]
            vals[k] = lo + (hi - lo) * jax.nn.sigmoid(z[k])
        return Params(h_ratio=vals["h_ratio"], nu=scene.nu, kernel_weight=vals["kernel_weight"]), vals

    def objective(z):
        p, _ = to_params(z)
        return loss(p)

    z = {k: jnp.asarray(math.log((init[k] - BOUNDS[k][0] + 1e-9) / (BOUNDS[k][1] - init[k] + 1e-9)))
         for k in fit}
    opt = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(lr))
    state = opt.init(z)
    vg = jax.jit(jax.value_and_grad(objective, has_aux=True))
    history = []
    for it in range(steps + 1):
        (val, info), g = vg(z)
        _, vals = to_params(z)
        row = {"iteration": it, "loss": float(val), **{k: float(vals[k]) for k in fit},
               "overflow": bool(info["overflow"]), "cg_converged": bool(info["cg_converged"])}
        history.append(row)
        progress(f"  iter {it:3d}  loss {float(val):.5f}  " + "  ".join(f"{k} {float(vals[k]):.4f}" for k in fit)
                 + ("  OVERFLOW" if row["overflow"] else ""))
        if not (np.isfinite(float(val)) and all(np.isfinite(float(v)) for v in g.values())):
            raise FloatingPointError(f"calibrate: non-finite loss or gradient at iteration {it} "
                                     f"(loss {float(val)}, parameters {row})")
        if it == steps:
            break
        upd, state = opt.update(g, state)
        z = optax.apply_updates(z, upd)
    best = min(history, key=lambda r: r["loss"])
    fitted = {k: best.get(k, init[k]) for k in PARAM_NAMES}
    out = {"kernel": kernel, "dr": dr, "t_end": t_end, "dataset": dataset, "fit": list(fit),
           "lr": lr, "history": history,
           "initial": init, "fitted": fitted, "fit_s": time.perf_counter() - t0}
    if evaluate:
        evals = []
        for label, fn, d, te, params in [
            ("case 1 dr=%g (fitted)" % dr, koshizuka_oka, dr, 0.42, None),
            ("case 1 dr=0.004 (held back)", koshizuka_oka, 0.004, 0.42, None),
            ("case 2 dr=%g (held back)" % dr, cruchaga, dr, 0.35, None),
        ]:
            before, _ = _evaluate(fn, init, kernel, d, te)
            after, rt = _evaluate(fn, fitted, kernel, d, te)
            evals.append({"run": label, "before": before, "after": after, "runtime_s": rt})
            progress(f"  {label}: " + "; ".join(f"{f}: {before[f]:.2f} -> {after[f]:.2f} %" for f in after))
        out["evaluation"] = evals
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``jaxsph calibrate`` on parser ``p``."""
    p.add_argument("--dr", type=float, default=0.008, help="spacing of the fitted run [m]")
    p.add_argument("--t-end", type=float, default=0.1,
                   help="end of the fitted window [s] (short: the exact gradient of a long rollout is chaotic)")
    p.add_argument("--kernel", default="cubic+wendland", help="kernel or blend 'a+b' whose weight is fitted")
    p.add_argument("--steps", type=int, default=15, help="Adam iterations")
    p.add_argument("--lr", type=float, default=0.2, help="Adam learning rate (on the logit of each parameter)")
    p.add_argument("--fit", default="h_ratio,kernel_weight", help="comma-separated parameters to fit")
    p.add_argument("--no-evaluate", action="store_true", help="skip the evaluation on held-back cases")
    p.add_argument("--out", default="experiments/results", help="directory for calibration.json")


def run_from_args(args) -> int:
    """Fit the parameters ``args.fit`` names, print each iteration, evaluate the fit on held-back runs. Exit status.
"""
    fit = tuple(s for s in args.fit.split(",") if s)
    for k in fit:
        if k not in PARAM_NAMES:
            raise ValueError(f"fit: unknown parameter {k!r}; allowed: {', '.join(PARAM_NAMES)}")
    if "kernel_weight" in fit and "+" not in args.kernel:
        raise ValueError(f"kernel: fitting kernel_weight needs a blend 'a+b', got {args.kernel!r}")
    if not 0.0 < args.dr <= 0.02:
        raise ValueError(f"dr: {args.dr} outside the allowed range (0, 0.02] m")
    res = calibrate(args.dr, args.t_end, args.kernel, args.steps, args.lr, fit, evaluate=not args.no_evaluate,
                    progress=lambda m: print(m, flush=True))
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "calibration.json")
    with open(path, "w") as f:
        json.dump(res, f, indent=1)
    print(f"fitted {res['fitted']} in {res['fit_s']:.0f} s; wrote {path}")
    return 0


def main(argv=None) -> int:
    """``python -m jaxsph.calibrate`` / ``experiments/calibrate.py``: parse ``argv`` and run."""
    p = argparse.ArgumentParser(prog="calibrate", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return run_from_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
