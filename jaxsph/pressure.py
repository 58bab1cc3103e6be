"""The pressure Poisson equation (PPE), eq. (14), as a symmetric positive-definite matrix-free system.

Eq. (14) with the Shao-Lo Laplacian reads, for every fluid and wall particle ``i`` that is not on the
free surface (``rho*_i >= beta rho0``, eq. 17),

    sum_j m_j 8 F_ij / (rho_i + rho_j)^2 (p_i - p_j) = (rho0 - rho*_i) / (rho0 dt^2).

Multiplying row ``i`` by ``-m_i`` gives ``sum_j a_ij (p_i - p_j) = m_i (rho*_i - rho0) / (rho0 dt^2)``
with symmetric weights ``a_ij >= 0`` (``operators.laplacian_weights``): a weighted graph Laplacian.
Boundary conditions are built in so that the operator stays symmetric positive-definite, which CG
(and CG's implicit adjoint for gradients) needs:

- free-surface particles (p = 0) are *eliminated*: their columns are dropped, not replaced by
  identity rows;
- a dummy particle's pressure is that of its wall particle (``wall_of``), ``p = P u`` with a
  prolongation ``P``; the dummy's row of the Laplacian is folded into its wall particle's row
  (``A = P^T L P``, a Galerkin restriction), which keeps ``A`` symmetric. Dummies carry no source;
- with the extrapolated free surface (``surface.extrapolation``) a surface particle's pressure is a row of
  ``P`` too, ``p_s = sum_j e_sj u_j``; its source is folded onto its donors with the factor ``fold``.

Unknowns are stored in full ``(n,)`` vectors; rows that are not unknowns are an identity block
decoupled from the rest (``A = diag(A_uu, I)``, right-hand side 0), so ``A`` is SPD on all of R^n
whenever every connected group of unknowns touches the free surface.

Preconditioning. Jacobi (``M^-1 = D^-1``) alone needs O(1/dr) CG iterations (docs/performance.md).
The default adds a coarse correction on aggregates (``Aggregates``: square boxes of a few
particle spacings, each unknown in the box of its own position): with the piecewise-constant
prolongation ``Z`` (``n x n_c``), the two-level additive preconditioner is

    M^-1 = D^-1 + Z A_c^-1 Z^T,    A_c = Z^T A Z,

which is SPD when ``A`` is. ``A_c`` is assembled from the same pair weights as ``A`` (a 9-point
stencil on the box grid) and inverted densely (``n_c`` is a few hundred); a run recomputes it
every ``Physics.coarse_every`` steps and reuses it in between (``assemble_ppe(coarse_inv=..., refresh=...)``).
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.ad_checkpoint import checkpoint_name
from jaxtyping import Array, Bool, Float, Int

from .operators import Pairs, gather, laplacian_weights, safe_norm
from .particles import DUMMY, FLUID, WALL
from .surface import SurfaceRows

#: the name of the PPE solution under ``jax.checkpoint`` (``jax.checkpoint_policies.save_only_these_names``):
#: a checkpointed rollout that saves it recomputes a step without its CG solve
SOLUTION = "ppe_solution"

__all__ = ["PoissonSystem", "SOLUTION", "unknowns", "Aggregates", "make_aggregates", "coarse_aggregates", "coarse_inverse", "assemble_ppe",
           "solve_ppe", "pcg", "SolveInfo", "complete_supports"]


class PoissonSystem(eqx.Module):
    """Matrix-free PPE operator ``A = P^T L P`` (plus identity on non-unknowns).

    Attributes:
        idx: ``(n, k)`` neighbour indices;  a: ``(n, k)`` symmetric Laplacian weights.
        cols: ``(n, k)`` the particle that carries each neighbour's pressure (``owner[idx]``; ``n`` on empty
            slots), so that ``(L P u)_i`` reads ``P u`` with one gather per pair instead of two (composing
            ``expand`` into the pair gather; docs/performance.md).
        owner: ``(n,)`` the unknown that carries particle ``i``'s pressure (itself, or a dummy's wall).
        active: ``(n,)`` True for unknowns (fluid/wall particles off the free surface).
        diag: ``(n,)`` the exact diagonal of ``A`` (for the Jacobi preconditioner).
        a_sum: ``(n,)`` row sums ``sum_j a_ij``.
        agg: ``(n,)`` aggregate of each unknown (``n_c`` elsewhere), or None (Jacobi only).
        coarse_inv: ``(n_c, n_c)`` ``A_c^-1`` of the coarse correction, or None.
        ext: the surface rows of ``P`` (``surface.SurfaceRows``), or None (p = 0 on the surface).
        offset: ``(n,)`` an affine part ``c`` of the pressure, ``p = P u + c`` (``offset_rhs``), or None.
        extra: ``(n,)`` a diagonal ``E`` added to ``L``, ``A = P^T (L + E) P`` (``complete_supports``), or None.
    """

    idx: Int[Array, "n k"]
    a: Float[Array, "n k"]
    cols: Int[Array, "n k"]
    owner: Int[Array, " n"]
    active: Bool[Array, " n"]
    diag: Float[Array, " n"]
    a_sum: Float[Array, " n"]
    agg: Int[Array, " n"] | None = None
    coarse_inv: Float[Array, "c c"] | None = None
    ext: SurfaceRows | None = None
    offset: Float[Array, " n"] | None = None
    extra: Float[Array, " n"] | None = None

    @property
    def wet(self) -> Bool[Array, " n"]:
        """``(n,)`` True where the particle's pressure is an unknown (its own, or its wall particle's)."""
        return gather(self.active, self.owner)

    def _own(self, u: Float[Array, " n"]) -> Float[Array, " n"]:
        """``(n,)`` the pressure each particle carries for itself: ``u`` on unknowns, the extrapolated
        ``sum_j e_sj u_j`` on a surface row, 0 elsewhere; ``P u`` reads it at ``owner``."""
        own = jnp.where(self.active, u, 0.0)
        return own if self.ext is None else self.ext.apply(own)

    def expand(self, u: Float[Array, " n"]) -> Float[Array, " n"]:
        """``p = P u``: pressure of every particle (a dummy's from its wall; on the free surface 0, or the
        extrapolated ``sum_j e_sj u_j``), plus ``offset`` where the system has one (``p = P u + c``)."""
        p = gather(self._own(u), self.owner)
        return p if self.offset is None else p + self.offset

    def offset_rhs(self, c: Float[Array, " n"]) -> Float[Array, " n"]:
        """``-P^T L c`` on unknowns (0 elsewhere): the right-hand side's share of an affine part ``c`` of the
        pressure, ``p = P u + c``, so that ``A u = b - P^T L c``."""
        lc = self.a_sum * c - jnp.sum(self.a * gather(c, self.idx), axis=1)
        return jnp.where(self.active, -self.fold_t(lc), 0.0)

    def fold(self, q: Float[Array, " n"]) -> Float[Array, " n"]:
        """``P^T q``: each dummy's entry added to its wall particle's."""
        n = q.shape[0]
        return jax.ops.segment_sum(q, self.owner, num_segments=n + 1)[:n]

    def fold_t(self, q: Float[Array, " n"]) -> Float[Array, " n"]:
        """``P^T q``: ``fold``, then each surface row's entry added to its donors with its weights."""
        q = self.fold(q)
        return q if self.ext is None else self.ext.transpose(q)

    def matvec(self, u: Float[Array, " n"]) -> Float[Array, " n"]:
        """``A u``: ``P^T L P u`` on unknowns, ``u`` elsewhere, with ``(L p)_i = sum_j a_ij (p_i - p_j)``; one gather
        per pair: ``p_j = (P u)_j`` at a neighbour is read at ``cols``, not through ``owner``."""
        own = self._own(u)
        p_i = gather(own, self.owner)
        lpu = self.a_sum * p_i - jnp.sum(self.a * gather(own, self.cols), axis=1)
        if self.extra is not None:
            lpu = lpu + self.extra * p_i
        return jnp.where(self.active, self.fold_t(lpu), u)

    def precondition(self, r: Float[Array, " n"]) -> Float[Array, " n"]:
        """``M^-1 r``: Jacobi ``D^-1 r``, plus ``Z A_c^-1 Z^T r`` when a coarse space is present."""
        z = (1.0 / self.diag) * r  # the reciprocal is loop-invariant in CG (hoisted by XLA)
        if self.coarse_inv is None:
            return z
        nc = self.coarse_inv.shape[0]
        rc = jax.ops.segment_sum(r, self.agg, num_segments=nc + 1)[:nc]
        return z + gather(self.coarse_inv @ rc, self.agg)


