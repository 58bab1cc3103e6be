"""The extrapolated free surface (``step.Physics.surface = "extrapolated"``, the default).

The surface of the water lies half a spacing outside the centres of its surface particles. The paper's
condition, ``p = 0`` on those centres (eq. 17), puts it at the centres instead, and eq. (7) then gives a
flat surface at rest only half the pressure force that holds it up. The default model moves the
condition to the surface itself:

- **Pressure of a surface particle.** ``p_s = sum_j e_sj p_j``: the pressure of the donors ``j`` (fluid
  particles whose pressure is a PPE unknown, below the surface along its normal ``n_s``) extrapolated
  linearly to zero at ``delta = dr / 2`` outside ``s``, ``e_sj = w_sj delta / d_j`` with
  ``d_j = delta + (r_s - r_j) . n_s`` and kernel weights ``w_sj`` tapered by ``((d_j - delta) / delta)^2`` up to
  ``d_j = 2 delta`` (``extrapolation``). It is a row of the PPE's prolongation ``p = P u`` (``pressure``),
  so the PPE stays symmetric positive definite.
- **Its force.** Eq. (7) on a surface particle sums over a support cut off by the surface; on a lattice at
  rest it leaves the top row short of the force that balances gravity and the second row with a surplus of
  the same size (3 % for the cubic spline at ``h = 1.2 dr``). The surface particles' pressure enters eq. (7)
  multiplied by ``kappa`` (``pressure_factor``), computed from the kernel so that a flat lattice at rest is
  in equilibrium, and phased out where the support below a surface particle is thinner than a flat surface's
  (``surface_factor``: fronts, jets, drops). The PPE's source folds the surface particles' divergence onto
  their donors with the same factor.
- **Walls** (``free_surface``): a wall particle with fluid beside or above it is not on the free surface
  (its pressure is an unknown), and dry wall particles (the rest) exert no pressure force on the fluid.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from .kernels import Kernel
from .neighbours import compact
from .operators import Pairs, gather, safe_norm
from .particles import FLUID, WALL

__all__ = ["SURFACES", "DELTA", "EDGE", "FLAGS", "POSITION_DIVERGENCE", "SurfaceRows", "free_surface",
           "position_divergence", "extrapolation", "donor_slots", "pressure_factor", "flat_weight",
           "flat_gradient", "surface_factor"]

#: the free-surface treatments (``step.Physics.surface``): the paper's (p = 0 on the surface particles,
#: eq. 17) and the default (``p`` extrapolated to 0 half a spacing outside them)
SURFACES = ("paper", "extrapolated")
#: where the surface lies outside a surface particle's centre, in particle spacings
DELTA = 0.5
#: a free particle whose ``|sum_j V_j grad W_sj|`` is below this fraction of a flat surface's (``flat_gradient``)
#: sits in a void inside the water, not on its surface, and keeps p = 0 (a pressure there would hold the void open)
EDGE = 0.5
#: the free-surface flags (``step.Physics.flag``): eq. (17) on the summation density, or the position divergence
FLAGS = ("density", "position")
#: a particle whose position divergence (``position_divergence``) is below this is on the free surface
#: (``flag="position"``; Lee et al. 2008 use 1.5 in 2D)
POSITION_DIVERGENCE = 1.5


def free_surface(pairs: Pairs, pos, rho, kind, rho0: float, beta: float, dr: float, surface: str,
                 flag: str = "density") -> Bool[Array, " n"]:
    """``(n,)`` the fluid and wall particles on the free surface.

    ``flag="density"``: ``rho* < beta rho0`` (eq. 17). ``flag="position"``: the divergence of the position,
    ``div r_i = -sum_j dr^2 r_ij . grad_i W_ij``, below ``POSITION_DIVERGENCE`` (Lee et al. 2008); about 2 on a full
    lattice support and 1.3 on a flat surface's top row, it reads a truncated support, not an expanded one, so
    water that is only sparse is not flagged. With ``surface="extrapolated"`` a wall particle with a fluid
    neighbour at or above ``dr / 2`` below its height is wet either way (the water line's wall particles keep a
    pressure)."""
    solid = (kind == FLUID) | (kind == WALL)
    if flag == "position":
        free = solid & (position_divergence(pairs, dr) < POSITION_DIVERGENCE)
    else:
        free = solid & (rho < beta * rho0)
    if surface == "extrapolated":
        y = pos[:, 1]
        beside = pairs.valid & gather(kind == FLUID, pairs.idx) & (gather(y, pairs.idx) >= y[:, None] - 0.5 * dr)
        free = free & ~((kind == WALL) & jnp.any(beside, axis=1))
    return free


def position_divergence(pairs: Pairs, dr: float) -> Float[Array, " n"]:
    """``(n,)`` ``div r_i = -sum_j V r_ij . grad_i W_ij`` with the lattice volume ``V = dr^2``: about 2 (the
    dimension) inside the water, smaller where the kernel support is cut off by a free surface."""
    return -jnp.sum(jnp.where(pairs.valid, dr * dr * jnp.sum(pairs.rij * pairs.grad, axis=-1), 0.0), axis=1)


class SurfaceRows(eqx.Module):
    """The surface rows of the PPE's prolongation, ``p_s = sum_j e_sj u_j``, stored for the surface particles only.

    A row keeps ``d = donor_slots(k)`` of its particle's ``k`` neighbour slots: the donors lie below the surface,
    about half of the support, and every product with ``P`` in CG costs ``S d``, not ``S k``.

    Attributes:
        rows: ``(S,)`` the particle of each row (``n`` for an unused row); ``S`` is the static capacity.
        slots: ``(S, d)`` the neighbour slot (in ``Pairs``) of each kept entry, in slot order (0 in an empty one).
        cols: ``(S, d)`` the neighbour in each kept slot (``n`` for an empty one).
        e: ``(S, d)`` the weights (zero on empty slots and on rows without donors, which keep p = 0).
        z: ``(S,)`` the tapered kernel weight of the ``weigh`` particles below each row's particle.
        normal: ``(S, 2)`` each row's outward surface normal ``n_s``.
        depth: ``(S, d)`` each kept donor's distance below the surface along ``n_s``, ``d_j`` [m].
        overflow: more surface particles than rows (``S``); the rows beyond it are missing.
        donor_overflow: a row with more donors than ``d`` slots (those in its last slots are missing).
        n: the number of particles (static).
    """

    rows: Int[Array, " S"]
    slots: Int[Array, "S d"]
    cols: Int[Array, "S d"]
    e: Float[Array, "S d"]
    z: Float[Array, " S"]
    normal: Float[Array, "S 2"]
    depth: Float[Array, "S d"]
    overflow: Bool[Array, ""]
    donor_overflow: Bool[Array, ""]
    n: int = eqx.field(static=True)

    def take(self, v: Float[Array, "n k"]) -> Float[Array, "S d"]:
        """A per-pair array ``v`` at each row's kept slots."""
        return jnp.take_along_axis(gather(v, self.rows), self.slots, axis=1)

    def apply(self, own: Float[Array, " n"]) -> Float[Array, " n"]:
        """``own`` with each row's particle set to ``sum_j e_sj own_j`` (its entry in ``own`` must be 0)."""
        return own.at[self.rows].add(jnp.sum(self.e * gather(own, self.cols), axis=1), mode="drop")

    def transpose(self, q: Float[Array, " n"]) -> Float[Array, " n"]:
        """``q`` plus each row's entry spread over its donors, ``q_j + sum_s e_sj q_s``."""
        return q + self.scatter(self.e * gather(q, self.rows)[:, None])

    def scatter(self, v: Float[Array, "S k"]) -> Float[Array, " n"]:
        """``(n,)`` per-slot values ``v`` summed onto the slots' particles. Empty slots (``cols = n``) are dropped,
        not summed into a spare entry: on XLA:CPU the many writes to one spare entry cost 4x the product."""
        return jnp.zeros((self.n,), v.dtype).at[self.cols.ravel()].add(v.ravel(), mode="drop")

    @property
    def marked(self) -> Bool[Array, " n"]:
        """``(n,)`` True for the particles that have a row."""
        return self.per_particle(jnp.ones(self.rows.shape, bool), False)

    def per_particle(self, v: Float[Array, " S"], fill=0.0) -> Float[Array, " n"]:
        """``(n,)`` the row values ``v`` at their particles, ``fill`` elsewhere."""
        return jnp.full((self.n,), fill, v.dtype).at[self.rows].set(v, mode="drop")


