"""Differentiable rollouts and calibration against measured surge fronts (``jaxsph calibrate``).

The forward model is the same pure step as ``simulate`` (``step.make_step``), rolled out by ``lax.scan`` over
frames, each frame a scan over checkpointed (``jax.checkpoint``) steps: reverse mode stores each step's start
state and PPE solution and recomputes one step at a time, without its CG solve.

What the gradient sees:

- the PPE solve is differentiated implicitly (``lax.custom_linear_solve``): one adjoint CG solve per step;
- neighbour lists are integer-valued and carry no gradient, which is exact because the kernel vanishes at
  the support radius;
- the front is a soft maximum of the fluid's x (``smooth_front``), continuous in time and in the parameters;
- the exact derivative of a particle flow grows exponentially with the rollout (particle-scale chaos, surface
  switches): on case 1 it predicts finite differences over about 100 steps. The fit therefore uses a
  *low-passed* derivative (``low_pass``): after every frame the tangent of the fluid's positions, velocities
  and densities (in reverse mode, its transpose on the adjoint) is replaced by its kernel-weighted linear fit
  over the support. That removes the particle-scale, exponentially growing part and keeps the flow-scale
  response; the forward run is unchanged bit for bit. It is checked against central differences of the
  full-run loss with steps of a fifth of each parameter's box (``gradient_check``).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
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
from .kernels import Kernel
from .neighbours import build_neighbours
from .operators import gather, make_pairs
from .particles import FLUID
from .pressure import SOLUTION
from .simulate import rollout
from .step import Params, State, kernel_and_h, make_step, with_coarse
from .sweep import sweep

__all__ = ["smooth_front", "FrontModel", "front_model", "front_error", "front_loss", "swept_losses", "calibrate", "main"]


def smooth_front(pos, kind, dr: float, tau: float | None = None):
    """Soft leading edge ``sum_i x_i e^{x_i/tau} / sum_i e^{x_i/tau} + dr/2`` over fluid particles.

    ``tau`` (default ``dr/4``) sets how many of the leading particles share the front; the result
    lies between the hard maximum ``max x + dr/2`` minus about ``tau`` and that maximum.
    """
    tau = 0.25 * dr if tau is None else tau
    x = jnp.where(kind == FLUID, pos[:, 0], -jnp.inf)
    w = jax.nn.softmax(x / tau)
    return jnp.sum(jnp.where(kind == FLUID, w * pos[:, 0], 0.0)) + 0.5 * dr


def low_pass(particles, radius, grid):
    """``particles`` unchanged in value, with the derivative of the fluid's ``pos``, ``vel`` and ``rho`` replaced
    by a kernel-weighted least-squares fit over the fluid neighbours: ``d v_i <- sum_j c_ij d v_j`` (self
    included), the value at ``r_i`` of the plane ``a + b . (r - r_i)`` that fits the neighbours' ``d v_j`` with the
    weights ``W_ij``. A filter on the tangent, and by transposition on the adjoint: it passes fields that vary
    linearly over the support unchanged and damps the particle-scale rest. A ridge of ``RIDGE`` on the slope keeps
    the fit defined at a thin tip (it then tends to the Shepard average ``sum_j W_ij d v_j / sum_j W_ij``).

    The value is ``sg(v) + S v - sg(S v)`` (``sg``: ``lax.stop_gradient``), ``v`` exactly in the forward pass, so a
    filtered model runs the same trajectory as ``simulate``. Walls, dummies and a gate keep their exact
    derivative; the weights come from the stopped positions and support.
    """
    P, radius = jax.lax.stop_gradient((particles, radius))
    fluid = P.kind == FLUID
    kernel = Kernel("cubic")
    pairs = make_pairs(P.pos, build_neighbours(P.pos, P.mask, radius, grid), kernel, radius / kernel.support)
    w = jnp.where(pairs.valid & gather(fluid, pairs.idx), pairs.w, 0.0)
    e1 = jnp.eye(3, dtype=w.dtype)[0]
    p = jnp.concatenate([jnp.ones(w.shape + (1,), w.dtype), -pairs.rij / pairs.h], axis=-1)  # (n, k, 3): 1, r_j - r_i
    M = (jnp.einsum("ik,ika,ikb->iab", w, p, p) + pairs.w0 * jnp.outer(e1, e1)
         + RIDGE * (pairs.w0 + jnp.sum(w, axis=1))[:, None, None] * jnp.diag(1.0 - e1))
    r = jnp.linalg.solve(M, jnp.broadcast_to(e1, w.shape[:1] + (3,))[..., None])[..., 0]  # M r = e1 (M symmetric)
    c_self, c = pairs.w0 * r[:, 0], w * jnp.einsum("ika,ia->ik", p, r)

    def filtered(v):
        shape = (-1,) + (1,) * (v.ndim - 1)
        sv = jnp.where(fluid.reshape(shape), c_self.reshape(shape) * v + jnp.einsum("ik,ik...->i...", c,
                                                                                    gather(v, pairs.idx)), v)
        return jax.lax.stop_gradient(v) + (sv - jax.lax.stop_gradient(sv))

    return eqx.tree_at(lambda q: (q.pos, q.vel, q.rho), particles,
                       tuple(filtered(v) for v in (particles.pos, particles.vel, particles.rho)))


#: the ridge on the slope of ``low_pass``'s fit, relative to the weights' sum (offsets in units of h)
RIDGE = 0.05
#: what reverse mode keeps of a step's forward pass besides its start (``jax.checkpoint``): the PPE solution,
#: so that recomputing the step skips its CG solve
CHECKPOINT_POLICY = jax.checkpoint_policies.save_only_these_names(SOLUTION)


class FrontModel(eqx.Module):
    """A pure ``params -> (front per frame, flags)`` model of one scene (built by ``front_model``).

    Attributes: ``t`` (the ``n_frames + 1`` frame times [s]); ``dt`` and the ``cfl`` that gave it; static shapes;
    ``filter_every``: low-pass the derivative (``low_pass``) after every ``filter_every``-th frame (0: the exact
    derivative).
    """

    t: tuple = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    n_sub: int = eqx.field(static=True)
    scene: object = eqx.field(static=True)
    physics: object = eqx.field(static=True)
    grid: object = eqx.field(static=True)
    capacity: int = eqx.field(static=True)
    checkpoint: bool = eqx.field(static=True)
    filter_every: int = eqx.field(static=True, default=0)
    cfl: float = eqx.field(static=True, default=0.0)

    def __call__(self, params: Params, gate_speed=None):
        """``(front, info)``: ``front`` ``(n_frames + 1,)`` [m] (soft maximum, see ``smooth_front``);
        ``info``: ``overflow`` (a capacity was exceeded: the result is not valid), ``cg_converged``
        (all solves), ``max_cg_iterations``. ``gate_speed`` [m/s] (may be traced) replaces the scene's."""
        step = make_step(self.physics, self.grid, self.dt)
        if self.checkpoint:
            step = jax.checkpoint(step, policy=CHECKPOINT_POLICY)
        P0 = self.scene.particles(params.h_ratio, self.capacity, None, params.kernel_weight, gate_speed)
        state = with_coarse(State(P0, jnp.zeros(())), self.physics)
        dr = self.scene.dr
        radius = kernel_and_h(self.physics, params)[2]

        def frame(state, k):
            state, info = rollout(step, state, params, self.n_sub)
            if self.filter_every:
                P = jax.lax.cond((k + 1) % self.filter_every == 0,
                                 lambda q: low_pass(q, radius, self.grid), lambda q: q,
                                 state.particles)
                state = eqx.tree_at(lambda s: s.particles, state, P)
            flags = (jnp.any(info.overflow), jnp.all(info.cg_converged), jnp.max(info.cg_iterations))
            return state, (smooth_front(state.particles.pos, state.particles.kind, dr), flags)

        _, (fronts, (ovf, conv, its)) = jax.lax.scan(frame, state, jnp.arange(len(self.t) - 1))
        f0 = smooth_front(P0.pos, P0.kind, dr)
        info = {"overflow": jnp.any(ovf), "cg_converged": jnp.all(conv), "max_cg_iterations": jnp.max(its)}
        return jnp.concatenate([f0[None], fronts]), info


