"""The default free surface (``jaxsph.surface``) on a square lattice at rest: the extrapolated pressure, the
factor ``kappa`` that balances eq. (7) on the top rows, and which wall particles are wet.

The lattice: ``NX x NY`` fluid particles of spacing ``DR``, the top row at ``y_s``; hydrostatic pressure
``rho g (y_s + DR / 2 - y)``, zero half a spacing above the top row where the water's surface is.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import Kernel, build_neighbours, dam_break, density, make_pairs
from jaxsph.neighbours import make_grid
from jaxsph.operators import pressure_gradient
from jaxsph.particles import FLUID, WALL
from jaxsph.scenes import lattice_mass
from jaxsph.surface import DELTA, extrapolation, free_surface, pressure_factor

DR, NX, NY = 0.01, 30, 14
RHO, G = 1000.0, 9.81


@functools.lru_cache(maxsize=None)
def _lattice(kernel="cubic", h_ratio=1.2):
    k, h = Kernel(kernel), h_ratio * DR
    x, y = np.meshgrid((np.arange(NX) + 0.5) * DR, (np.arange(NY) + 0.5) * DR, indexing="ij")
    pos = jnp.asarray(np.stack([x.ravel(), y.ravel()], 1))
    grid = make_grid((-DR, -DR), ((NX + 1) * DR, (NY + 1) * DR), k.support * h, DR)
    pairs = make_pairs(pos, build_neighbours(pos, jnp.ones(len(pos), bool), k.support * h, grid), k, h)
    mass = jnp.full(len(pos), lattice_mass(k, h_ratio, DR))
    y = np.asarray(pos[:, 1])
    rows = np.rint((y.max() - y) / DR).astype(int)  # 0: the top row
    middle = np.abs(np.asarray(pos[:, 0]) - NX * DR / 2) < 0.25 * NX * DR  # away from the lattice's sides
    return k, pairs, mass, pos, rows, middle


def _row_support(k, pairs, mass, pos, rows, middle, kappa, h_ratio=1.2):
    """Eq. (7) in rho0 with the hydrostatic pressure and ``kappa`` times it on the top row: each row's upward
    pressure acceleration over that of a deep row (the lattice's own gradient sum, 0.991 g for the cubic spline)."""
    y = np.asarray(pos[:, 1])
    p = RHO * G * (y.max() + DELTA * DR - y)
    p = jnp.asarray(np.where(rows == 0, kappa * p, p))
    acc = -np.asarray(pressure_gradient(pairs, p, jnp.full(len(p), RHO), mass))[:, 1]
    deep = acc[middle & (rows == 7)].mean()
    return np.array([acc[middle & (rows == r)].mean() / deep for r in range(4)])


def test_kappa_balances_the_top_rows_at_rest():
    """With ``kappa`` every row of a flat surface gets the interior's support within 0.3 % (measured 0.00, +0.18,
    -0.18 %); with ``kappa = 1`` the top row is 2.9 % short and the second row 2.9 % over (the truncated support).
    Catches a ``kappa`` computed for another layout, sign or offset (a 2 % error in it moves the top row 0.5 %)."""
    k, pairs, mass, pos, rows, middle = _lattice()
    kappa = float(pressure_factor(k, 1.2))
    assert kappa == pytest.approx(1.1222, abs=2e-4)
    balanced = _row_support(k, pairs, mass, pos, rows, middle, kappa)
    np.testing.assert_allclose(balanced, 1.0, atol=3e-3)
    plain = _row_support(k, pairs, mass, pos, rows, middle, 1.0)
    assert plain[0] < 0.975 and plain[1] > 1.025


@pytest.mark.parametrize("kernel, h_ratio, rest", [("quintic", 1.0, 5e-3), ("wendland", 1.3, 5e-3),
                                                   ("cubic", 1.3, 1e-2), ("cubic", 1.5, 2.5e-2)])
def test_kappa_for_other_kernels(kernel, h_ratio, rest):
    """The top row balanced within 0.1 % for other kernels and smoothing lengths (``kappa`` 1.162, 1.153, 1.243,
    1.457); ``kappa`` balances the top row only, and the rows below keep the truncation's redistribution, which grows
    with the support (measured +-0.3, 0.4, 0.9, 2.1 % on the second and third rows). Catches a ``kappa`` that holds for
    the cubic spline at h = 1.2 dr only."""
    k, pairs, mass, pos, rows, middle = _lattice(kernel, h_ratio)
    kappa = float(pressure_factor(k, h_ratio))
    support = _row_support(k, pairs, mass, pos, rows, middle, kappa, h_ratio)
    assert abs(support[0] - 1) < 1e-3
    np.testing.assert_allclose(support[1:], 1.0, atol=rest)


def test_kappa_is_differentiable_in_h():
    """d kappa / d h_ratio by AD against a central difference (the calibration differentiates through it)."""
    k = Kernel("cubic")
    ad = float(jax.grad(lambda h: pressure_factor(k, h))(1.2))
    fd = float((pressure_factor(k, 1.2 + 1e-5) - pressure_factor(k, 1.2 - 1e-5)) / 2e-5)
    assert ad == pytest.approx(fd, rel=1e-5) and abs(ad) > 0.1


def test_extrapolation_is_exact_for_the_hydrostatic_pressure():
    """On the top row the weights give the hydrostatic pressure at the row, ``rho g DR / 2``, from the pressure
    below it (exact for a pressure linear along the normal); rows below keep their own. Catches a wrong normal,
    distance or normalisation, donors above the surface, or a transpose that is not the rows' adjoint."""
    k, pairs, mass, pos, rows, middle = _lattice()
    rho = density(pairs, mass)
    kind = jnp.full(len(pos), FLUID)
    free = free_surface(pairs, pos, rho, kind, RHO, 0.98, DR, "extrapolated")
    assert np.all(np.asarray(free)[middle & (rows == 0)]) and not np.any(np.asarray(free)[middle & (rows > 0) & (rows < 6)])
    fl = jnp.ones(len(pos), bool)
    ext = extrapolation(pairs, mass, RHO, free, fl, ~free, DELTA * DR, len(pos))
    y = np.asarray(pos[:, 1])
    p = RHO * G * (y.max() + DELTA * DR - y)
    ps = np.asarray(ext.apply(jnp.where(free, 0.0, jnp.asarray(p))))
    top = middle & (rows == 0)
    np.testing.assert_allclose(ps[top], RHO * G * DELTA * DR, rtol=1e-9)
    np.testing.assert_array_equal(ps[middle & (rows > 0) & (rows < 6)], p[middle & (rows > 0) & (rows < 6)])
    # the transpose is the adjoint of the rows: <E u, q> = <u, E^T q> for random u (0 on the rows) and q
    rng = np.random.default_rng(0)
    u = jnp.where(free, 0.0, jnp.asarray(rng.normal(size=len(pos))))
    q = jnp.asarray(rng.normal(size=len(pos)))
    lhs = float(jnp.vdot(ext.apply(u) - u, q))
    rhs = float(jnp.vdot(u, ext.transpose(q) - q))
    assert abs(lhs) > 1.0 and lhs == pytest.approx(rhs, rel=1e-12)


def test_water_line_walls_are_wet():
    """A tank filled to 0.1 m: the wall particles beside the water (up to the top fluid row) are not on the free
    surface, whatever their density; those two spacings above the water are. Catches the water line's wall particles
    left at p = 0 (the surface's corner particles were then pushed into the wall with 0.27 g)."""
    scene = dam_break(column=(0.1, 0.1), tank=(0.1, 0.15), dr=DR)
    P = scene.particles()
    k, h = Kernel("cubic"), scene.h_ratio * DR
    nb = build_neighbours(P.pos, P.mask, k.support * h, scene.grid())
    pairs = make_pairs(P.pos, nb, k, h)
    rho = density(pairs, P.mass)
    free = np.asarray(free_surface(pairs, P.pos, rho, P.kind, RHO, 0.98, DR, "extrapolated"))
    paper = np.asarray(free_surface(pairs, P.pos, rho, P.kind, RHO, 0.98, DR, "paper"))
    x, y, kind = np.asarray(P.pos[:, 0]), np.asarray(P.pos[:, 1]), np.asarray(P.kind)
    side = (kind == WALL) & (x < 0)
    top = y[kind == FLUID].max()
    beside = side & (y > 0) & (y <= top + 1e-9)
    assert beside.sum() == 10 and not free[beside].any()
    assert paper[side & np.isclose(y, top)].all()  # eq. (17) alone puts the water line's wall particle on it
    assert free[side & (y > top + 1.5 * DR)].all()


def test_position_flag_reads_a_cut_off_support_not_sparse_water():
    """``flag="position"`` (``position_divergence`` below 1.5): on the lattice at rest it flags the top row only, as
    eq. (17) does (the divergence is 1.98 inside, 1.28 on the top row and 1.92 on the second). Spread uniformly by
    2 % (each particle's density 4 % low), eq. (17) flags every particle while the position flag still flags the
    top row only. Catches the divergence's sign or factor, or a flag that reads the density."""
    from jaxsph.surface import POSITION_DIVERGENCE, position_divergence

    k, pairs, mass, pos, rows, middle = _lattice()
    kind = jnp.full(len(pos), FLUID)
    divr = np.asarray(position_divergence(pairs, DR))
    inside = middle & (rows >= 3) & (rows <= NY - 4)
    np.testing.assert_allclose(divr[inside], 1.982, atol=0.005)
    assert POSITION_DIVERGENCE == 1.5
    for scale in (1.0, 1.02):
        spread = pos * scale
        p2 = make_pairs(spread, build_neighbours(spread, jnp.ones(len(pos), bool), 2 * 1.2 * DR * 1.05,
                        make_grid((-DR, -DR), ((NX + 2) * DR, (NY + 2) * DR), 2 * 1.2 * DR * 1.05, DR)), k, 1.2 * DR)
        rho = density(p2, mass)
        by_pos = np.asarray(free_surface(p2, spread, rho, kind, RHO, 0.98, DR, "extrapolated", "position"))
        by_rho = np.asarray(free_surface(p2, spread, rho, kind, RHO, 0.98, DR, "extrapolated", "density"))
        assert by_pos[middle & (rows == 0)].all() and not by_pos[middle & (rows >= 1) & (rows <= NY - 2)].any()
        if scale == 1.0:
            assert (by_rho[middle] == by_pos[middle]).all()
        else:
            assert by_rho[middle & (rows >= 1) & (rows <= NY - 2)].all()