def complete_supports(system: PoissonSystem, pairs: Pairs, delta: float) -> PoissonSystem:
    """``system`` with the completion of the supports that the free surface cuts off (``PoissonSystem.extra``).

    On a full support ``sum_j a_ij (r_j - r_i) = 0`` and ``L`` of a linear pressure vanishes; where the surface
    cuts the support off, ``m_i = sum_j a_ij (r_j - r_i)`` points into the water and ``(L p)_i`` of the field that
    falls linearly to 0 at the surface, ``d_i`` above ``i`` along the normal ``n_i``, misses the flux of the absent
    neighbours, ``(p_i / d_i) |n_i . m_i|``. The diagonal ``E_i = max(-n_i . m_i, 0) / d_i`` puts it back: on the
    surface rows (``d = delta``, the surface's distance [m]) and on their donors (``n``, ``d``: the rows' normals and
    donor depths averaged with the weights ``e_sj``). ``E >= 0``, so ``A`` stays SPD.
    """
    ext = system.ext
    m = jnp.sum(system.a[..., None] * -pairs.rij, axis=1)  # (n, 2)
    w = ext.scatter(ext.e)
    row = ext.marked
    normal = jnp.stack([jnp.where(row, ext.per_particle(ext.normal[:, i]), ext.scatter(ext.e * ext.normal[:, i:i + 1]))
                        for i in range(2)], axis=1)
    size = safe_norm(normal)
    normal = normal / jnp.where(size > 0, size, 1.0)
    depth = jnp.where(row, delta, ext.scatter(ext.e * ext.depth) / jnp.where(w > 0, w, 1.0))
    near = row | ((w > 0) & system.active)
    extra = jnp.where(near, jnp.maximum(-jnp.sum(normal * m, axis=1), 0.0) / jnp.maximum(depth, delta), 0.0)
    extra = extra.astype(system.a.dtype)
    diag = system.diag + jnp.where(system.active, extra, 0.0) + ext.scatter(ext.e**2 * gather(extra, ext.rows)[:, None])
    return eqx.tree_at(lambda q: (q.extra, q.diag), system, (extra, diag), is_leaf=lambda x: x is None)