def extrapolation(pairs: Pairs, mass, rho0: float, surface, normal_from, donor, delta: float, capacity: int,
                  weigh=None, edge=None) -> SurfaceRows:
    """The weights ``e_sj`` of ``p_s = sum_j e_sj p_j`` (module docstring), for the first ``capacity`` particles of
    ``surface``.

    Args:
        surface: ``(n,)`` the particles ``s`` that get a row (the fluid surface particles).
        normal_from: ``(n,)`` the particles whose kernel gradients give the normal
            ``n_s = -sum_j V_j grad W_sj / |...|`` (fluid and wet boundary: a dry wall would tilt it).
        donor: ``(n,)`` the particles whose pressure may be extrapolated (fluid unknowns).
        delta: the distance of the surface outside ``s`` [m].
        capacity: ``S``, the number of rows (static); more surface particles set ``overflow``.
        weigh: ``(n,)`` the particles counted in ``z`` (default: the donors).
        edge: the smallest ``|sum_j V_j grad W_sj|`` [1/m] of a particle that gets a row (``EDGE``); ``None``: any.
    Returns:
        the ``SurfaceRows``: a row for each of the first ``capacity`` particles of ``surface`` (zero weights where it
        has no donor or sits in a void).
    """
    n = surface.shape[0]
    rows = jnp.nonzero(surface, size=capacity, fill_value=n)[0]
    used = rows < n
    cols = jnp.where(used[:, None], gather(pairs.idx, rows), n)
    rij, grad, w_pair = gather(pairs.rij, rows), gather(pairs.grad, rows), gather(pairs.w, rows)
    vol = gather(jnp.where(normal_from, mass / rho0, 0.0), cols)
    gc = jnp.sum(vol[..., None] * grad, axis=1)
    size = safe_norm(gc)
    normal = -gc / jnp.where(size > 0, size, 1.0)
    d = delta + jnp.sum(rij * normal[:, None, :], axis=-1)
    taper = w_pair * jnp.clip((d - delta) / delta, 0.0, 1.0) ** 2

    w = jnp.where(gather(donor, cols), taper, 0.0)
    z = jnp.sum(w, axis=1)
    has = used & (z > 0)
    if edge is not None:  # a particle in a void inside the water (a small, isotropic deficit) keeps p = 0
        has = has & (size[:, 0] >= edge)
    e = jnp.where(has[:, None], w * delta / jnp.maximum(d, delta) / jnp.where(has, z, 1.0)[:, None], 0.0)
    if weigh is not None:
        z = jnp.sum(jnp.where(gather(weigh, cols), taper, 0.0), axis=1)
    kept, width = e > 0, donor_slots(e.shape[1])
    count = jnp.sum(kept, axis=1)
    slots = compact(kept, jnp.cumsum(kept, axis=1) - 1, jnp.broadcast_to(jnp.arange(e.shape[1]), e.shape), width, 0)
    filled = jnp.arange(width) < count[:, None]
    e_kept = jnp.where(filled, jnp.take_along_axis(e, slots, axis=1), 0.0)
    cols = jnp.where(filled, jnp.take_along_axis(cols, slots, axis=1), n)
    depth = jnp.where(filled, jnp.take_along_axis(d, slots, axis=1), delta)
    return SurfaceRows(rows, slots, cols, e_kept, z, normal, depth, jnp.sum(surface) > capacity,
                       jnp.any(count > width), n)