def front_model(scene, t_end: float, dt_out: float = 0.005, cfl: float | None = None, checkpoint: bool = True,
                h_ratio_max: float = 1.5, tol: float = 1e-8, filter_every: int = 0, **physics_kw) -> FrontModel:
    """A differentiable front model of ``scene`` to ``t_end`` with a front every ``dt_out``, checkpointed per
    step (reverse mode keeps one state and one PPE solution per step: memory grows with the steps).

    The neighbour grid is sized for ``h_ratio`` up to ``h_ratio_max`` and its capacities are taken from
    a forward ``simulate`` run at the scene's own parameters, with a margin (capacities cannot grow
    inside a gradient; an overflow is flagged in the model's ``info``).

    The exact gradient of a particle trajectory grows exponentially with the rollout length
    (particle-scale chaos, free-surface switching): on case 1 at dr = 0.008 it is informative over about
    100 steps and useless beyond about 400 (``gradient_vs_length``; the numbers are in docs/validation.md).
    """
    from .simulate import default_cfl, physics_for, setup, simulate

    cfl = default_cfl(scene, **physics_kw) if cfl is None else cfl
    n_frames, n_sub, dt = setup(scene, t_end, dt_out, cfl, **physics_kw)
    grid = scene.grid(t_end, h_ratio_max)
    r = simulate(scene, t_end=t_end, dt_out=dt_out, cfl=cfl, grid=grid, progress=False, snapshot_times=[],
                 tol=tol, **physics_kw)
    g = r.grid
    grid = type(g)(g.origin, g.cell, g.shape, int(g.cell_capacity * 1.3) + 2, int(g.max_neighbours * 1.3) + 4,
                   min(1.0, g.surface_share * 1.3))
    physics = physics_for(scene, tol=tol, **physics_kw)
    t = tuple(float(v) for v in np.arange(n_frames + 1) * n_sub * dt)
    return FrontModel(t, dt, n_sub, scene, physics, grid, scene.counts()["total"], checkpoint, filter_every,
                      cfl)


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

    error.n_points = int(td.shape[0])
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