class Aggregates(eqx.Module):
    """The boxes of the coarse space: ``shape`` squares of side ``size`` [m] from ``origin`` (static).

    A position outside the boxes belongs to the nearest box (the boxes only need to cover where the
    water can be at rest; spray above them joins the top row).
    """

    origin: tuple[float, float] = eqx.field(static=True)
    size: float = eqx.field(static=True)
    shape: tuple[int, int] = eqx.field(static=True)

    @property
    def count(self) -> int:
        """The number of boxes (the coarse space's dimension)."""
        return self.shape[0] * self.shape[1]

    def coords(self, pos: Float[Array, "n 2"]) -> Int[Array, "n 2"]:
        """``(n, 2)`` box coordinates of each position, clamped to the grid of boxes."""
        c = jnp.floor((pos - jnp.asarray(self.origin, pos.dtype)) / self.size).astype(jnp.int32)
        return jnp.clip(c, 0, jnp.asarray(self.shape, jnp.int32) - 1)


def make_aggregates(lo, hi, size: float) -> Aggregates:
    """Boxes of side ``size`` [m] covering ``lo``..``hi``."""
    shape = tuple(max(1, math.ceil((h - l) / size - 1e-9)) for l, h in zip(lo, hi))
    return Aggregates((float(lo[0]), float(lo[1])), float(size), shape)


