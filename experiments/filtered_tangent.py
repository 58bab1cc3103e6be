"""Full-run sensitivities of the case-1 front loss by a filtered tangent: ``python experiments/filtered_tangent.py``.

A measurement for the calibration's gradient, not a package feature. The tangent of the particles'
positions, velocities and densities is carried forward (``jax.jvp``, one tangent per parameter, batched by
``jax.vmap``) frame by frame. After each frame of ``dt_out`` it is smoothed ``passes`` times by a Shepard
average over the fluid neighbours, ``v_i <- (W0 v_i + sum_j W_ij v_j) / (W0 + sum_j W_ij)``. The smoothing
damps the particle-scale components of the tangent, which grow exponentially in a chaotic particle flow,
and keeps the large-scale response. With ``passes = 0`` this is the exact forward-mode derivative.

The parameters are ``z = (h_ratio, log10 nu, kernel_weight)`` of the cubic/Wendland blend. The loss is
``calibrate.front_error`` of the soft front (its mean squared relative error against the case-1 data). The gradient
``sum_k dL/dfront_k dfront_k/dz`` is compared with central differences of the full-run loss with the large
steps ``STEPS``: the cosine is taken with each parameter in units of its step. Writes
``experiments/results/filtered_tangent.json``.
"""

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxsph import koshizuka_oka  # noqa: E402
from jaxsph.calibrate import front_error, front_model, smooth_front  # noqa: E402
from jaxsph.neighbours import build_neighbours  # noqa: E402
from jaxsph.operators import gather, make_pairs  # noqa: E402
from jaxsph.particles import FLUID  # noqa: E402
from jaxsph.simulate import rollout  # noqa: E402
from jaxsph.step import Params, State, kernel_and_h, make_step, with_neighbours  # noqa: E402

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")
STEPS = np.array([0.05, 0.5, 0.1])
NAMES = ("h_ratio", "log10_nu", "kernel_weight")


def to_params(z):
    return Params(z[0], 10.0 ** z[1], z[2])


def _fields(P):
    return (P.pos, P.vel, P.rho, P.mass)


def _smooth(pairs, fluid, v, passes):
    w = jnp.where(pairs.valid & gather(fluid, pairs.idx), pairs.w, 0.0)
    den = pairs.w0 + jnp.sum(w, axis=1)
    for _ in range(passes):
        nb = gather(v, pairs.idx)
        v = (pairs.w0 * v + (jnp.einsum("ik,ikd->id", w, nb) if v.ndim == 2 else jnp.sum(w * nb, axis=1))) / (
            den[:, None] if v.ndim == 2 else den)
    return jnp.where(fluid[:, None] if v.ndim == 2 else fluid, v, 0.0)


def tangent_fronts(model, z0, passes: int, every: int = 1):
    """``(front (F,), dfront/dz (F, 3))`` along the run at ``z0``, the tangent smoothed ``passes`` times after
    every ``every``-th frame."""
    step = make_step(model.physics, model.grid, model.dt)
    dr = model.scene.dr

    def start(z):
        p = to_params(z)
        P0 = model.scene.particles(p.h_ratio, model.capacity, None, p.kernel_weight)
        return with_neighbours(State(P0, jnp.zeros(())), model.physics, model.grid, p)

    def frame(carry, k):
        state, tangent = carry

        def f(fields, z):
            P = eqx.tree_at(lambda q: (q.pos, q.vel, q.rho, q.mass), state.particles, fields)
            new = rollout(step, State(P, state.t, state.neighbours, state.coarse), to_params(z), model.n_sub)[0]
            return _fields(new.particles), new

        def one(t_fields, t_z):
            _, t_new, new = jax.jvp(f, (_fields(state.particles), z0), (t_fields, t_z), has_aux=True)
            return t_new, new

        t_new, new = jax.vmap(one, out_axes=(0, None))(tangent, jnp.eye(3))
        P = new.particles
        kernel, h, radius = kernel_and_h(model.physics, to_params(z0))
        pairs = make_pairs(P.pos, build_neighbours(P.pos, P.mask, radius, model.grid), kernel, h)
        fl = P.kind == FLUID
        pos_t, vel_t, rho_t, mass_t = t_new
        due = (k + 1) % every == 0
        sm = jax.vmap(lambda v: jnp.where(due, _smooth(pairs, fl, v, passes), v))
        t_new = (sm(pos_t), sm(vel_t), sm(rho_t), mass_t)
        dfront = jax.vmap(lambda t: jax.jvp(lambda x: smooth_front(x, P.kind, dr), (P.pos,), (t,))[1])(t_new[0])
        return (new, t_new), (smooth_front(P.pos, P.kind, dr), dfront)

    @jax.jit
    def run():
        s0 = start(z0)
        t0 = jax.vmap(lambda t: jax.jvp(lambda z: _fields(start(z).particles), (z0,), (t,))[1])(jnp.eye(3))
        _, (fronts, dfronts) = jax.lax.scan(frame, (s0, t0), jnp.arange(len(model.t) - 1))
        f0 = smooth_front(s0.particles.pos, s0.particles.kind, dr)
        return jnp.concatenate([f0[None], fronts]), jnp.concatenate([jnp.zeros((1, 3)), dfronts])

    return run()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dr", type=float, default=0.008)
    ap.add_argument("--t-end", type=float, default=0.42)
    ap.add_argument("--passes", default="0,1,2", help="smoothing passes per frame to compare")
    ap.add_argument("--every", type=int, default=1, help="smooth after every N-th frame only")
    ap.add_argument("--at", default="1.2,-6,0.5", help="the point z = h_ratio,log10 nu,kernel_weight")
    ap.add_argument("--out", default=os.path.join(OUT, "filtered_tangent.json"))
    args = ap.parse_args()
    z0 = jnp.array([float(v) for v in args.at.split(",")])
    scene = koshizuka_oka(dr=args.dr, kernel="cubic+wendland")
    model = front_model(scene, args.t_end, tol=1e-8)
    error = front_error(model, "ko1996_front_pysph")
    lossz = jax.jit(lambda z: error(model(to_params(z))[0]))
    fd = np.array([float((lossz(z0 + e) - lossz(z0 - e)) / (2 * s)) for s, e in zip(STEPS, np.diag(STEPS))])
    rows = []
    for passes in (int(p) for p in args.passes.split(",")):
        t0 = time.perf_counter()
        fronts, dfronts = tangent_fronts(model, z0, passes, args.every)
        dloss = jax.grad(error)(fronts)
        g = np.asarray(dloss @ dfronts)
        gs, fs = g * STEPS, fd * STEPS
        cos = float(gs @ fs / (np.linalg.norm(gs) * np.linalg.norm(fs)))
        rows.append({"passes": passes, "gradient": dict(zip(NAMES, map(float, g))), "cosine": cos,
                     "run_s": time.perf_counter() - t0})
        print(f"passes {passes}: gradient {g}, FD {fd}, cosine {cos:.3f}", flush=True)
    out = {"dr": args.dr, "t_end": args.t_end, "every": args.every, "at": dict(zip(NAMES, map(float, z0))),
           "steps": (len(model.t) - 1) * model.n_sub, "parameters": NAMES,
           "fd_step": dict(zip(NAMES, map(float, STEPS))), "fd": dict(zip(NAMES, map(float, fd))), "rows": rows}
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