@dataclasses.dataclass(frozen=True)
class Bound:
    """The box of one fitted parameter: ``[lo, hi]`` in its unit, searched in ``u = (v - lo) / (hi - lo)`` (of
    ``log v`` where ``log``), from ``start``."""

    lo: float
    hi: float
    log: bool
    start: float
    meaning: str

    def _ends(self) -> tuple[float, float]:
        return (math.log(self.lo), math.log(self.hi)) if self.log else (self.lo, self.hi)

    def value(self, u):
        """The parameter at box coordinate ``u`` in [0, 1] (may be traced)."""
        a, b = self._ends()
        v = a + u * (b - a)
        return jnp.exp(v) if self.log else v

    def coordinate(self, v: float) -> float:
        """The box coordinate ``u`` of the value ``v``."""
        a, b = self._ends()
        return ((math.log(v) if self.log else v) - a) / (b - a)


#: what ``jaxsph calibrate --fit`` can fit: the release (a gate lifted at the column's face, as the plate of the
#: experiments was), the viscosity, the kernel blend's weight and h / dr. A gate faster than ``GATE_CFL h / dt``
#: would shorten the time step: 5 m/s keeps it at the fluid's.
PARAMETERS = {
    "gate_speed": Bound(0.5, 5.0, True, 2.0, "speed at which a gate at the column's face is lifted [m/s]"),
    "nu": Bound(1e-7, 1e-2, True, 1e-6, "kinematic viscosity [m^2/s]"),
    "kernel_weight": Bound(0.0, 1.0, False, 0.5, "weight of the second kernel of the blend"),
    "h_ratio": Bound(1.05, 1.5, False, 1.2, "smoothing length over spacing h / dr"),
}
DEFAULT_FIT = ("gate_speed", "nu", "kernel_weight")


