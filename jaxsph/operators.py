"""SPH operators on padded neighbour lists: density, pressure gradient, viscous term, Laplacian weights.

All sums run over the ``(n, k)`` neighbour slots; empty slots (index ``n``) contribute nothing.
Notation: ``r_ij = r_i - r_j``, ``grad_i W_ij = W'(|r_ij|) r_ij / |r_ij|``, ``eta = 0.1 h``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .kernels import Kernel
from .neighbours import Neighbours

__all__ = ["Pairs", "gather", "safe_norm", "make_pairs", "density", "pressure_gradient", "corrected_gradient",
           "shepard_average", "divergence", "viscous_acceleration", "laplacian_weights"]


def safe_norm(v):
    """``(n, 1)`` the Euclidean norm of each row of ``v`` ``(n, d)``, 0 for a zero row, with a finite derivative
    there (the norm's own derivative at 0 is NaN, and it would reach every gradient through the row)."""
    some = jnp.any(v != 0, axis=1, keepdims=True)
    return jnp.where(some, jnp.linalg.norm(jnp.where(some, v, 1.0), axis=1, keepdims=True), 0.0)


def gather(x, idx):
    """``x[idx]`` where index ``n`` (padding) reads 0. ``x``: ``(n, ...)``, idx: any shape, values in ``[0, n]``.

    A zero row is appended and the lookup skips bounds checks (faster than a filling gather in the CG
    loop: docs/performance.md); indices outside ``[0, n]`` are not allowed.
    """
    padded = jnp.concatenate([x, jnp.zeros((1,) + x.shape[1:], x.dtype)])
    return padded.at[idx].get(mode="promise_in_bounds")


class Pairs(eqx.Module):
    """Pair geometry for one neighbour list.

    Attributes:
        idx: ``(n, k)`` neighbour indices; valid: ``(n, k)`` real pairs.
        rij: ``(n, k, 2)`` ``r_i - r_j``;  r: ``(n, k)`` ``|r_ij|`` (1 on empty slots, 0 for two particles on one spot, whose gradient is 0).
        w: ``(n, k)`` ``W(r_ij)``;  dw: ``(n, k)`` ``W'(r_ij)``;  grad: ``(n, k, 2)`` ``grad_i W_ij``.
        w0: ``W(0)``, the self contribution.
        h: smoothing length.
    """

    idx: Array
    valid: Bool[Array, "n k"]
    rij: Float[Array, "n k 2"]
    r: Float[Array, "n k"]
    w: Float[Array, "n k"]
    dw: Float[Array, "n k"]
    grad: Float[Array, "n k 2"]
    w0: Float[Array, ""]
    h: Float[Array, ""]


def make_pairs(pos: Float[Array, "n 2"], nbrs: Neighbours, kernel: Kernel, h) -> Pairs:
    """Kernel values and gradients for every listed pair (padding slots zeroed)."""
    valid = nbrs.valid
    rij = pos[:, None, :] - gather(pos, nbrs.idx)
    r2 = jnp.sum(rij**2, axis=-1)
    apart = r2 > 0  # two particles on one spot (e.g. both stopped at a tank corner) have no direction
    r = jnp.where(apart, jnp.sqrt(jnp.where(valid & apart, r2, 1.0)), 0.0)
    w = jnp.where(valid, kernel.w(r, h), 0.0)
    dw = jnp.where(valid, kernel.dw(r, h), 0.0)
    grad = jnp.where(apart, dw / jnp.where(apart, r, 1.0), 0.0)[..., None] * rij
    return Pairs(nbrs.idx, valid, rij, r, w, dw, grad, kernel.w(jnp.zeros((), pos.dtype), h), jnp.asarray(h))


def density(pairs: Pairs, mass: Float[Array, " n"]) -> Float[Array, " n"]:
    """Summation density, eq. (10): ``rho_i = m_i W(0) + sum_j m_j W_ij``."""
    return mass * pairs.w0 + jnp.sum(gather(mass, pairs.idx) * pairs.w, axis=1)


def pressure_gradient(pairs: Pairs, p, rho, mass) -> Float[Array, "n 2"]:
    """Symmetric pressure gradient, eq. (7): ``(grad p / rho)_i = sum_j m_j (p_i/rho_i^2 + p_j/rho_j^2) grad_i W_ij``."""
    pr = p / rho**2
    coef = gather(mass, pairs.idx) * (pr[:, None] + gather(pr, pairs.idx))
    return jnp.sum(coef[..., None] * pairs.grad, axis=1)


def shepard_average(pairs: Pairs, f, vol) -> Float[Array, " n"]:
    """``(n,)`` the Shepard average of ``f`` over each particle's neighbours (itself left out),
    ``<f>_i = sum_j V_j f_j W_ij / sum_j V_j W_ij``, with volumes ``vol`` ``(n,)`` (0 leaves a particle out);
    ``f_i`` where no neighbour has weight."""
    w = gather(vol, pairs.idx) * pairs.w
    den = jnp.sum(w, axis=1)
    num = jnp.sum(w * gather(f, pairs.idx), axis=1)
    return jnp.where(den > 0, num / jnp.where(den > 0, den, 1.0), f)


def divergence(pairs: Pairs, vel, rho, mass) -> Float[Array, " n"]:
    """``(div u)_i = (1/rho_i) sum_j m_j (u_j - u_i) . grad_i W_ij``."""
    uji = gather(vel, pairs.idx) - vel[:, None, :]
    return jnp.sum(gather(mass, pairs.idx) * jnp.sum(uji * pairs.grad, axis=-1), axis=1) / rho


def corrected_gradient(pairs: Pairs, p, rho, mass, use=None) -> Float[Array, "n 2"]:
    """First-order consistent gradient ``(grad p)_i = B_i sum_j V_j (p_j - p_i) grad_i W_ij`` with
    ``V_j = m_j / rho_j`` and ``B_i = [sum_j V_j grad_i W_ij (x) (r_j - r_i)]^-1`` (Bonet & Lok 1999):
    exact for a linear ``p`` even where the kernel support is truncated. Where ``B_i`` is singular
    (fewer than two independent neighbours) it falls back to the uncorrected sum. ``use`` (``(n,)``,
    optional) marks the particles that may enter the sums. Returns ``(n, 2)``.
    """
    vol = gather(mass / rho if use is None else jnp.where(use, mass / rho, 0.0), pairs.idx)
    g = vol[..., None] * pairs.grad  # (n, k, 2)
    s = jnp.sum(g * (gather(p, pairs.idx) - p[:, None])[..., None], axis=1)  # (n, 2)
    m = jnp.einsum("nka,nkb->nab", g, -pairs.rij)  # sum_j V_j gradW (x) (r_j - r_i)
    det = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
    ok = det > 0.1
    safe = jnp.where(ok, det, 1.0)
    bx = (m[:, 1, 1] * s[:, 0] - m[:, 0, 1] * s[:, 1]) / safe
    by = (-m[:, 1, 0] * s[:, 0] + m[:, 0, 0] * s[:, 1]) / safe
    return jnp.where(ok[:, None], jnp.stack([bx, by], axis=1), s)


def _f_ij(pairs: Pairs):
    """``F_ij = r_ij . grad_i W_ij / (|r_ij|^2 + eta^2)`` (<= 0), eta = 0.1 h."""
    eta2 = (0.1 * pairs.h) ** 2
    return pairs.r * pairs.dw / (pairs.r**2 + eta2)


def viscous_acceleration(pairs: Pairs, vel, rho, mass, nu) -> Float[Array, "n 2"]:
    """Laminar viscous term, eq. (8), with ``mu_i = rho_i nu``:

    ``(nu lap u)_i = sum_j 4 m_j (mu_i + mu_j) F_ij / (rho_i + rho_j)^2 (u_i - u_j)
                   = sum_j 4 m_j nu F_ij / (rho_i + rho_j) (u_i - u_j)``.
    """
    rho_j = gather(rho, pairs.idx)
    rsum = rho[:, None] + rho_j
    coef = 4.0 * gather(mass, pairs.idx) * nu * rsum * _f_ij(pairs) / rsum**2
    uij = vel[:, None, :] - gather(vel, pairs.idx)
    return jnp.sum(jnp.where(pairs.valid, coef, 0.0)[..., None] * uij, axis=1)


def laplacian_weights(pairs: Pairs, rho, mass) -> Float[Array, "n k"]:
    """Symmetric weights ``a_ij = m_i m_j 8 (-F_ij) / (rho_i + rho_j)^2 >= 0`` of the Shao-Lo Laplacian.

    The Shao & Lo (2003) form of ``div(grad p / rho)`` is
    ``L(p)_i = sum_j m_j 8 / (rho_i + rho_j)^2 F_ij (p_i - p_j) = -(1/m_i) sum_j a_ij (p_i - p_j)``;
    row ``i`` scaled by ``m_i`` has the symmetric weights returned here (``a_ij = a_ji``).
    """
    rho_j = gather(rho, pairs.idx)
    a = -8.0 * mass[:, None] * gather(mass, pairs.idx) * _f_ij(pairs) / (rho[:, None] + rho_j) ** 2
    return jnp.where(pairs.valid, a, 0.0)