def donor_slots(k: int) -> int:
    """The slots of a surface row (``SurfaceRows``) for ``k`` neighbour slots: half, rounded up (a flat lattice
    surface has 8 donors among 20 neighbours for the cubic spline at ``h = 1.2 dr``)."""
    return max(1, (k + 1) // 2)


def flat_weight(kernel: Kernel, h, dr: float, delta: float = DELTA):
    """The donor weight ``sum_j w_sj`` of a surface particle of a flat lattice surface (``extrapolation``'s ``z``)."""
    x, y = _stencil(kernel)
    r = np.hypot(x, y)
    taper = np.clip(-y / delta, 0.0, 1.0) ** 2
    return jnp.sum(jnp.asarray(taper) * kernel.w(jnp.asarray(r * dr), h * dr))


def surface_factor(kappa, fill) -> Float[Array, " n"]:
    """``(n,)`` the factor on each surface particle's pressure in eq. (7): ``1 + (kappa - 1) fill^4``.

    ``kappa`` (``pressure_factor``) holds for a flat surface over a full half-support; ``fill`` is a surface
    particle's ``z`` over that of a flat lattice surface (``flat_weight``), clipped to [0, 1], counting fluid and
    wet boundary particles (a wall fills the support at the water line). Where the support below is thinner, at a
    front, a jet or a drop, the balance it was derived for does not exist and the factor goes to 1; the fourth
    power keeps it off there (with ``fill^1`` case 1 at dr = 0.003 gains 0.7 % of its energy at the front).
    """
    return 1.0 + (kappa - 1.0) * jnp.clip(fill, 0.0, 1.0) ** 4


def flat_gradient(kernel: Kernel, h, dr: float):
    """``|sum_j V_j grad W_sj|`` of a surface particle of a flat lattice surface (``V_j = dr^2``) [1/m]."""
    x, y = _stencil(kernel)
    r = np.hypot(x, y)
    below = jnp.asarray(y <= 0)
    return jnp.sum(jnp.where(below, -kernel.dw(jnp.asarray(r * dr), h * dr) * (-y / r) * dr**2, 0.0))


def _stencil(kernel: Kernel):
    """Lattice offsets ``(x, y)`` [spacings] around the origin, without it, as far as the kernel reaches at the
    largest ``h_ratio`` (``scenes.H_RATIO_RANGE`` ends at 2)."""
    reach = int(np.ceil(kernel.support * 2.0))
    x, y = np.meshgrid(np.arange(-reach, reach + 1), np.arange(-reach, reach + 1), indexing="ij")
    keep = (x != 0) | (y != 0)
    return x[keep].astype(float), y[keep].astype(float)


def pressure_factor(kernel: Kernel, h_ratio, delta: float = DELTA) -> Float[Array, ""]:
    """``kappa``: the factor on a surface particle's pressure in eq. (7) that balances a flat surface at rest.

    On a square lattice (spacing 1, ``rho g = 1``) with the pressure ``p_j = delta - y_j`` below a surface
    particle at the origin and ``kappa delta`` on it, eq. (7)'s vertical sum over the rows below,
    ``sum_j (kappa delta + p_j) d_y W_0j``, is set equal to the interior's, ``sum_j -y_j d_y W_0j`` over the full
    support (``d_y W_0j = -W'(r) y_j / r``). ``kernel`` as ``step.kernel_and_h`` gives it (a blend with its
    weight); ``h_ratio`` may be traced. Cubic spline at ``h = 1.2 dr``: 1.122.
    """
    h = jnp.asarray(h_ratio)
    x, y = _stencil(kernel)
    r = np.hypot(x, y)
    dyw = -kernel.dw(jnp.asarray(r, h.dtype), h) * y / r
    interior = jnp.sum(-y * dyw)
    below = y < 0
    a = jnp.sum(jnp.where(below, dyw, 0.0))
    b = jnp.sum(jnp.where(below, (delta - y) * dyw, 0.0))
    return (interior - b) / (delta * a)