class Objective(eqx.Module):
    """The fit's loss as a function of the box coordinates ``u`` ``(d,)`` of the fitted parameters (``fit``); the
    others stay at their ``start``. ``__call__(u) -> loss``; ``params(u)`` gives the parameter values."""

    model: FrontModel
    error: object = eqx.field(static=True)
    fit: tuple = eqx.field(static=True)

    def params(self, u) -> dict:
        """``{name: value}`` of the parameters at ``u`` (the gate's only where it is fitted)."""
        vals = {k: b.start for k, b in PARAMETERS.items() if k != "gate_speed"}  # no gate unless fitted
        vals.update({k: PARAMETERS[k].value(u[i]) for i, k in enumerate(self.fit)})
        return vals

    def __call__(self, u):
        v = self.params(u)
        front, info = self.model(Params(v["h_ratio"], v["nu"], v["kernel_weight"]), v.get("gate_speed"))
        return self.error(front), info


def swept_losses(obj: Objective, pts, progress=None, max_regrow: int = 4) -> list[float]:
    """``obj``'s loss at every row of ``pts`` ``(m, d)`` (box coordinates), by ``sweep`` over the devices. The members
    whose run exceeded a capacity (``FrontModel`` cannot grow one inside a run) are run again on a model whose grid
    has every capacity grown (``Grid.grown``), as ``simulate`` does; after ``max_regrow`` growths, ``RuntimeError``."""
    pts = np.asarray(pts, float)
    losses = np.full(len(pts), np.nan)
    todo = np.arange(len(pts))
    def loss_and_overflow(obj, u):
        loss, info = obj(u)
        return loss, info["overflow"]

    for grown in range(max_regrow + 1):
        out, overflow = sweep(functools.partial(loss_and_overflow, obj), pts[todo], progress=progress)
        losses[todo] = out
        todo = todo[np.asarray(overflow, bool)]
        if len(todo) == 0:
            return [float(v) for v in losses]
        if grown == max_regrow:
            break
        g = obj.model.grid
        obj = dataclasses.replace(obj, model=dataclasses.replace(obj.model, grid=g.grown(True, True, True)))
        if progress:
            progress(f"  sweep: {len(todo)} member(s) exceeded a capacity; re-run on a grown grid "
                     f"(cell_capacity={obj.model.grid.cell_capacity}, max_neighbours={obj.model.grid.max_neighbours})")
    raise RuntimeError(f"sweep: {len(todo)} member(s) still exceed a capacity after {max_regrow} growths")


def objective(dr: float, t_end: float, fit=DEFAULT_FIT, kernel: str = "cubic+wendland",
              dataset: str = "ko1996_front_pysph", filter_every: int = 1) -> Objective:
    """The calibration objective on case 1 at ``dr`` to ``t_end``: ``front_error`` of the soft front against
    ``dataset``, differentiated with the derivative low-passed after every ``filter_every``-th frame (``low_pass``).
    With ``gate_speed`` fitted the column stands behind a gate (the grid sized for the fastest one)."""
    from .scenes import koshizuka_oka

    gate = PARAMETERS["gate_speed"].hi if "gate_speed" in fit else None
    scene = koshizuka_oka(dr=dr, kernel=kernel, gate_speed=gate)
    model = front_model(scene, t_end, h_ratio_max=PARAMETERS["h_ratio"].hi, filter_every=filter_every)
    return Objective(model, front_error(model, dataset), tuple(fit))


def _timed(f, *args):
    """``(f(*args), seconds)`` after a first call (compilation) not timed."""
    jax.block_until_ready(f(*args))
    t0 = time.perf_counter()
    out = jax.block_until_ready(f(*args))
    return out, time.perf_counter() - t0


def gradient_check(loss, grad, u0, step: float) -> dict:
    """Cosine of ``grad`` (``(d,)``, in box coordinates) with central differences of ``loss`` of step ``step``
    (box units) at ``u0`` (shortened to stay inside the box), and both vectors."""
    fd = []
    for i in range(len(u0)):
        a, b = np.array(u0), np.array(u0)
        a[i], b[i] = max(u0[i] - step, 0.0), min(u0[i] + step, 1.0)  # inside the box near its edges
        fd.append((float(loss(b)) - float(loss(a))) / (b[i] - a[i]))
    fd, g = np.asarray(fd), np.asarray(grad)
    cos = float(g @ fd / max(np.linalg.norm(g) * np.linalg.norm(fd), 1e-300))
    return {"cosine": cos, "fd_step": step, "gradient": g.tolist(), "fd": fd.tolist()}