def coarse_inverse(system: PoissonSystem, pos, boxes: Aggregates):
    """The aggregate of each unknown and ``A_c^-1`` for ``A_c = Z^T A Z`` (see the module docstring).

    ``A_c`` from the pair weights: with ``z_q`` the weight of particle ``q`` in ``P Z`` (1 where its pressure
    is an unknown's, ``sum_j e_sj`` on a surface row), a pair ``(q, j)`` (``q`` folded onto its unknown
    ``o(q)`` in box ``I``) adds ``a_qj z_q (z_q - z_j)`` to ``A_c[I, I]`` when ``o(j)`` is in the same box
    (else ``a_qj z_q^2``) and ``-a_qj z_q z_j`` to ``A_c[I, J]`` when it is in another box ``J``. Boxes are at least a
    kernel support wide, so ``J`` is one of the 8 boxes around ``I``; a coupling further away (not
    expected) keeps its diagonal part only, which leaves ``A_c`` SPD. Empty boxes get a unit diagonal.
    ``pos``: ``(n, 2)`` positions. Returns ``(agg (n,), A_c^-1 (n_c, n_c))``.
    """
    a, idx = system.a, system.idx
    nx, ny = boxes.shape
    nc = boxes.count
    c_own = gather(boxes.coords(pos), system.owner)  # (n, 2) box of each particle's unknown
    d = gather(c_own, idx) - c_own[:, None, :]  # (n, k, 2) box offset of the neighbour's unknown
    near = jnp.all(jnp.abs(d) <= 1, axis=-1)
    stencil = (d[..., 0] + 1) * 3 + (d[..., 1] + 1)  # 0..8; 4: the same box
    if system.ext is None:  # every weight is 0 or 1
        wet = system.wet
        other = gather(wet, idx)
        same = other & near & (stencil == 4)
        w = jnp.where(wet[:, None], a, 0.0)
        box = jnp.where(wet, c_own[:, 0] * ny + c_own[:, 1], nc)  # nc: not an unknown's row
        off = jnp.where(other & near & ~same, -w, 0.0)
        row_diag = jnp.where(same, 0.0, w)
    else:
        z = _coarse_weights(system)
        z_j = gather(z, idx)
        other = z_j > 0
        same = other & near & (stencil == 4)
        w = a * z[:, None]
        box = jnp.where(z > 0, c_own[:, 0] * ny + c_own[:, 1], nc)  # nc: no unknown's row
        off = jnp.where(other & near & ~same, -w * z_j, 0.0)
        row_diag = jnp.where(same, w * (z[:, None] - z_j), w * z[:, None])
    # each particle's couplings summed per stencil slot (a dense (n, k, 9) one-hot contraction), then the
    # (n, 9) rows summed per box: 9x fewer scattered elements than scattering every pair
    slot = jnp.where(near, stencil, 4)
    per = jnp.sum(jnp.where(slot[..., None] == jnp.arange(9), off[..., None], 0.0), axis=1)  # (n, 9)
    s = jax.ops.segment_sum(per, box, num_segments=nc + 1)[:nc]
    diag = jax.ops.segment_sum(jnp.sum(row_diag, axis=1), box, num_segments=nc + 1)[:nc]
    s = s.at[:, 4].add(diag)  # (n_c, 9) stencil of every box
    bx, by = np.divmod(np.arange(nc), ny)
    ox, oy = np.divmod(np.arange(9), 3)
    jx, jy = bx[:, None] + ox[None, :] - 1, by[:, None] + oy[None, :] - 1
    cols = np.where((jx >= 0) & (jx < nx) & (jy >= 0) & (jy < ny), jx * ny + jy, nc)  # (n_c, 9)
    ac = jnp.zeros((nc, nc + 1), a.dtype).at[np.repeat(np.arange(nc), 9), cols.ravel()].add(s.ravel())[:, :nc]
    ac = 0.5 * (ac + ac.T)
    filled = jnp.diag(ac) > 0
    ac = ac + jnp.diag(jnp.where(filled, 0.0, 1.0))
    chol = jnp.linalg.cholesky(ac)
    inv = jax.scipy.linalg.cho_solve((chol, True), jnp.eye(nc, dtype=a.dtype))
    # an empty box is decoupled; its entry is zeroed so that, reused by a later step (``refresh``) into
    # which water has moved, it adds no correction (its unit diagonal would add r summed over the box)
    inv = jnp.where(filled[:, None] & filled[None, :], inv, 0.0)
    return coarse_aggregates(system, pos, boxes), 0.5 * (inv + inv.T)


def _coarse_weights(system: PoissonSystem) -> Float[Array, " n"]:
    """``(n,)`` each particle's weight in ``P Z`` on its unknown's box: 1 where its pressure is an unknown's,
    ``sum_j e_sj`` on a surface row (its donors are taken to share its box), 0 elsewhere."""
    return system.wet.astype(system.a.dtype) + system.ext.per_particle(jnp.sum(system.ext.e, axis=1))


def coarse_aggregates(system: PoissonSystem, pos, boxes: Aggregates) -> Int[Array, " n"]:
    """``(n,)`` the box of each unknown (``n_c`` for every other particle): the columns of ``Z``."""
    c = boxes.coords(pos)  # an unknown is its own owner
    return jnp.where(system.active, c[:, 0] * boxes.shape[1] + c[:, 1], boxes.count)


def unknowns(kind, wall_of, free) -> tuple[Bool[Array, " n"], Int[Array, " n"]]:
    """``(active, owner)``, both ``(n,)``: the particles whose pressure is a PPE unknown (fluid and wall particles
    off the free surface ``free``) and the particle that carries each one's pressure (itself, a dummy's wall
    particle, ``n`` for padding)."""
    solid = (kind == FLUID) | (kind == WALL)
    return solid & ~free, jnp.where(solid | (kind == DUMMY), wall_of, kind.shape[0])


