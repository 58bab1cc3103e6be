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
  (``A = P^T L P``, a Galerkin restriction), which keeps ``A`` symmetric. Dummies carry no source.

Unknowns are stored in full ``(n,)`` vectors; rows that are not unknowns are an identity block
decoupled from the rest (``A = diag(A_uu, I)``, right-hand side 0), so ``A`` is SPD on all of R^n
whenever every connected group of unknowns touches the free surface.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jax import lax
from jaxtyping import Array, Bool, Float, Int

from .operators import Pairs, gather, laplacian_weights
from .particles import DUMMY, FLUID, WALL

__all__ = ["PoissonSystem", "assemble_ppe", "solve_ppe", "pcg", "SolveInfo"]


class PoissonSystem(eqx.Module):
    """Matrix-free PPE operator ``A = P^T L P`` (plus identity on non-unknowns).

    Attributes:
        idx: ``(n, k)`` neighbour indices;  a: ``(n, k)`` symmetric Laplacian weights.
        owner: ``(n,)`` the unknown that carries particle ``i``'s pressure (itself, or a dummy's wall).
        active: ``(n,)`` True for unknowns (fluid/wall particles off the free surface).
        diag: ``(n,)`` the exact diagonal of ``A`` (for the Jacobi preconditioner).
    """

    idx: Int[Array, "n k"]
    a: Float[Array, "n k"]
    owner: Int[Array, " n"]
    active: Bool[Array, " n"]
    diag: Float[Array, " n"]

    @property
    def wet(self) -> Bool[Array, " n"]:
        """``(n,)`` True where the particle's pressure is an unknown (its own, or its wall particle's)."""
        return gather(self.active, self.owner)

    def expand(self, u: Float[Array, " n"]) -> Float[Array, " n"]:
        """``p = P u``: pressure of every particle (0 on the free surface, a dummy's from its wall)."""
        return gather(jnp.where(self.active, u, 0.0), self.owner)

    def laplacian(self, p: Float[Array, " n"]) -> Float[Array, " n"]:
        """``(L p)_i = sum_j a_ij (p_i - p_j)`` for every particle."""
        return jnp.sum(self.a * (p[:, None] - gather(p, self.idx)), axis=1)

    def fold(self, q: Float[Array, " n"]) -> Float[Array, " n"]:
        """``P^T q``: each dummy's entry added to its wall particle's."""
        n = q.shape[0]
        return jax.ops.segment_sum(q, self.owner, num_segments=n + 1)[:n]

    def matvec(self, u: Float[Array, " n"]) -> Float[Array, " n"]:
        """``A u``: ``P^T L P u`` on unknowns, ``u`` elsewhere."""
        return jnp.where(self.active, self.fold(self.laplacian(self.expand(u))), u)


def assemble_ppe(pairs: Pairs, rho, mass, kind, wall_of, rho0: float, beta: float, source,
                 dry_walls: bool = False):
    """The PPE at the predicted positions.

    Args:
        pairs: pair geometry at ``r*``; rho: ``(n,)`` ``rho*``; mass, kind, wall_of: ``(n,)``.
        source: ``(n,)`` the right-hand side ``s_i`` of ``div(grad p / rho)_i = s_i``; eq. (14):
            ``s_i = (rho0 - rho*_i) / (rho0 dt^2)``.
        dry_walls: drop couplings between boundary particles where one belongs to a dry wall (see
            ``step.Physics``); the weights stay symmetric.
    Returns:
        ``(system, b, free_surface)``: the operator, the right-hand side ``b_i = -m_i s_i`` on unknowns
        (0 elsewhere), and the ``(n,)`` free-surface flag.
    """
    n = rho.shape[0]
    solid = (kind == FLUID) | (kind == WALL)
    free_surface = solid & (rho < beta * rho0)  # eq. (17)
    active = solid & ~free_surface
    owner = jnp.where(solid | (kind == DUMMY), wall_of, n)
    a = laplacian_weights(pairs, rho, mass)
    if dry_walls:
        # pairs of wall/dummy particles where one of them belongs to a dry wall (its wall particle is
        # on the free surface) carry no PPE coupling: a dry wall is not a free surface of the fluid
        boundary = (kind == WALL) | (kind == DUMMY)
        dry = boundary & ~gather(active, owner)  # PoissonSystem.wet, before the system exists
        a = jnp.where((boundary[:, None] & gather(dry, pairs.idx)) | (dry[:, None] & gather(boundary, pairs.idx)),
                      0.0, a)
    same = gather(owner, pairs.idx) == owner[:, None]
    row = jnp.sum(a, axis=1) - jnp.sum(jnp.where(same, a, 0.0), axis=1)
    diag = jax.ops.segment_sum(row, owner, num_segments=n + 1)[:n]
    diag = jnp.where(active, diag, 1.0)
    b = jnp.where(active, -mass * source, 0.0)
    return PoissonSystem(pairs.idx, a, owner, active, diag), b, free_surface


