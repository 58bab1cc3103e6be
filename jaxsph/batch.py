"""Several particle spacings in compiled batches (``jax.vmap`` over a member axis sharded over the devices).

Scenes of one case at different spacings have different particle counts, smoothing lengths and time steps.
``run_spacings`` runs them in batches of neighbouring spacings, two to a batch (``batch_groups``), so that a
member is padded to a size and stepped at a time step near its own. The members of a batch run together by

- padding every scene's particles to a common capacity (padding rows take part in nothing);
- one neighbour grid for all, in lattice units: each member's search reads its positions over its own ``dr``
  (``step.Params.length_unit``), so every member has the same cells (the kernel support in spacings) and the
  same neighbour counts (``lattice_grid``);
- one time step, the batch's finest spacing's (a coarser member is then run at a smaller Courant number than
  it would be alone);
- the smoothing length as data: the step computes ``h = h_ratio * dr_ref`` with ``dr_ref`` the finest
  spacing, so member ``k`` gets ``h_ratio * dr_k / dr_ref``; masses (eq. 9) come from each scene.

A capacity that one member exceeds grows for its whole batch and the frame is re-run (as ``simulate`` does). The
member axis is sharded over every available device (``sweep.Members``), so several GPUs (or hosts) each run
their share of the spacings in the same call. ``run_spacings(..., batched=False)`` runs the same members one
after the other with the same grid and time step: the batched program sums in another order, so the two agree to
round-off over a short run (tested) and drift apart as the flow amplifies it (docs/performance.md).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .neighbours import Grid, make_grid
from .simulate import diagnostics, physics_for, rollout, setup
from .step import Params, State, make_step, with_coarse
from .sweep import Members

__all__ = ["BatchResult", "run_spacings", "batch_groups", "lattice_grid"]


@dataclass
class BatchResult:
    """Per-spacing series at the common frame times ``t`` (``(n_frames + 1,)`` [s]): ``front``,
    ``height_left``, ``height_gauge`` (each ``(n_spacings, n_frames + 1)`` [m]), in the order of the spacings
    given; ``runtime_s`` (excluding compilation) and ``compile_s`` of all batches; ``scenes``; ``groups``: the
    members of each batch (indices); per member: ``dt`` ``(n_spacings,)`` [s] (its batch's), ``cg_iterations``
    (one array of its steps each) and ``grids`` (its batch's grid at the end, in lattice units, its capacities
    grown where they overflowed)."""

    scenes: list
    t: np.ndarray
    front: np.ndarray
    height_left: np.ndarray
    height_gauge: np.ndarray
    dt: np.ndarray
    runtime_s: float
    compile_s: float
    cg_iterations: list
    batched: bool
    groups: list
    grids: list

    def errors(self, k: int) -> list[dict]:
        """Errors of member ``k`` against every data file of its scene (as ``Result.errors``)."""
        from .diagnostics import compare, datasets_for

        s = self.scenes[k]
        out = []
        for d in datasets_for(s.name):
            series = self.front[k] if d.quantity == "front" else self.height_left[k]
            e = compare(d, self.t, series, s.column)
            if e is not None:
                out.append(e)
        return out


def lattice_grid(scenes, t_end: float) -> Grid:
    """One neighbour grid for every scene in its own lattice units (lengths over its ``dr``): the union of their
    grids, with cells of ``support * h_ratio`` lattice spacings and the capacities of one lattice, which every
    member shares (``step.Params.length_unit``)."""
    grids = [s.grid(t_end) for s in scenes]
    lo = np.min([np.asarray(g.origin) / s.dr for g, s in zip(grids, scenes)], axis=0)
    hi = np.max([(np.asarray(g.origin) + g.cell * np.asarray(g.shape)) / s.dr for g, s in zip(grids, scenes)], axis=0)
    cell = max(g.cell / s.dr for g, s in zip(grids, scenes))
    return make_grid(lo, hi, cell, 1.0)


def batch_groups(drs) -> list[list[int]]:
    """The batches of a sweep over the spacings ``drs``: neighbours in spacing, two to a batch (three in the
    last when the count is odd), so that each batch pads its members to a similar size and time step."""
    order = [int(k) for k in np.argsort(drs)]
    groups = [order[i:i + 2] for i in range(0, len(order), 2)]
    if len(groups) > 1 and len(groups[-1]) == 1:
        last = groups.pop()
        groups[-1] += last
    return groups


def run_spacings(scene_fn, drs, t_end: float, dt_out: float = 0.005, cfl: float | None = None, batched: bool = True,
                 progress: bool = False, grid: Grid | None = None, max_regrow: int = 8, **physics_kw) -> BatchResult:
    """Run ``scene_fn(dr=d)`` for every ``d`` in ``drs`` to ``t_end`` in batches of similar spacings
    (``batch_groups``), each batch one ``jax.vmap`` call (or its members one after the other with
    ``batched=False``) with a common capacity, grid and time step, its finest member's. The wall guard
    (``step.Physics.walls``) is off: its wall lines depend on the spacing. The members run the paper's wall rows
    (``wall="source"``): the default walls read the spacing through ``Physics.dr`` (the position flag's volume),
    which the members share.

    ``grid``: the common neighbour grid in lattice units (default: ``lattice_grid`` of each batch). When a member
    exceeds a cell, neighbour or surface-row capacity in a frame, the frame is thrown away for every member of its
    batch, the capacities that overflowed are grown (``Grid.grown``), the frame is compiled again and re-run, as
    ``simulate`` does; at most ``max_regrow`` times, then ``RuntimeError``. Batched and unbatched runs grow alike,
    so they end on the same capacities."""
    drs = [float(d) for d in drs]
    if len(drs) < 1 or min(drs) <= 0:
        raise ValueError(f"drs: need at least one positive spacing, got {drs!r}")
    physics_kw = {"wall": "source", **physics_kw}
    if physics_kw["wall"] == "hydrostatic" and len(set(drs)) > 1:
        raise ValueError("wall: 'hydrostatic' reads the spacing through Physics.dr, which a batch of spacings shares; "
                         "run_spacings takes wall='source' or 'neumann'")
    scenes = [scene_fn(dr=d) for d in drs]
    groups = batch_groups(drs)
    n_frames = setup(scenes[0], t_end, dt_out, cfl, **physics_kw)[0]  # the same in every batch
    series = np.zeros((len(scenes), 3, n_frames + 1))
    dt, cg, grids = np.zeros(len(scenes)), [None] * len(scenes), [None] * len(scenes)
    runtime = compile_s = 0.0
    for g in groups:
        if progress:
            print(f"[batch] spacings {', '.join(f'{drs[k]:g}' for k in g)} m ({'one vmap call' if batched else 'one by one'})",
                  flush=True)
        run = _run_batch([scenes[k] for k in g], t_end, dt_out, cfl, batched, progress, grid, max_regrow, physics_kw)
        for j, k in enumerate(g):
            series[k], dt[k], cg[k], grids[k] = run["series"][j], run["dt"], run["cg"][j], run["grid"]
        runtime += run["runtime"]
        compile_s += run["compile"]
        t = run["t"]  # the same frame times in every batch (to round-off)
    return BatchResult(scenes, t, series[:, 0], series[:, 1], series[:, 2], dt, runtime, compile_s, cg, batched,
                       groups, grids)


def _run_batch(scenes, t_end, dt_out, cfl, batched, progress, grid, max_regrow, physics_kw) -> dict:
    """One batch of ``run_spacings``: its members' series ``(m, 3, n_frames + 1)``, CG iterations, ``dt``, the grid
    it ended on, run and compile time."""
    fine = min(scenes, key=lambda s: s.dr)
    n_frames, n_sub, dt = setup(fine, t_end, dt_out, cfl, **physics_kw)
    cap = max(s.counts()["total"] for s in scenes)
    grid = grid or lattice_grid(scenes, t_end)
    # the wall guard's lines differ from member to member (each spacing has its own wall rows), and
    # Physics is shared: batched runs go without it (``step.Physics.walls``)
    physics = physics_for(fine, **{"walls": None, **physics_kw})
    params = [Params(s.h_ratio * s.dr / fine.dr, s.nu, s.kernel_weight, length_unit=s.dr) for s in scenes]
    states = [with_coarse(State(s.particles(s.h_ratio, cap, None, s.kernel_weight), jnp.zeros(())), physics)
              for s in scenes]
    stack = lambda xs: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    # batched: the member axis sharded over every device (padded to a multiple of their count)
    members = [Members(len(scenes)).put((stack(states), stack(params)))] if batched else list(zip(states, params))
    compile_s = 0.0

    def compiled(grid):
        nonlocal compile_s
        t0 = time.perf_counter()
        frame = _frame(make_step(physics, grid, dt), n_sub)
        fn = jax.jit(jax.vmap(frame) if batched else frame).lower(*members[0]).compile()
        compile_s += time.perf_counter() - t0
        return fn

    fn = compiled(grid)
    frames = [[m[0].particles] for m in members]  # the particles of every frame (not the lists)
    its = [[] for _ in members]
    runtime, regrows, f = 0.0, 0, 0
    while f < n_frames:
        t0 = time.perf_counter()
        outs = [fn(st, p) for st, p in members]
        flags = [jax.tree_util.tree_map(np.asarray, o[1:]) for o in outs]
        runtime += time.perf_counter() - t0
        overflow = [any(bool(np.any(fl[1][q])) for fl in flags) for q in range(3)]  # cells, neighbours, surface
        if any(overflow):
            if regrows >= max_regrow:
                raise RuntimeError(f"frame {f}: capacity still overflowing after {regrows} re-allocations in a batched "
                                   f"run (cell_capacity={grid.cell_capacity}, max_neighbours={grid.max_neighbours}): "
                                   "a member has blown up; run it with simulate to see why")
            grid = grid.grown(*overflow)
            regrows += 1
            if progress:
                print(f"[batch] frame {f}: capacity exceeded, re-allocated to cell_capacity={grid.cell_capacity}, "
                      f"max_neighbours={grid.max_neighbours}, surface_share={grid.surface_share:.3g}; frame re-run",
                      flush=True)
            fn = compiled(grid)
            continue
        if any(np.any(fl[2]) for fl in flags):
            raise RuntimeError(f"frame {f}: non-finite values in a batched run (run the spacing with simulate)")
        for j, (out, fl) in enumerate(zip(outs, flags)):
            st = out[0]
            members[j] = (st, members[j][1])
            frames[j].append(st.particles)
            its[j].append(fl[0])
        f += 1
        if progress and f % max(1, n_frames // 10) == 0:
            print(f"[batch] frame {f}/{n_frames}  {runtime:.1f} s", flush=True)
    # diagnostics per member (static shapes depend on each scene's spacing)
    series = np.zeros((len(scenes), 3, n_frames + 1))
    for k, s in enumerate(scenes):
        diag = jax.jit(lambda P, s=s: diagnostics(P, s)[:3])
        for f in range(n_frames + 1):
            P = jax.tree_util.tree_map(lambda a: a[k], frames[0][f]) if batched else frames[k][f]
            series[k, :, f] = np.asarray(diag(P))
    cg = [np.concatenate([np.asarray(i[k] if batched else i).ravel() for i in (its[0] if batched else its[k])])
          for k in range(len(scenes))]
    return {"series": series, "cg": cg, "dt": dt, "grid": grid, "runtime": runtime, "compile": compile_s,
            "t": np.arange(n_frames + 1) * n_sub * dt}


def _frame(step, n_sub: int):
    """One frame of one member: ``(state, params) -> (state, CG iterations per step, (cell, neighbour, surface)
    overflow, non-finite)``."""

    def frame(state, p):
        state, info = rollout(step, state, p, n_sub)
        overflow = (jnp.any(info.cell_overflow), jnp.any(info.neighbour_overflow), jnp.any(info.surface_overflow))
        return state, info.cg_iterations, overflow, jnp.any(info.nonfinite)

    return frame