def assemble_ppe(pairs: Pairs, rho, mass, kind, wall_of, rho0: float, beta: float, source,
                 boxes: Aggregates | None = None, pos=None, coarse_inv=None, refresh=None, free=None,
                 extrapolation: SurfaceRows | None = None, fold=1.0, keep=None):
    """The PPE at the predicted positions.

    Args:
        pairs: pair geometry at ``r*``; rho: ``(n,)`` ``rho*``; mass, kind, wall_of: ``(n,)``.
        source: ``(n,)`` the right-hand side ``s_i`` of ``div(grad p / rho)_i = s_i``; eq. (14):
            ``s_i = (rho0 - rho*_i) / (rho0 dt^2)``.
        free: ``(n,)`` the free-surface particles (default: eq. 17, ``rho* < beta rho0``; see
            ``surface.free_surface``).
        extrapolation: the surface rows of ``P`` (``surface.extrapolation``); their source is folded onto the
            donors multiplied by ``fold`` (``(n,)`` or a scalar: ``b_j += sum_s fold_s e_sj b_s``).
        boxes, pos: the aggregates of the coarse correction and the ``(n, 2)`` positions ``r*``
            (``boxes=None``: Jacobi preconditioning only).
        coarse_inv, refresh: a ``(n_c, n_c)`` ``A_c^-1`` from an earlier step, reused unless the traced
            flag ``refresh`` is set (then recomputed, under ``lax.cond``). The aggregates are always those of
            ``pos``; a stale ``A_c`` only changes how fast CG converges (``M`` stays SPD), not the solution.
        keep: ``(n, k)`` the pairs in the Laplacian (default: every pair); a symmetric mask keeps ``A`` symmetric.
    Returns:
        ``(system, b, free_surface)``: the operator, the right-hand side ``b_i = -m_i s_i`` on unknowns
        (0 elsewhere), and the ``(n,)`` free-surface flag.
    """
    n = rho.shape[0]
    if free is None:  # eq. (17)
        free = ((kind == FLUID) | (kind == WALL)) & (rho < beta * rho0)
    active, owner = unknowns(kind, wall_of, free)
    a = laplacian_weights(pairs, rho, mass)
    if keep is not None:
        a = jnp.where(keep, a, 0.0)
    same = gather(owner, pairs.idx) == owner[:, None]
    a_sum = jnp.sum(a, axis=1)
    row = a_sum - jnp.sum(jnp.where(same, a, 0.0), axis=1)
    diag = jax.ops.segment_sum(row, owner, num_segments=n + 1)[:n]
    b = -mass * source
    ext = extrapolation
    if ext is not None:
        # the surface rows' part of diag(P^T L P), without the couplings between two surface rows
        e = ext.e
        diag = diag + ext.scatter(e * (e * gather(a_sum, ext.rows)[:, None] - 2.0 * ext.take(a)))
        b = b + ext.scatter(e * gather(jnp.broadcast_to(fold, b.shape) * b, ext.rows)[:, None])
    diag = jnp.where(active, diag, 1.0)
    b = jnp.where(active, b, 0.0)
    cols = jnp.where(pairs.valid, gather(owner, pairs.idx), n)
    system = PoissonSystem(pairs.idx, a, cols, owner, active, diag, a_sum, ext=ext)
    if boxes is not None:
        if coarse_inv is None:
            agg, inv = coarse_inverse(system, pos, boxes)
        else:
            agg = coarse_aggregates(system, pos, boxes)
            inv = lax.cond(refresh, lambda: coarse_inverse(system, pos, boxes)[1], lambda: coarse_inv)
        # a preconditioner changes how CG reaches the solution, not the solution: no derivative needed
        # (and none carried from step to step in ``State.coarse``)
        system = PoissonSystem(pairs.idx, a, cols, owner, active, diag, a_sum, agg, lax.stop_gradient(inv), ext)
    return system, b, free


class SolveInfo(eqx.Module):
    """CG outcome: ``iterations`` (-1 where the solver does not report it) and relative ``residual``
    ``|b - A x| / |b|``; ``converged`` when the residual met the tolerance."""

    iterations: Int[Array, ""]
    residual: Float[Array, ""]
    converged: Bool[Array, ""]