class SolveInfo(eqx.Module):
    """CG outcome: ``iterations`` (-1 where the solver does not report it) and relative ``residual``
    ``|b - A x| / |b|``; ``converged`` when the residual met the tolerance."""

    iterations: Int[Array, ""]
    residual: Float[Array, ""]
    converged: Bool[Array, ""]


def pcg(matvec, b, x0, inv_diag, tol: float, maxiter: int):
    """Jacobi-preconditioned conjugate gradients; stops at ``|r| <= tol |b|``.

    Returns ``(x, iterations, |r| / |b|)``.
    """
    bnorm = jnp.linalg.norm(b)
    thresh = tol * jnp.maximum(bnorm, jnp.finfo(b.dtype).tiny)
    r = b - matvec(x0)
    z = inv_diag * r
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
        z = inv_diag * r
        rz_new = jnp.vdot(r, z)
        return x, r, z + (rz_new / rz) * d, rz_new, k + 1

    x, r, _, _, k = lax.while_loop(cond, body, init)
    return x, k, jnp.linalg.norm(r) / jnp.maximum(bnorm, jnp.finfo(b.dtype).tiny)


def solve_ppe(system: PoissonSystem, b, x0, tol: float = 1e-6, maxiter: int = 1000, method: str = "pcg"):
    """Solve ``A u = b`` matrix-free; returns ``(p, info)`` with ``p = P u`` for every particle.

    ``method="pcg"`` (default): the Jacobi-preconditioned CG above, which reports its iteration count,
    wrapped in ``lax.custom_linear_solve(symmetric=True)`` so that gradients are taken implicitly (one
    adjoint CG solve with the same, symmetric, operator). ``method="jax"``: the same preconditioned
    problem through ``jax.scipy.sparse.linalg.cg`` (also implicitly differentiated; it does not report
    iterations, so ``iterations = -1``).
    """
    inv_diag = 1.0 / system.diag
    x0 = jnp.where(system.active, x0, 0.0)
    if method == "pcg":
        def solve(mv, rhs):
            x, k, res = pcg(mv, rhs, x0, inv_diag, tol, maxiter)
            return x, (k, res)

        u, (k, res) = lax.custom_linear_solve(system.matvec, b, solve, symmetric=True, has_aux=True)
    elif method == "jax":
        u, _ = jax.scipy.sparse.linalg.cg(system.matvec, b, x0=x0, tol=tol, atol=0.0, maxiter=maxiter,
                                          M=lambda r: inv_diag * r)
        k = jnp.asarray(-1)
        res = jnp.linalg.norm(b - system.matvec(u)) / jnp.maximum(jnp.linalg.norm(b), jnp.finfo(b.dtype).tiny)
    else:
        raise ValueError(f"method: unknown PPE solver {method!r}; allowed: 'pcg', 'jax'")
    info = SolveInfo(jnp.asarray(k, jnp.int32), res, res <= tol * 1.0001)
    return system.expand(u), info
