"""SPH operators against analytic fields, on a square lattice and on a perturbed one.

Each tolerance is stated with the error a wrong factor or sign would give: the operators' discretisation
error on the lattice (cubic spline, h = 1.2 dr) is 1-2 %, so a 10 % factor error fails every bound here.
``experiments/mutants.py`` checks that these tests fail for deliberately wrong operators.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import FLUID, Kernel, assemble_ppe, build_neighbours, dam_break, density, make_pairs
from jaxsph.neighbours import make_grid
from jaxsph.operators import divergence, pressure_gradient, viscous_acceleration
from jaxsph.particles import DUMMY
from jaxsph.scenes import lattice_mass

DR, N = 0.01, 24
RHO, G = 1000.0, 9.81


def _lattice(jitter):
    """``N x N`` particles of spacing ``DR``, each moved by up to ``jitter * DR``: pairs, rho, mass,
    positions and the interior mask (full kernel support)."""
    k, h = Kernel("cubic"), 1.2 * DR
    g = (np.arange(N) + 0.5) * DR
    pos = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    pos = jnp.asarray(pos + np.random.default_rng(1).uniform(-jitter, jitter, pos.shape) * DR)
    grid = make_grid((-DR, -DR), ((N + 1) * DR, (N + 1) * DR), k.support * h, DR)
    pairs = make_pairs(pos, build_neighbours(pos, jnp.ones(len(pos), bool), k.support * h, grid), k, h)
    mass = jnp.full(len(pos), lattice_mass(k, 1.2, DR))
    x, y = np.asarray(pos[:, 0]), np.asarray(pos[:, 1])
    lo, hi = 6 * DR, (N - 6) * DR
    inner = (x > lo) & (x < hi) & (y > lo) & (y < hi)
    return pairs, density(pairs, mass), mass, pos, inner


def _check(value, exact, jitter, rtol):
    """Relative error ``|value - exact| / |exact|`` (the vector norm) below ``rtol``: at every interior
    particle on the lattice; on the perturbed lattice, whose pointwise values carry the particle-disorder
    noise of SPH, for the interior mean."""
    value, exact = np.asarray(value), np.asarray(exact, float)
    if jitter:
        value = value.mean(axis=0, keepdims=True)
    err = np.linalg.norm(np.reshape(value - exact, (len(value), -1)), axis=1) / np.linalg.norm(exact)
    assert err.max() < rtol, err.max()


@pytest.mark.parametrize("jitter", [0.0, 0.03])
def test_viscous_term_of_a_quadratic_velocity(jitter):
    """Morris form (eq. 8) of ``u = (3 y^2, 2 x^2 + x y)``: ``nu lap u = nu (6, 4)``. Measured: 1.9 % off on
    the lattice, 2 % in the mean on the perturbed one; bound 4 %. Catches a flipped sign (-100 %) and
    any factor error of 5 % or more."""
    pairs, rho, mass, pos, inner = _lattice(jitter)
    x, y = pos[:, 0], pos[:, 1]
    nu = 1e-3
    u = jnp.stack([3 * y**2, 2 * x**2 + x * y], axis=1)
    acc = viscous_acceleration(pairs, u, rho, mass, nu) / nu
    _check(acc[inner], [6.0, 4.0], jitter, 0.04)


@pytest.mark.parametrize("jitter", [0.0, 0.03])
def test_divergence_of_a_linear_velocity(jitter):
    """``div u`` of ``u = (2 x + 3 y, -x + 5 y)`` is 7. Measured: 0.9 % off on the lattice; bound 2 %:
    catches a wrong sign or a factor error of 3 % or more."""
    pairs, rho, mass, pos, inner = _lattice(jitter)
    x, y = pos[:, 0], pos[:, 1]
    div = divergence(pairs, jnp.stack([2 * x + 3 * y, -x + 5 * y], axis=1), rho, mass)
    _check(div[inner], 7.0, jitter, 0.02)


@pytest.mark.parametrize("jitter", [0.0, 0.03])
def test_pressure_gradient_of_a_linear_pressure(jitter):
    """Eq. (7) of the hydrostatic pressure plus a horizontal part, ``p = rho g (0.3 - y) + 500 x``:
    ``grad p / rho = (0.5, -g)``. Measured: 0.9 % off on the lattice; bound 2 % (a 0.8 factor is 20 %
    off, a flipped sign 200 %)."""
    pairs, rho, mass, pos, inner = _lattice(jitter)
    p = RHO * G * (0.3 - pos[:, 1]) + 500.0 * pos[:, 0]
    if jitter:  # eq. (7) is not zeroth-order consistent: on a disordered lattice a constant offset adds
        p = p - jnp.mean(p[inner])  # noise ~ offset / dr; keep the offset small to test the mean
    _check(pressure_gradient(pairs, p, rho, mass)[inner], [0.5, -G], jitter, 0.02)


def test_pressure_gradient_at_a_wall_with_mirrored_dummies():
    """At the floor, the hydrostatic pressure on fluid and wall particles with each dummy taking its wall
    particle's pressure (``PoissonSystem.expand``, p = P u) gives eq. (7) within 4 % of g on the first
    fluid row (measured: 3.5 %, and 0.9 % from the second row up). Dummies left at p = 0 give 34 % off;
    dummies not coupled at all pull the first row into the wall."""
    scene = dam_break(column=(0.2, 0.1), tank=(0.2, 0.15), dr=DR)
    P = scene.particles()
    k, h = Kernel("cubic"), 1.2 * DR
    pairs = make_pairs(P.pos, build_neighbours(P.pos, P.mask, k.support * h, scene.grid()), k, h)
    rho = density(pairs, P.mass)
    p_linear = RHO * G * (0.1 - P.pos[:, 1])
    # every fluid and wall particle is an unknown (beta = 0: no free surface), so expand(u) mirrors
    # each dummy from its wall particle
    system, _, _ = assemble_ppe(pairs, rho, P.mass, P.kind, P.wall_of, RHO, 0.0, jnp.zeros_like(rho))
    p = system.expand(p_linear)
    kind = np.asarray(P.kind)
    np.testing.assert_array_equal(np.asarray(p)[kind == DUMMY], np.asarray(p_linear)[np.asarray(P.wall_of)][kind == DUMMY])
    grad = np.asarray(pressure_gradient(pairs, p, rho, P.mass))
    x, y = np.asarray(P.pos[:, 0]), np.asarray(P.pos[:, 1])
    for row, rtol in ((0, 0.04), (1, 0.012)):
        sel = (kind == FLUID) & np.isclose(y, (row + 0.5) * DR) & (x > 0.05) & (x < 0.15)
        np.testing.assert_allclose(grad[sel, 1], -G, rtol=rtol)
        np.testing.assert_allclose(grad[sel, 0], 0.0, atol=1e-9)


def test_pressure_roughness_of_known_fields():
    """``step.pressure_roughness`` (the RMS of ``p_i`` minus the Shepard average of its neighbours): 0 for a linear
    pressure on the interior of the lattice (its support is symmetric), and for a checkerboard ``+-a`` on top of
    it the value of a brute-force sum over every particle pair within the support, ``a (1 + c)`` with
    ``c = sum_j s_j W_ij / sum_j W_ij`` of the neighbours' signs ``s_j`` (about 0.5 for the cubic spline at
    h = 1.2 dr). A missing ``p_i``, a wrong sign of the average or the particle itself in it changes the
    checkerboard's value by 60 % or more."""
    from jaxsph.step import pressure_roughness

    pairs, rho, mass, pos, inner = _lattice(0.0)
    x, y = np.asarray(pos[:, 0]), np.asarray(pos[:, 1])
    kind = jnp.full(len(pos), FLUID)
    vol = mass / rho
    linear = 2.0e3 - 1.5e4 * y + 3.0e3 * x
    assert float(pressure_roughness(pairs, jnp.asarray(linear), vol, kind, jnp.asarray(inner))) < 1e-9 * 2e3
    ij = np.rint(np.stack([x, y], 1) / DR - 0.5).astype(int)
    a = 50.0
    sign = np.where(ij.sum(1) % 2 == 0, 1.0, -1.0)
    got = float(pressure_roughness(pairs, jnp.asarray(linear + a * sign), vol, kind, jnp.asarray(inner)))
    k, h = Kernel("cubic"), 1.2 * DR
    d = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    w = np.where((d > 0) & (d < k.support * h), np.asarray(k.w(jnp.asarray(d), h)), 0.0) * np.asarray(vol)[None, :]
    p = linear + a * sign
    dev = (p - (w @ p) / w.sum(1))[inner]
    expected = np.sqrt(np.mean(dev**2))
    assert got == pytest.approx(expected, rel=1e-9)
    assert 1.3 * a < expected < 1.8 * a