def latin_hypercube(n: int, d: int, seed: int = 0) -> np.ndarray:
    """``n`` points of ``[0, 1]^d``, one in each of ``n`` equal slices of every axis, at random inside it."""
    rng = np.random.default_rng(seed)
    return (np.stack([rng.permutation(n) for _ in range(d)], 1) + rng.random((n, d))) / n


def _named(obj: Objective, u) -> dict:
    return {k: float(v) for k, v in obj.params(u).items()}


def calibrate(dr: float = 0.008, t_end: float = 0.42, fit=DEFAULT_FIT, steps: int = 10, lr: float = 0.5,
              kernel: str = "cubic+wendland", dataset: str = "ko1996_front_pysph", fd_step: float = 0.2,
              filter_every: int = 1, baseline: bool = True, transfer: bool = True, seed: int = 0,
              progress=print) -> dict:
    """Fit the parameters ``fit`` (``PARAMETERS``) on case 1 at ``dr`` to ``t_end`` against ``dataset`` by Adam.

    The variables are the logits of the box coordinates, so every iterate lies in the box; the learning rate
    decays from ``lr`` to ``lr / 5`` over the ``steps`` (cosine). The gradient is the low-passed reverse-mode
    derivative (``objective``); it is checked against central differences of step ``fd_step`` (box units) at the
    start, and of a quarter of that at the best (inside its valley). ``evaluations`` counts forward-run
    equivalents: each iteration costs the measured gradient / forward time ratio. The baseline spends as many
    forward runs on a Latin hypercube of the same box, spread over every device (``sweep``). ``transfer`` runs the
    package's defaults and the best parameters on what the fit did not see (``transfer_table``). Returns the dict
    written to ``calibration.json``.
    """
    import optax

    jax.config.update("jax_enable_x64", True)
    t_start = time.perf_counter()
    obj = objective(dr, t_end, fit, kernel, dataset, filter_every)
    plain = Objective(dataclasses.replace(obj.model, filter_every=0), obj.error, obj.fit)
    loss = jax.jit(lambda u: plain(u)[0])
    value_and_grad = jax.jit(jax.value_and_grad(obj, has_aux=True))
    u0 = jnp.asarray([PARAMETERS[k].coordinate(PARAMETERS[k].start) for k in fit])
    _, forward_s = _timed(loss, u0)
    ((l0, _), g0), gradient_s = _timed(value_and_grad, u0)
    cost = gradient_s / forward_s
    progress(f"  forward {forward_s:.1f} s, gradient {gradient_s:.1f} s ({cost:.1f} forward runs)")
    check = gradient_check(loss, g0, np.asarray(u0), fd_step)
    progress(f"  gradient check at the start: cosine {check['cosine']:.3f} (central differences, step {fd_step})")

    z = jnp.log(u0 / (1 - u0))
    opt = optax.adam(optax.cosine_decay_schedule(lr, max(steps, 1), alpha=0.2))
    state = opt.init(z)
    history = []
    for it in range(steps + 1):
        u = jax.nn.sigmoid(z)
        (val, info), g = value_and_grad(u)
        if not (np.isfinite(float(val)) and np.all(np.isfinite(np.asarray(g)))):
            raise FloatingPointError(f"calibrate: non-finite loss or gradient at iteration {it}")
        row = {"iteration": it, "loss": float(val), "params": _named(obj, u),
               "overflow": bool(info["overflow"]), "cg_converged": bool(info["cg_converged"])}
        history.append(row)
        progress(f"  iter {it:3d}  loss {float(val):.5f}  "
                 + "  ".join(f"{k} {row['params'][k]:.4g}" for k in fit) + ("  OVERFLOW" if row["overflow"] else ""))
        if it < steps:
            upd, state = opt.update(g * u * (1 - u), state)  # d loss / d z
            z = optax.apply_updates(z, upd)
    best = min(history, key=lambda r: r["loss"])
    if "h_ratio" in fit:  # the fit ran at the start's time step: the Courant number that gives it with the fitted h
        best["params"]["cfl"] = obj.model.cfl * PARAMETERS["h_ratio"].start / best["params"]["h_ratio"]
    evaluations = (steps + 1) * cost
    u_best = jnp.asarray([PARAMETERS[k].coordinate(best["params"][k]) for k in fit])
    # a minimum lies in a valley: differences across a fifth of the box straddle it, a quarter of that does not
    check_best = gradient_check(loss, value_and_grad(u_best)[1], np.asarray(u_best), fd_step / 4)
    progress(f"  gradient check at the best: cosine {check_best['cosine']:.3f} (step {fd_step / 4:g})")
    out = {"scene": "koshizuka-oka", "dr": dr, "t_end": t_end, "dataset": dataset, "kernel": kernel,
           "data_points": obj.error.n_points, "fitted": list(fit),
           "bounds": {k: [PARAMETERS[k].lo, PARAMETERS[k].hi] for k in fit},
           "start": _named(obj, u0), "method": {"optimizer": "adam", "lr": lr, "steps": steps,
                                                 "filter_every": filter_every, "fd_step": fd_step},
           "history": history, "best": {"params": best["params"], "loss": best["loss"],
                                         "iteration": best["iteration"]},
           "evaluations": evaluations, "cost": {"forward_s": forward_s, "gradient_s": gradient_s},
           "gradient_check": check, "gradient_check_best": check_best}
    if baseline:
        n = max(1, int(round(evaluations)))
        pts = latin_hypercube(n, len(fit), seed)
        losses = swept_losses(plain, pts, progress)
        k = int(np.argmin(losses))
        out["baseline"] = {"method": "latin hypercube", "samples": n, "evaluations": n, "best_loss": losses[k],
                           "best_params": _named(obj, jnp.asarray(pts[k])), "seed": seed}
        progress(f"  baseline: best loss {losses[k]:.5f} of {n} Latin-hypercube samples (fit: {best['loss']:.5f})")
    if transfer:
        out["transfer"] = transfer_table(best["params"], kernel, dr, progress)
    out["fit_s"] = time.perf_counter() - t_start
    return out