def pcg(matvec, b, x0, precondition, tol: float, maxiter: int):
    """Preconditioned conjugate gradients (``precondition(r) = M^-1 r``); stops at ``|r| <= tol |b|``.
    ``b = 0`` from ``x0 = 0`` returns ``x = 0`` without iterating (a zero cotangent in reverse mode).

    Returns ``(x, iterations, |r| / |b|)``.
    """
    bnorm = jnp.linalg.norm(b)
    thresh = tol * jnp.maximum(bnorm, jnp.finfo(b.dtype).tiny)
    r = b - matvec(x0)
    z = precondition(r)
    init = (x0, r, z, jnp.vdot(r, z), 0)

    def cond(c):
        _, r, _, _, k = c
        return (jnp.linalg.norm(r) > thresh) & (k < maxiter)

    def body(c):
        x, r, d, rz, k = c
        ad = matvec(d)
        alpha = rz / jnp.vdot(d, ad)
        x = x + alpha * d
        r = r - alpha * ad
        z = precondition(r)
        rz_new = jnp.vdot(r, z)
        return x, r, z + (rz_new / rz) * d, rz_new, k + 1

    x, r, _, _, k = lax.while_loop(cond, body, init)
    return x, k, jnp.linalg.norm(r) / jnp.maximum(bnorm, jnp.finfo(b.dtype).tiny)


def solve_ppe(system: PoissonSystem, b, x0, tol: float = 1e-5, maxiter: int = 1000, method: str = "pcg"):
    """Solve ``A u = b`` matrix-free; returns ``(p, info)`` with ``p = P u`` for every particle.

    ``method="pcg"`` (default): the preconditioned CG above (``PoissonSystem.precondition``: Jacobi,
    plus the coarse correction when the system has one), which reports its iteration count.
    ``method="jax"``: the same preconditioned problem through ``jax.scipy.sparse.linalg.cg``, which does not
    report iterations (``iterations = -1``).

    Derivatives are implicit (``implicit_solution``): the solve itself is not differentiated, and its
    solution carries the name ``SOLUTION``, so a checkpointed rollout that saves it (``calibrate``) recomputes
    a step in reverse mode without solving again.
    """
    if method not in ("pcg", "jax"):
        raise ValueError(f"method: unknown PPE solver {method!r}; allowed: 'pcg', 'jax'")
    x0 = jnp.where(system.active, x0, 0.0)
    u, (k, res) = _solve(lax.stop_gradient(system), lax.stop_gradient(b), lax.stop_gradient(x0), tol, maxiter,
                         method)
    u = implicit_solution(system, b, checkpoint_name(u, SOLUTION), tol, maxiter, method)
    info = SolveInfo(jnp.asarray(k, jnp.int32), res, res <= tol * 1.0001)
    return system.expand(u), info


def _solve(system: PoissonSystem, b, x0, tol: float, maxiter: int, method: str, matvec=None):
    """``(x, (iterations, |r| / |b|))`` of ``A x = b`` from ``x0`` by ``method`` (see ``solve_ppe``)."""
    mv = system.matvec if matvec is None else matvec
    if method == "pcg":
        x, k, res = pcg(mv, b, x0, system.precondition, tol, maxiter)
        return x, (k, res)
    x, _ = jax.scipy.sparse.linalg.cg(mv, b, x0=x0, tol=tol, atol=0.0, maxiter=maxiter, M=system.precondition)
    res = jnp.linalg.norm(b - mv(x)) / jnp.maximum(jnp.linalg.norm(b), jnp.finfo(b.dtype).tiny)
    return x, (jnp.asarray(-1, jnp.int32), res)


@functools.partial(jax.custom_jvp, nondiff_argnums=(3, 4, 5))
def implicit_solution(system: PoissonSystem, b, u, tol: float, maxiter: int, method: str):
    """``u``, the solution of ``A(system) u = b``, with the derivative of the exact solution:
    ``du = A^-1 (db - dA u)`` (a symmetric ``lax.custom_linear_solve``, so reverse mode takes one adjoint solve
    with the same operator, started from zero). The value passed as ``u`` is not differentiated."""
    return u


@implicit_solution.defjvp
def _implicit_solution_jvp(tol, maxiter, method, primals, tangents):
    system, b, u = primals
    d_system, db, _ = tangents
    _, dAu = jax.jvp(lambda s: s.matvec(u), (system,), (d_system,))
    sys_c = lax.stop_gradient(system)

    def solve(mv, rhs):
        return _solve(sys_c, rhs, jnp.zeros_like(rhs), tol, maxiter, method, mv)[0]

    du = lax.custom_linear_solve(sys_c.matvec, db - dAu, solve, solve, symmetric=True)
    return u, du
