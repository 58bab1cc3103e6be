"""Cell-list neighbour search equals brute force; overflow is flagged, never silent."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import build_neighbours, make_grid
from jaxsph.neighbours import brute_force_neighbours, compact


def _sets(nb):
    idx = np.asarray(nb.idx)
    n = idx.shape[0]
    return [set(row[row < n].tolist()) for row in idx]


def _case(kind, seed=0):
    rng = np.random.default_rng(seed)
    if kind == "random":
        pos = rng.uniform(0.0, 1.0, (400, 2))
    else:
        g = (np.arange(20) + 0.5) * 0.05
        pos = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    n_live = len(pos)
    pos = np.concatenate([pos, np.zeros((37, 2))])  # padding rows sit inside the box on purpose
    mask = np.arange(len(pos)) < n_live
    return jnp.asarray(pos), jnp.asarray(mask)


@pytest.mark.parametrize("kind", ["random", "lattice"])
def test_equals_brute_force(kind):
    """Cell-list lists equal brute force on random points and a lattice, with padding rows inside the box. Catches a
    search that misses pairs at the edge of the support or across cell borders, lists a pair twice or a particle as its
    own neighbour, or gives padding neighbours."""
    pos, mask = _case(kind)
    radius = 0.12
    grid = make_grid((-0.05, -0.05), (1.05, 1.05), radius, 0.05, cell_capacity=40, max_neighbours=60)
    nb = build_neighbours(pos, mask, radius, grid)
    assert not bool(nb.overflow) and not bool(nb.outside)
    ref = brute_force_neighbours(pos, mask, radius)
    assert _sets(nb) == ref
    assert np.all(np.asarray(nb.count)[~np.asarray(mask)] == 0)  # padding has no neighbours
    assert all(len(s) == c for s, c in zip(ref, np.asarray(nb.count)))


def test_overflow_detected():
    """Catches a cell or neighbour capacity exceeded without its flag (pairs silently dropped), one overflow reported as
    the other, or ``Grid.grown`` that does not enlarge the capacities."""
    pos, mask = _case("random", 1)
    grid = make_grid((-0.05, -0.05), (1.05, 1.05), 0.12, 0.05, cell_capacity=3, max_neighbours=60)
    assert bool(build_neighbours(pos, mask, 0.12, grid).cell_overflow)
    grid = make_grid((-0.05, -0.05), (1.05, 1.05), 0.12, 0.05, cell_capacity=40, max_neighbours=4)
    nb = build_neighbours(pos, mask, 0.12, grid)
    assert bool(nb.neighbour_overflow) and not bool(nb.cell_overflow)
    grown = grid.grown(True, True)
    assert grown.max_neighbours > grid.max_neighbours and grown.cell_capacity > grid.cell_capacity


def test_outside_and_radius_flags():
    """Catches a live particle outside the grid dropped without the ``outside`` flag, or a search radius wider than a
    cell (the 3 x 3 cells then miss pairs) that is not flagged."""
    pos, mask = _case("lattice")
    grid = make_grid((0.2, 0.2), (1.05, 1.05), 0.12, 0.05, cell_capacity=40, max_neighbours=60)
    assert bool(build_neighbours(pos, mask, 0.12, grid).outside)
    assert bool(build_neighbours(pos, mask, 0.2, grid).radius_too_large)


@pytest.mark.parametrize("n_cells", [50, 2**24])
def test_packed_cell_sort_is_a_stable_argsort(n_cells):
    """The cell order (one sort of packed ``cell * 2^b + i`` keys; int64 keys where int32 would overflow)
    equals a stable argsort, the sentinel cell ``n_cells`` included. Catches packed keys that overflow int32 (a wrong
    order at 2^24 cells), an order within a cell that is not by index, or particles outside the grid not sorted last."""
    from jaxsph.neighbours import _order_by_cell

    rng = np.random.default_rng(3)
    cell = rng.integers(0, min(n_cells, 40), 999)
    cell[::7] = n_cells  # particles outside the grid
    got = np.asarray(_order_by_cell(jnp.asarray(cell, jnp.int32), n_cells))
    np.testing.assert_array_equal(got, np.argsort(cell, kind="stable"))


def test_compact_keeps_the_first_entries_in_order():
    """``compact`` puts each row's kept values, in order, into its first slots and ``fill`` into the rest, and
    drops the kept values beyond ``width``. Catches a rank off by one (entries shifted or lost) and a rejected
    value written into a slot."""
    rng = np.random.default_rng(3)
    keep = rng.uniform(size=(50, 12)) < 0.4
    values = rng.integers(0, 1000, size=keep.shape)
    out = np.asarray(compact(jnp.asarray(keep), jnp.cumsum(jnp.asarray(keep), axis=1) - 1, jnp.asarray(values), 3, -1))
    for row, k, v in zip(out, keep, values):
        first = v[k][:3].tolist()
        assert row.tolist() == first + [-1] * (3 - len(first))
    assert (keep.sum(axis=1) > 3).any() and (keep.sum(axis=1) < 3).any()  # both cases exercised