#: the runs a fit is judged on: the fitted run, and what it did not see
TRANSFER_RUNS = (("case 1 (fitted)", "koshizuka-oka", None), ("case 1", "koshizuka-oka", 0.004),
                 ("case 1", "koshizuka-oka", 0.003), ("case 2", "cruchaga", 0.004))


def transfer_table(fitted: dict, kernel: str, dr: float, progress=print) -> list[dict]:
    """Front MRE [%] against every data file of each run of ``TRANSFER_RUNS``, ``before``: with the package's
    defaults (cubic spline, ``h = 1.2 dr``, water's viscosity, case 1 released at once), ``after``: with the
    ``fitted`` parameters on the ``kernel`` (plain ``simulate`` runs; case 2 keeps its own gate)."""
    rows = []
    for label, name, spacing in TRANSFER_RUNS:
        row = {"run": label, "scene": name, "dr": spacing or dr,
               "before": _front_mres(name, spacing or dr, {}), "after": _front_mres(name, spacing or dr, fitted, kernel)}
        rows.append(row)
        progress(f"  {label} dr={row['dr']:g}: " + "; ".join(f"{f} {row['before'][f]:.2f} -> {row['after'][f]:.2f} %"
                                                              for f in row["after"]))
    return rows


def scene_with(name: str, dr: float, params: dict, kernel: str | None = None):
    """The scene ``name`` at ``dr`` with the parameters ``params`` (keys of ``PARAMETERS``; a scene of
    ``config.OWN_GATE`` keeps its measured gate) on ``kernel`` (default: the scene's)."""
    from .config import OWN_GATE
    from .scenes import get_scene

    kw = {k: v for k, v in params.items() if k in PARAMETERS and not (k == "gate_speed" and name in OWN_GATE)}
    return get_scene(name, dr=dr, **({"kernel": kernel} if kernel else {}), **kw)


