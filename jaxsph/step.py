"""The ISPH time step (two-step projection, Shao & Lo 2003), as a pure function ``state -> state``.

One step, eqs. (11)-(16) of the paper:

1. predictor: ``r* = r_t + (u_t + g dt) dt``; neighbours and summation density ``rho*`` at ``r*`` (eq. 10);
   ``u* = u_t + (nu lap u_t + g) dt``, the viscous term (a viscous scene only) summed over the pairs at ``r*``;
2. free surface ``rho* < beta rho0`` (eq. 17);
3. PPE ``div(grad p / rho) = s`` solved matrix-free by CG: the paper's source ``s = (rho0 - rho*) / (rho0 dt^2)``
   (eq. 14), or that of the density integrated by continuity (``Physics.source``);
4. corrector ``u_{t+1} = u* - (grad p / rho) dt`` (eqs. 13, 15, gradient by eq. 7);
5. positions ``r_{t+1} = r_t + (u_{t+1} + u_t) dt / 2`` (eq. 16).

The default free surface (``Physics.surface = "extrapolated"``, module ``surface``) takes the surface particles'
pressure from the PPE's unknowns (zero half a spacing outside them) and writes eq. (7) and the divergence with
``rho0``, which makes them an adjoint pair: the pressure does no work on a divergence-free flow. The paper's
(``"paper"``) sets p = 0 on the surface particles and divides by ``rho*``.

The paper's eqs. (11)-(12) evaluate ``nu lap u_t`` at ``r_t`` and move ``r*`` by it too. Here every sum of a
step runs over one neighbour list, built at ``r*``: ``r*`` leaves out the viscous displacement
``nu lap u_t dt^2`` (for water about 1e-5 of a spacing per step), and ``lap u_t`` is summed at positions ``u dt``
from ``r_t`` (up to 0.5 h in case 1), a first-order difference like the predictor's own. It saves a second search
and pair pass per step (docs/performance.md).

Walls and dummies keep their velocity; a moving wall (a gate) is advanced by it. What a scene does not
need is not traced: no viscosity means no viscous term, no gate means no moving-wall update.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .kernels import Kernel
from .neighbours import Grid, Neighbours, build_neighbours
from .operators import density, divergence, gather, make_pairs, pressure_gradient, shepard_average, viscous_acceleration
from .particles import DUMMY, FLUID, PAD, WALL, Particles
from .pressure import Aggregates, assemble_ppe, complete_supports, solve_ppe, unknowns
from .surface import (DELTA, EDGE, FLAGS, SURFACES, extrapolation, flat_gradient, flat_weight, free_surface,
                      pressure_factor, surface_factor)

#: the PPE source terms (``Physics.source``)
SOURCES = ("density", "mixed", "continuity")
#: the wall pressures (``Physics.wall``): the PPE's source on the wall rows, or the Neumann condition at the wall
WALL_PRESSURES = ("source", "neumann", "hydrostatic")
#: the continuity source's relaxation factor when none is given (``Physics.relaxation``)
RELAXATION = 0.3
#: the fraction of the continuity density's error ``rho0 - rho_c`` that one step's PPE removes. Removing all
#: of it (1) lets the approximate projection's error overshoot from step to step: a period-2 pressure
#: oscillation that gains energy at small time steps and fine spacings (docs/decisions.md)
DENSITY_CORRECTION = 0.5

#: the share of the predicted velocity's divergence that one step's continuity source removes when its density terms
#: relax over a time (``Physics.density_time``). The projection is approximate (the PPE's Laplacian is not the
#: divergence of eq. (7)'s gradient, least of all beside the walls): removing all of it lets the wall pressure
#: oscillate from step to step, with period 2 and a growing amplitude, at small time steps (docs/decisions.md)
DIVERGENCE_SHARE = 0.7

#: the relaxation time of the density terms with the hydrostatic walls, in ``sqrt(H / g)`` (``simulate.physics_for``;
#: ``H`` the water column's height): a time of the flow, not of the discretisation, so that the terms' share of a
#: step falls with the spacing and the time step (ten steps at H/dr = 40 and C = 0.35; docs/decisions.md)
DENSITY_TIME = 0.05

#: the default relative CG tolerance of the PPE (``Physics.tol``): the front and the density error of the dam
#: breaks are those of a 100x tighter solve, at 0.6 of its CG iterations (docs/decisions.md)
TOL = 1e-3

__all__ = ["TOL", "DENSITY_TIME", "DIVERGENCE_SHARE", "hydrostatic_walls", "SOURCES", "SURFACES", "WALL_PRESSURES", "neumann_walls", "RELAXATION", "DENSITY_CORRECTION", "pressure_system", "Physics", "Params", "State", "CoarseCache", "StepInfo", "make_step",
           "pressure_roughness", "time_step", "with_coarse", "kernel_and_h", "search"]


class Physics(eqx.Module):
    """Static model choices of the step (all fields static: a change recompiles; docs/method.md, docs/decisions.md).

    Attributes:
        kernel: the smoothing kernel (``kernels.Kernel``); dr: initial particle spacing [m].
        rho0: rest density [kg/m^3]; g: gravity [m/s^2], acting along -y.
        beta: free-surface threshold of eq. (17): a fluid or wall particle with ``rho* < beta rho0`` gets p = 0.
        viscous: include the laminar viscous term ``nu lap u`` (eq. 8).
        moving_walls: the scene has walls with prescribed motion (a gate), advanced by their velocity.
        tol: relative CG tolerance, stop at ``|b - A u| <= tol |b|``; maxiter: CG iteration limit.
        solver: ``"pcg"`` (preconditioned CG that reports its iterations) or ``"jax"``
            (``jax.scipy.sparse.linalg.cg``); see ``pressure.solve_ppe``.
        coarse: the aggregates of the two-level preconditioner (``pressure.Aggregates``); ``None``: Jacobi only.
        coarse_every: integer >= 1: with ``State.coarse``, ``A_c^-1`` is recomputed every ``coarse_every``
            steps and reused in between (a stale ``A_c`` changes the CG count, not ``p``).
        surface: one of ``SURFACES``. ``"extrapolated"`` (default, module ``surface``): the surface particles'
            pressure extrapolated to zero half a spacing outside them, its factor ``kappa`` in eq. (7), wet walls
            at the water line, eq. (7) and the divergence in ``rho0``. ``"paper"``: p = 0 on the surface particles.
        source: the PPE right-hand side, one of ``SOURCES``. ``"continuity"`` (default): ``(gamma (rho0 - rho_c)
            + omega rho_c dt div u* + alpha min(rho0 - rho*, 0)) / (rho0 dt^2)``, ``rho_c`` (``Particles.rho``)
            integrated by ``d rho / dt = -rho div u``, the shares from ``gamma``, ``divergence_share`` and
            ``alpha_at``; ``"density"`` (eq. 14): ``(rho0 - rho*) / (rho0 dt^2)``; ``"mixed"`` (Asai et al.
            2012): ``div u* / dt + alpha (rho0 - rho*) / (rho0 dt^2)``.
        relaxation: ``alpha`` in [0, 1] of the ``"mixed"`` (required) and ``"continuity"`` sources.
        tension: ``False`` (default): ``p <- max(p, 0)`` after the solve (as in MPS). ``True`` (the paper): the
            PPE's solution, negative where the source reads an expansion.
        wall: one of ``WALL_PRESSURES``: ``"hydrostatic"`` (default, ``hydrostatic_walls``), a PPE that still
            water solves; ``"source"`` (the paper's), wall rows with the PPE's source; ``"neumann"``, the Neumann
            condition at the wall (``neumann_walls``).
        flag: one of ``FLAGS`` (``surface.free_surface``): ``"position"`` (a cut-off support, not sparse water) or
            ``"density"`` (eq. 17); ``None`` (default): ``"position"`` with the hydrostatic walls, else ``"density"``.
        density_time: the relaxation time [s] of the continuity source's density terms, ``gamma = alpha =
            min(dt / density_time, 1)``, ``omega = DIVERGENCE_SHARE``; ``None``: ``DENSITY_CORRECTION``, ``alpha``
            and ``omega = 1`` per step. ``simulate.physics_for`` sets ``DENSITY_TIME sqrt(H / g)``.
        walls: ``(x_left, x_right, y_floor, y_top)`` [m]: the wall rows' centre lines and the wall top of a
            rectangular tank (set by ``simulate.physics_for``); ``None``: no guard. Fluid whose step would cross
            a wall row from inside is stopped half a spacing inside, its velocity into the wall removed, and
            counted in ``StepInfo.wall_stops``.
    """

    kernel: Kernel
    dr: float = eqx.field(static=True)
    rho0: float = eqx.field(static=True, default=1000.0)
    g: float = eqx.field(static=True, default=9.81)
    beta: float = eqx.field(static=True, default=0.98)
    viscous: bool = eqx.field(static=True, default=True)
    moving_walls: bool = eqx.field(static=True, default=False)
    tol: float = eqx.field(static=True, default=TOL)
    maxiter: int = eqx.field(static=True, default=2000)
    solver: str = eqx.field(static=True, default="pcg")
    coarse: Aggregates | None = eqx.field(static=True, default=None)
    coarse_every: int = eqx.field(static=True, default=1)
    surface: str = eqx.field(static=True, default="extrapolated")
    source: str = eqx.field(static=True, default="continuity")
    relaxation: float | None = eqx.field(static=True, default=None)
    tension: bool = eqx.field(static=True, default=False)
    wall: str = eqx.field(static=True, default="hydrostatic")
    flag: str | None = eqx.field(static=True, default=None)
    density_time: float | None = eqx.field(static=True, default=None)
    walls: tuple[float, float, float, float] | None = eqx.field(
        static=True, default=None, converter=lambda w: None if w is None else tuple(float(v) for v in w))

    def __post_init__(self):
        if self.flag is None:
            self.flag = "position" if self.wall == "hydrostatic" else "density"

    def __check_init__(self):
        if isinstance(self.coarse_every, bool) or not isinstance(self.coarse_every, int) or self.coarse_every < 1:
            raise ValueError(f"coarse_every: must be an integer >= 1 (steps), got {self.coarse_every!r}")
        if self.source not in SOURCES:
            raise ValueError(f"source: {self.source!r} is not one of {SOURCES}")
        if self.wall not in WALL_PRESSURES:
            raise ValueError(f"wall: {self.wall!r} is not one of {WALL_PRESSURES}")
        if self.flag not in FLAGS:
            raise ValueError(f"flag: {self.flag!r} is not one of {FLAGS}")
        if self.surface not in SURFACES:
            raise ValueError(f"surface: {self.surface!r} is not one of {SURFACES}")
        if self.wall == "hydrostatic" and (self.surface != "extrapolated" or self.flag != "position"
                                           or self.source != "continuity"):
            raise ValueError("wall: 'hydrostatic' (the default) needs surface='extrapolated' (it completes the surface "
                             "rows' supports), flag='position' (with eq. (17)'s flag its wall pressure is as noisy as "
                             "the wall rows') and source='continuity' (its density terms); wall='source' for the others")
        if self.density_time is not None and self.relaxation is not None:
            raise ValueError("density_time: sets the relaxation of both density terms; leave relaxation=None")
        if self.density_time is not None and self.source != "continuity":
            raise ValueError("density_time: only the 'continuity' PPE source has density terms to relax")
        if self.density_time is not None and (isinstance(self.density_time, bool)
                                              or not isinstance(self.density_time, (int, float))
                                              or not 0.0 < self.density_time < math.inf):
            raise ValueError(f"density_time: {self.density_time!r} outside the allowed range (0, inf) s")
        if self.relaxation is not None:
            if self.source == "density":
                raise ValueError("relaxation: only the 'mixed' and 'continuity' PPE sources take a relaxation factor")
            if isinstance(self.relaxation, bool) or not isinstance(self.relaxation, (int, float)) \
                    or not 0.0 <= self.relaxation <= 1.0:
                raise ValueError(f"relaxation: {self.relaxation!r} outside the allowed range [0, 1]")
        elif self.source == "mixed":
            raise ValueError("relaxation: the 'mixed' PPE source needs a relaxation factor alpha in [0, 1]")

    def gamma(self, dt: float) -> float:
        """The share of ``rho0 - rho_c`` that one step's continuity source removes: ``min(dt / density_time, 1)``,
        or ``DENSITY_CORRECTION`` without a ``density_time``."""
        return DENSITY_CORRECTION if self.density_time is None else min(dt / self.density_time, 1.0)

    def divergence_share(self) -> float:
        """The share of ``div u*`` that one step's continuity source removes: ``DIVERGENCE_SHARE`` with a
        ``density_time``, 1 without."""
        return 1.0 if self.density_time is None else DIVERGENCE_SHARE

    def alpha_at(self, dt: float) -> float:
        """The share of the summation density's compression that one step's source removes: ``min(dt / density_time,
        1)``, or ``alpha`` without a ``density_time``."""
        return self.alpha if self.density_time is None else min(dt / self.density_time, 1.0)

    @property
    def alpha(self) -> float:
        """The relaxation factor in effect (``relaxation``, or ``RELAXATION`` for the continuity source)."""
        if self.relaxation is not None:
            return float(self.relaxation)
        return RELAXATION if self.source == "continuity" else 0.0


class Params(eqx.Module):
    """Continuous, traced (differentiable) model parameters.

    Attributes:
        h_ratio: smoothing length over spacing, ``h = h_ratio * dr`` (paper: 1.2).
        nu: kinematic viscosity [m^2/s] (water: 1e-6); unused by an inviscid scene.
        kernel_weight: weight ``w`` of a blended kernel ``(1 - w) W_a + w W_b`` (``Kernel("a+b")``);
            unused otherwise.
        length_unit: the unit [m] in which the neighbour search reads positions and the grid (1: metres). A
            batch of spacings searches each member in its own lattice units (``batch.run_spacings``), where
            every member has the same cells and neighbour counts. Carries no gradient.
    """

    h_ratio: Float[Array, ""]
    nu: Float[Array, ""]
    kernel_weight: Float[Array, ""]
    length_unit: Float[Array, ""]

    def __init__(self, h_ratio=1.2, nu=1e-6, kernel_weight=0.0, length_unit=1.0):
        self.h_ratio = jnp.asarray(h_ratio, dtype=jnp.result_type(float))
        self.nu = jnp.asarray(nu, dtype=jnp.result_type(float))
        self.kernel_weight = jnp.asarray(kernel_weight, dtype=jnp.result_type(float))
        self.length_unit = jnp.asarray(length_unit, dtype=jnp.result_type(float))


class State(eqx.Module):
    """Simulation state: the particles, the time and, optionally, carried solver data.

    Attributes:
        particles: the ``Particles``.
        t: time [s].
        coarse: ``None``, or the PPE preconditioner's coarse matrix (``CoarseCache``), kept for
            ``Physics.coarse_every`` steps (``with_coarse`` starts it).
    """

    particles: Particles
    t: Float[Array, ""]
    coarse: "CoarseCache | None" = None


class CoarseCache(eqx.Module):
    """The coarse matrix of the PPE preconditioner carried between steps (``Physics.coarse_every``):
    ``inv`` ``(n_c, n_c)`` ``A_c^-1`` and ``age``, steps since it was computed (a state started with
    ``age = coarse_every`` computes it in its first step)."""

    inv: Float[Array, "c c"]
    age: Int[Array, ""]


class StepInfo(eqx.Module):
    """What one step reports (all scalars).

    Attributes:
        cg_iterations, cg_residual, cg_converged: the CG outcome (``pressure.SolveInfo``; relative residual).
        cfl: ``max |u| dt / h`` over fluid particles.
        density_error: ``max (rho* - rho0) / rho0`` over fluid particles off the free surface (the largest
            compression of the summation density, whichever density the PPE source uses).
        density_error_mean: the mean of ``|rho* - rho0| / rho0`` over the same particles.
        n_free_surface: fluid particles on the free surface.
        overflow: a neighbour or cell capacity was exceeded: the step must be re-run with larger buffers.
        outside: a particle was outside the grid at ``r*``.
        removed: fluid particles that left the grid in this step and were turned into padding.
        radius_too_large: the search radius exceeded the cell size.
        nonfinite: NaN/Inf in the new state;  nonfinite_what: bits 1 position, 2 velocity, 4 pressure.
        n_nonfinite: particles with a non-finite value.
        density_error_abs: ``max |rho* - rho0| / rho0`` over fluid particles off the free surface.
        cell_overflow, neighbour_overflow, surface_overflow: which capacity ``overflow`` refers to (the second
            also: a surface row with more donors than its ``surface.donor_slots``; the last: more surface particles
            than ``Grid.surface_rows``).
        wall_stops: fluid particles stopped at a wall face in this step (``Physics.walls``).
        pressure_roughness: the RMS of ``p_i - <p>_i`` [Pa] over the fluid particles off the free surface,
            ``<p>_i`` the Shepard average of the fluid and wall neighbours' pressure at ``r*``
            (``pressure_roughness``): particle-scale noise, 0 for a linear field.
    """

    cg_iterations: Int[Array, ""]
    cg_residual: Float[Array, ""]
    cg_converged: Bool[Array, ""]
    cfl: Float[Array, ""]
    density_error: Float[Array, ""]
    density_error_mean: Float[Array, ""]
    n_free_surface: Int[Array, ""]
    overflow: Bool[Array, ""]
    outside: Bool[Array, ""]
    removed: Int[Array, ""]
    radius_too_large: Bool[Array, ""]
    nonfinite: Bool[Array, ""]
    nonfinite_what: Int[Array, ""]
    n_nonfinite: Int[Array, ""]
    density_error_abs: Float[Array, ""]
    cell_overflow: Bool[Array, ""]
    neighbour_overflow: Bool[Array, ""]
    surface_overflow: Bool[Array, ""]
    wall_stops: Int[Array, ""]
    pressure_roughness: Float[Array, ""]


def pressure_roughness(pairs, p, vol, kind, over) -> Float[Array, ""]:
    """``sqrt(mean_i (p_i - <p>_i)^2)`` [units of ``p``] over the particles ``over`` ``(n,)``, with ``<p>_i`` the
    Shepard average (``operators.shepard_average``) of the fluid and wall neighbours' ``p`` (volumes ``vol``):
    zero for a pressure linear in space on a full support, the size of its particle-scale noise otherwise."""
    vol = jnp.where((kind == FLUID) | (kind == WALL), vol, 0.0)
    dev = jnp.where(over, p - shepard_average(pairs, p, vol), 0.0)
    return jnp.sqrt(jnp.sum(dev**2) / jnp.maximum(jnp.sum(over), 1))


#: a moving wall advances at most this fraction of ``h`` per step (``time_step``)
GATE_CFL = 0.5


def time_step(h: float, velocity: float, nu: float, viscous: bool, cfl: float = 0.2,
              wall_speed: float | None = None) -> float:
    """The time-step rule: ``dt = min(cfl h / U, GATE_CFL h / V, 0.125 h^2 / nu)`` [s].

    Args:
        h: smoothing length [m].
        velocity: ``U``, the largest fluid speed expected [m/s] (dam break: the Ritter speed ``2 sqrt(g H)``).
        nu: kinematic viscosity [m^2/s];  viscous: apply the explicit viscous limit ``0.125 h^2 / nu``.
        cfl: the Courant number.
        wall_speed: ``V``, the speed of a moving wall (a gate) [m/s], or ``None``. A gate slides along the
            fluid: it needs a bounded displacement per step, not the fluid's CFL margin, which would make
            dt small enough for the paper's PPE source to turn stiff (docs/decisions.md).
    """
    dt = cfl * h / velocity
    if wall_speed:
        dt = min(dt, GATE_CFL * h / wall_speed)
    if viscous and nu > 0:
        dt = min(dt, 0.125 * h * h / nu)
    return dt


def kernel_and_h(physics: Physics, params: Params):
    """The kernel (a blend with the traced weight), ``h = h_ratio dr`` and the support radius."""
    kernel = physics.kernel
    if kernel.is_blend:
        kernel = eqx.tree_at(lambda k: k.weight, kernel, params.kernel_weight)
    h = params.h_ratio * physics.dr
    return kernel, h, kernel.support * h


def search(pos, mask, radius, grid: Grid, params: Params) -> Neighbours:
    """``build_neighbours`` with positions and radius in ``params.length_unit`` (the grid is in that unit)."""
    unit = params.length_unit
    return build_neighbours(pos / unit, mask, radius / unit, grid)


def with_coarse(state: State, physics: Physics) -> State:
    """``state`` with a ``CoarseCache`` due in its first step when ``Physics.coarse_every > 1`` (else as is)."""
    if physics.coarse is None or physics.coarse_every == 1:
        return state
    nc = physics.coarse.count
    cache = CoarseCache(jnp.zeros((nc, nc), state.particles.pos.dtype),
                        jnp.asarray(physics.coarse_every, jnp.int32))
    return State(state.particles, state.t, cache)


def make_step(physics: Physics, grid: Grid, dt: float):
    """The pure step function ``step(state, params) -> (state, info)`` for a fixed ``dt`` [s]."""

    def step(state: State, params: Params):
        P = state.particles
        kernel, h, radius = kernel_and_h(physics, params)
        gvec = jnp.array([0.0, -physics.g], P.pos.dtype)
        fl = P.kind == FLUID
        fluid = fl[:, None]
        mask = P.mask

        u_grav = jnp.where(fluid, P.vel + gvec * dt, P.vel)
        if physics.moving_walls:
            r_star = jnp.where(fluid | P.moving[:, None], P.pos + u_grav * dt, P.pos)
        else:
            r_star = jnp.where(fluid, P.pos + u_grav * dt, P.pos)

        nb = search(r_star, mask, radius, grid, params)
        pairs = make_pairs(r_star, nb, kernel, h)
        rho_star = density(pairs, P.mass)
        u_star = u_grav
        if physics.viscous:
            visc = viscous_acceleration(pairs, P.vel, rho_star, P.mass, params.nu)
            u_star = jnp.where(fluid, u_grav + visc * dt, P.vel)
        cache = state.coarse
        model, system, b, refresh = pressure_system(physics, pairs, P, r_star, u_star, rho_star, dt, kernel,
                                                    params.h_ratio, cache, grid.surface_rows(P.capacity))
        free = model.free
        if cache is not None:
            cache = CoarseCache(system.coarse_inv, jnp.where(refresh, 1, cache.age + 1).astype(jnp.int32))
        p, solve = solve_ppe(system, b, P.p, physics.tol, physics.maxiter, physics.solver)
        if not physics.tension:
            p = jnp.maximum(p, 0.0)
        grad_p = model.gradient(p, fl | (p > 0) if physics.wall == "hydrostatic" else None)
        u_new = jnp.where(fluid, u_star - grad_p * dt, P.vel)
        pos_new = jnp.where(fluid, P.pos + 0.5 * (u_new + P.vel) * dt, r_star)  # eq. (16)
        stops = jnp.zeros((), jnp.int32)
        if physics.walls is not None:
            pos_new, u_new, stops = _stop_at_walls(physics.walls, 0.5 * physics.dr, fl, P.pos, pos_new, u_new)

        # a fluid particle thrown out of the neighbour grid (spray over the open top) is taken out of
        # the simulation: it becomes padding and is counted in ``removed`` (the driver reports it)
        lo = jnp.asarray(grid.origin, P.pos.dtype)
        hi = lo + grid.cell * jnp.asarray(grid.shape, P.pos.dtype)
        gone = fl & jnp.any((pos_new < lo) | (pos_new >= hi), axis=1)
        kind_new = jnp.where(gone, PAD, P.kind)
        rho_new = rho_star
        if physics.source == "continuity":  # rho0 again on the free surface, dummies and padding
            rho_new = P.rho * (1.0 - dt * model.divergence(u_new))
            reset = free | (kind_new == DUMMY) | (kind_new == PAD)
            if physics.wall == "hydrostatic":
                reset = reset | (kind_new == WALL)
            rho_new = jnp.where(reset, physics.rho0, rho_new)
        u_new = jnp.where(gone[:, None], 0.0, u_new)
        new = eqx.tree_at(lambda q: (q.pos, q.vel, q.rho, q.p, q.kind), P,
                          (pos_new, u_new, rho_new, p, kind_new))
        speed = jnp.where(fl, jnp.linalg.norm(u_new, axis=1), 0.0)
        derr = jnp.where(system.active & fl, (rho_star - physics.rho0) / physics.rho0, 0.0)
        bad_pos = ~jnp.all(jnp.isfinite(pos_new), axis=1)
        bad_vel = ~jnp.all(jnp.isfinite(u_new), axis=1)
        bad_p = ~jnp.isfinite(p)
        bad = bad_pos | bad_vel | bad_p
        cell_ovf, nb_ovf, outside = nb.cell_overflow, nb.neighbour_overflow, nb.outside
        if system.ext is not None:  # a surface row's donor slots are half the neighbour slots
            nb_ovf = nb_ovf | system.ext.donor_overflow
        surface_ovf = jnp.zeros((), bool) if system.ext is None else system.ext.overflow
        info = StepInfo(
            cg_iterations=solve.iterations,
            cg_residual=solve.residual,
            cg_converged=solve.converged,
            cfl=jnp.max(speed) * dt / h,
            density_error=jnp.max(derr),
            density_error_mean=jnp.sum(jnp.abs(derr)) / jnp.maximum(jnp.sum(system.active & fl), 1),
            n_free_surface=jnp.sum(free & fl).astype(jnp.int32),
            overflow=cell_ovf | nb_ovf | surface_ovf,
            outside=outside,
            removed=jnp.sum(gone).astype(jnp.int32),
            radius_too_large=nb.radius_too_large,
            nonfinite=jnp.any(bad),
            nonfinite_what=(1 * jnp.any(bad_pos) + 2 * jnp.any(bad_vel) + 4 * jnp.any(bad_p)).astype(jnp.int32),
            n_nonfinite=jnp.sum(bad).astype(jnp.int32),
            density_error_abs=jnp.max(jnp.abs(derr)),
            cell_overflow=cell_ovf,
            neighbour_overflow=nb_ovf,
            surface_overflow=surface_ovf,
            wall_stops=stops,
            pressure_roughness=pressure_roughness(pairs, p, P.mass / rho_star, P.kind, system.active & fl),
        )
        return State(new, state.t + dt, cache), info

    return step


class _SurfaceModel:
    """Eq. (7), the divergence and the surface rows of the PPE for ``Physics.surface`` (module ``surface``).

    ``"paper"``: eq. (7) and the divergence in ``rho*`` over every neighbour, p = 0 on the free surface.
    ``"extrapolated"``: both in ``rho0`` (an adjoint pair), dry boundary particles (walls and dummies whose
    pressure is no unknown's) left out of eq. (7), the surface particles' pressure extrapolated
    (``extrapolation``) and multiplied in eq. (7) by ``kappa`` (``surface_factor``), which also folds their
    source onto their donors in the PPE.
    """

    def __init__(self, physics: Physics, pairs, P: Particles, rho_star, free, kernel, h_ratio, rows: int):
        self.pairs, self.mass, self.free = pairs, P.mass, free
        self.extrapolation, self.kappa = None, 1.0
        if physics.surface == "paper":
            self.rho, self.force_mass = rho_star, P.mass
            return
        fl = P.kind == FLUID
        wet = gather(*unknowns(P.kind, P.wall_of, free))  # PoissonSystem.wet, before the system exists
        self.rho = jnp.full_like(rho_star, physics.rho0)
        self.force_mass = jnp.where(fl | wet, P.mass, 0.0)
        ext = extrapolation(pairs, P.mass, physics.rho0, free & fl, fl | wet, fl & ~free, DELTA * physics.dr, rows,
                            weigh=wet, edge=EDGE * flat_gradient(kernel, h_ratio, physics.dr))
        self.extrapolation = ext
        kappa = surface_factor(pressure_factor(kernel, h_ratio), ext.z / flat_weight(kernel, h_ratio, physics.dr))
        self.kappa = ext.per_particle(kappa.astype(rho_star.dtype), 1.0)  # (the lattice sums are float64)

    def gradient(self, p, exerts=None):
        """``(n, 2)`` eq. (7), ``grad p / rho``, with the surface rows' pressure times ``kappa`` (1 elsewhere);
        ``exerts`` ``(n,)``: the particles in the sum (default: fluid and wet boundary particles)."""
        mass = self.force_mass if exerts is None else jnp.where(exerts, self.mass, 0.0)
        return pressure_gradient(self.pairs, self.kappa * p, self.rho, mass)

    def divergence(self, vel):
        """``(n,)`` ``div u`` (``operators.divergence``)."""
        return divergence(self.pairs, vel, self.rho, self.mass)


def pressure_system(physics: Physics, pairs, P: Particles, r_star, u_star, rho_star, dt: float, kernel, h_ratio,
                    cache: CoarseCache | None = None, rows: int | None = None):
    """The PPE of one step at the predicted positions ``r*``: the free surface, the source of
    ``Physics.source`` and ``pressure.assemble_ppe``'s system with the surface rows of ``Physics.surface``.

    Returns ``(model, system, b, refresh)``: the surface model (its ``gradient``, ``divergence`` and ``free``),
    the operator and right-hand side, and the traced flag that says whether this step recomputes the carried
    coarse matrix ``cache`` (``None`` without a ``CoarseCache``). ``rows``: the capacity of the extrapolated
    surface's rows (``Grid.surface_rows``; default: one per particle).
    """
    free = free_surface(pairs, r_star, rho_star, P.kind, physics.rho0, physics.beta, physics.dr, physics.surface,
                        physics.flag)
    keep = None
    if physics.wall == "hydrostatic":
        free, keep = _hydrostatic_supports(pairs, P.kind, P.wall_of, free)
    model = _SurfaceModel(physics, pairs, P, rho_star, free, kernel, h_ratio, P.capacity if rows is None else rows)
    source = (physics.rho0 - rho_star) / (physics.rho0 * dt**2)  # eq. (14)
    if physics.source != "density":
        div_star = model.divergence(u_star)
        if physics.source == "mixed":
            source = div_star / dt + physics.alpha * source
        else:  # continuity: a share of rho_c's error, the divergence of u*, alpha times the compression of rho*
            source = (physics.gamma(dt) * (physics.rho0 - P.rho) + physics.divergence_share() * P.rho * dt * div_star
                      + physics.alpha_at(dt) * jnp.minimum(physics.rho0 - rho_star, 0.0)) / (physics.rho0 * dt**2)
    refresh = None if cache is None else cache.age >= physics.coarse_every
    lap_rho = rho_star
    if physics.wall == "hydrostatic":
        lap_rho = jnp.full_like(rho_star, physics.rho0)
    system, b, _ = assemble_ppe(pairs, lap_rho, P.mass, P.kind, P.wall_of, physics.rho0, physics.beta, source,
                                boxes=physics.coarse, pos=r_star, coarse_inv=None if cache is None else cache.inv,
                                refresh=refresh, free=free, extrapolation=model.extrapolation, fold=model.kappa,
                                keep=keep)
    if physics.wall == "neumann":
        system, b = neumann_walls(system, b, pairs, P.kind, r_star, physics.rho0, physics.g)
    elif physics.wall == "hydrostatic":
        system = complete_supports(system, pairs, DELTA * physics.dr)
        system, b = hydrostatic_walls(system, b, pairs, P.kind, r_star, physics.rho0, physics.g)
    return model, system, b, refresh


def neumann_walls(system, b, pairs, kind, pos, rho0: float, g: float):
    """The PPE ``(system, b)`` with the wall pressure of ``Physics.wall = "neumann"``: the Neumann condition of the
    momentum equation at a resting wall, ``grad p = rho0 g`` (``g`` along -y), instead of the PPE's source on the
    wall rows.

    - A wet wall particle's row asks each of its pairs (its dummies' folded in) for
      ``p_w - p_o(j) = rho0 g (y_o(j) - y_w)``, ``o(j)`` the unknown or surface row that carries ``j``'s pressure:
      ``b_w = sum_(q -> w) sum_j a_qj rho0 g (y_o(j) - y_w)`` over pairs of different carriers. ``A`` is unchanged.
      A wall particle beside a dry one (the water line) keeps its source row, since its dry neighbours'
      ``p = 0`` would pull it below the hydrostatic value.
    - A dummy's pressure is its wall particle's plus ``rho0 g (y_w - y_d)``: an affine part ``c`` of
      ``p = P u + c`` (``PoissonSystem.offset``), with ``-P^T L c`` added to ``b``.
    """
    y = pos[:, 1]
    y_own = gather(y, system.owner)
    carries = system.active if system.ext is None else system.active | system.ext.marked
    other = (system.cols != system.owner[:, None]) & gather(carries, system.cols)
    per = jnp.sum(jnp.where(other, system.a * (gather(y, system.cols) - y_own[:, None]), 0.0), axis=1)
    rows = system.fold(per * rho0 * g)  # (cols are carriers: their own owners)
    waterline = jnp.any(pairs.valid & gather((kind == WALL) & ~system.active, pairs.idx), axis=1)
    b = jnp.where(system.active & (kind == WALL) & ~waterline, rows, b)
    return hydrostatic_dummies(system, b, kind, y, rho0, g)


def hydrostatic_dummies(system, b, kind, y, rho0: float, g: float):
    """``(system, b)`` with each wet dummy's pressure its wall particle's plus ``rho0 g (y_w - y_d)``: the affine part
    ``c`` of ``p = P u + c`` (``PoissonSystem.offset``), with ``-P^T L c`` added to ``b``."""
    c = jnp.where((kind == DUMMY) & gather(system.active, system.owner), rho0 * g * (gather(y, system.owner) - y), 0.0)
    system = eqx.tree_at(lambda q: q.offset, system, c, is_leaf=lambda x: x is None)
    return system, b + system.offset_rhs(c)


def _hydrostatic_supports(pairs, kind, wall_of, free):
    """``(free, keep)`` of ``Physics.wall = "hydrostatic"``: a wall particle without a fluid neighbour is dry (on the
    free surface), and no pair joins a wet boundary particle to a dry one (``keep`` ``(n, k)``), whose ``p = 0``
    would pull the wet one below the hydrostatic value."""
    boundary = (kind == WALL) | (kind == DUMMY)
    fluid_nb = jnp.any(pairs.valid & gather(kind == FLUID, pairs.idx), axis=1)
    free = free | ((kind == WALL) & ~fluid_nb)
    wet = boundary & gather(*unknowns(kind, wall_of, free))
    dry = boundary & ~wet
    keep = ~((wet[:, None] & gather(dry, pairs.idx)) | (dry[:, None] & gather(wet, pairs.idx)))
    return free, keep


def hydrostatic_walls(system, b, pairs, kind, pos, rho0: float, g: float):
    """The PPE ``(system, b)`` of ``Physics.wall = "hydrostatic"``: the pairs between two boundary particles act on the
    pressure minus its hydrostatic part, ``sum_j a_ij ((p_i - p_h,i) - (p_j - p_h,j))`` with
    ``p_h,i - p_h,j = rho0 g (y_j - y_i)``, so ``b_i += sum_(bb pairs) a_ij rho0 g (y_j - y_i)`` (folded onto the
    wall rows); a dummy's pressure is its wall particle's plus ``rho0 g (y_w - y_d)`` (``PoissonSystem.offset``).
    With both, ``A p_h = b`` holds at rest on the wall rows as on the fluid's: the wall and dummy columns no longer
    conduct the hydrostatic flux along the wall."""
    y = pos[:, 1]
    boundary = (kind == WALL) | (kind == DUMMY)
    bb = pairs.valid & boundary[:, None] & gather(boundary, pairs.idx)
    per = jnp.sum(jnp.where(bb, system.a * (gather(y, pairs.idx) - y[:, None]), 0.0), axis=1) * rho0 * g
    b = b + jnp.where(system.active, system.fold(per), 0.0)
    return hydrostatic_dummies(system, b, kind, y, rho0, g)


def _stop_at_walls(walls, half, fluid, pos_old, pos, vel):
    """Fluid crossing a wall row of a rectangular tank in this step is put back at the wall's inner face
    (``half`` = dr/2 inside the row) without its velocity into the wall. Only particles that started the
    step between the side walls' rows are guarded: spray that went over a wall and falls beside the
    tank is left alone (it leaves the grid). Returns ``(pos, vel, count)``."""
    xl, xr, yf, top = walls
    x, y, ux, uy = pos[:, 0], pos[:, 1], vel[:, 0], vel[:, 1]
    was_in = fluid & (pos_old[:, 0] >= xl) & (pos_old[:, 0] <= xr)  # not spray already beside the tank
    left = was_in & (y <= top) & (x < xl)
    right = was_in & (y <= top) & (x > xr)
    floor = was_in & (pos_old[:, 1] >= yf) & (y < yf)
    x = jnp.where(left, xl + half, jnp.where(right, xr - half, x))
    ux = jnp.where(left, jnp.maximum(ux, 0.0), jnp.where(right, jnp.minimum(ux, 0.0), ux))
    y = jnp.where(floor, yf + half, y)
    uy = jnp.where(floor, jnp.maximum(uy, 0.0), uy)
    count = jnp.sum(left | right | floor).astype(jnp.int32)
    return jnp.stack([x, y], axis=1), jnp.stack([ux, uy], axis=1), count


def n_substeps(dt_out: float, dt_max: float) -> tuple[int, float]:
    """Steps per output interval and the step that fits it exactly: ``(n, dt_out / n)``, ``dt <= dt_max``."""
    n = max(1, math.ceil(dt_out / dt_max - 1e-9))
    return n, dt_out / n