def _front_mres(name: str, dr: float, params: dict, kernel: str | None = None) -> dict:
    from .simulate import simulate

    r = simulate(scene_with(name, dr, params, kernel), cfl=params.get("cfl"), progress=False, snapshot_times=[])
    return {e["file"]: e["mre"] for e in r.errors() if e["quantity"] == "front" and "mre" in e}


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``jaxsph calibrate`` on parser ``p``."""
    p.add_argument("--dr", type=float, default=0.008, help="spacing of the fitted run [m]")
    p.add_argument("--t-end", type=float, default=0.42, help="end of the fitted run [s]")
    p.add_argument("--fit", default=",".join(DEFAULT_FIT),
                   help="comma-separated parameters to fit, among " + ", ".join(
                       f"{k} ({b.meaning}, {b.lo:g}-{b.hi:g}, start {b.start:g})" for k, b in PARAMETERS.items()))
    p.add_argument("--steps", type=int, default=10, help="Adam iterations")
    p.add_argument("--lr", type=float, default=0.5, help="Adam learning rate (on the logit of each box coordinate)")
    p.add_argument("--kernel", default="cubic+wendland", help="kernel or blend 'a+b' (kernel_weight: its weight)")
    p.add_argument("--fd-step", type=float, default=0.2,
                   help="step of the central-difference check of the gradient, as a fraction of each box")
    p.add_argument("--no-baseline", action="store_true", help="skip the Latin-hypercube baseline")
    p.add_argument("--no-transfer", action="store_true", help="skip the runs the fit did not see")
    p.add_argument("--out", default=os.path.join("runs", "calibrate"), help="directory for calibration.json")


def check_arguments(args) -> tuple:
    """The fitted names of ``args``, every flag checked (``ValueError`` naming it and its allowed range)."""
    fit = tuple(s for s in args.fit.split(",") if s)
    for k in fit:
        if k not in PARAMETERS:
            raise ValueError(f"--fit: unknown parameter {k!r}; allowed: {', '.join(PARAMETERS)}")
    if not fit or len(set(fit)) != len(fit):
        raise ValueError(f"--fit: name each parameter once, got {args.fit!r}")
    if "kernel_weight" in fit and "+" not in args.kernel:
        raise ValueError(f"--kernel: fitting kernel_weight needs a blend 'a+b', got {args.kernel!r}")
    if not 0.004 <= args.dr <= 0.02:
        raise ValueError(f"--dr: {args.dr} outside the allowed range [0.004, 0.02] m")
    if not 0.01 <= args.t_end <= 1.0:
        raise ValueError(f"--t-end: {args.t_end} outside the allowed range [0.01, 1] s")
    if not 0 <= args.steps <= 1000:
        raise ValueError(f"--steps: {args.steps} outside the allowed range [0, 1000]")
    if not (0 < args.lr <= 10):
        raise ValueError(f"--lr: {args.lr} outside the allowed range (0, 10]")
    if not 0 < args.fd_step <= 0.5:
        raise ValueError(f"--fd-step: {args.fd_step} outside the allowed range (0, 0.5]")
    return fit


def run_from_args(args) -> int:
    """``jaxsph calibrate``: fit, print each iteration, write ``OUT/calibration.json``. Exit status."""
    fit = check_arguments(args)
    os.makedirs(args.out, exist_ok=True)
    res = calibrate(args.dr, args.t_end, fit, args.steps, args.lr, args.kernel, fd_step=args.fd_step,
                    baseline=not args.no_baseline, transfer=not args.no_transfer,
                    progress=lambda m: print(m, flush=True))
    path = os.path.join(args.out, "calibration.json")
    with open(path, "w") as f:
        json.dump(res, f, indent=1)
    print(f"best loss {res['best']['loss']:.5f} at " + ", ".join(f"{k} {res['best']['params'][k]:.4g}" for k in fit)
          + (f"; baseline {res['baseline']['best_loss']:.5f}" if "baseline" in res else "")
          + f"; {res['fit_s']:.0f} s; wrote {path}")
    return 0


def main(argv=None) -> int:
    """``python -m jaxsph.calibrate``: parse ``argv`` and run."""
    p = argparse.ArgumentParser(prog="calibrate", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return run_from_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
