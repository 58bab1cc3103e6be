"""Cell-list (linked-list) neighbour search, jit-compiled, with fixed capacities.

The domain is covered by square cells at least as wide as the search radius; a particle's neighbours
are among the particles of the 3 x 3 cells around its own. Capacities are static (``cell_capacity``
particles per cell, ``max_neighbours`` per particle) and the result is a padded index array. Every
way a capacity can be exceeded is detected and returned as a flag (never silently dropped): the caller
checks the flags after the step and re-runs with larger buffers (see ``simulate``).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jaxtyping import Array, Bool, Float, Int

__all__ = ["Grid", "Neighbours", "build_neighbours", "brute_force_neighbours", "make_grid", "compact"]


class Grid(eqx.Module):
    """A fixed cell grid (all fields static: a change recompiles).

    Cells are ``cell`` wide; cell ``(ix, iy)`` covers ``origin + [ix, ix+1) * cell`` x ``[iy, iy+1) * cell``.
    The capacities of a run's fixed-size buffers live here, so that an overflow grows them all in one place:
    ``cell_capacity`` particles per cell, ``max_neighbours`` per particle and ``surface_share``, the share of the
    particles that may be rows of the extrapolated free surface (``surface_rows``).
    """

    origin: tuple[float, float] = eqx.field(static=True)
    cell: float = eqx.field(static=True)
    shape: tuple[int, int] = eqx.field(static=True)
    cell_capacity: int = eqx.field(static=True)
    max_neighbours: int = eqx.field(static=True)
    surface_share: float = eqx.field(static=True, default=0.2)

    @property
    def n_cells(self) -> int:
        """The number of cells of the grid."""
        return self.shape[0] * self.shape[1]

    def surface_rows(self, n: int) -> int:
        """The number of surface rows (``surface.SurfaceRows``) for ``n`` particles: ``surface_share`` of them."""
        return max(1, min(n, math.ceil(self.surface_share * n)))

    def grown(self, cells: bool, neighbours: bool, surface: bool = False) -> "Grid":
        """The same grid with the overflowed capacities enlarged by half."""
        return Grid(
            self.origin,
            self.cell,
            self.shape,
            self.cell_capacity + (max(2, self.cell_capacity // 2) if cells else 0),
            self.max_neighbours + (max(4, self.max_neighbours // 2) if neighbours else 0),
            min(1.0, self.surface_share * 1.5) if surface else self.surface_share,
        )


def make_grid(lo, hi, radius: float, dr: float, cell_capacity: int | None = None,
              max_neighbours: int | None = None) -> Grid:
    """A grid covering the box ``lo``..``hi`` (m) with cells of side ``radius`` (>= search radius).

    Default capacities come from the lattice density 1/dr^2 with a margin for compression; they are
    only starting values: an overflow is detected and the run grows them.
    """
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    shape = tuple(int(v) for v in np.maximum(np.ceil((hi - lo) / radius), 1))
    per_cell = (radius / dr) ** 2
    if cell_capacity is None:
        cell_capacity = int(math.ceil(per_cell * 1.25)) + 2
    if max_neighbours is None:
        # the lattice has pi (radius/dr)^2 particles in a support; 1.25 times that covers the dam breaks
        # through the impact (docs/performance.md), and every (n, k) pair array and each CG iteration
        # costs in proportion to it
        max_neighbours = int(math.ceil(math.pi * per_cell * 1.25)) + 2
    # a hair wider than asked (1e-6: above float32 rounding), so that the same radius computed in another
    # order (``support * h`` with a traced h) still fits the cell
    cell = float(radius) * (1.0 + 1e-6)
    return Grid((float(lo[0]), float(lo[1])), cell, shape, cell_capacity, max_neighbours)


class Neighbours(eqx.Module):
    """Padded neighbour lists.

    Attributes:
        idx: ``(n, k)`` neighbour indices (self excluded); unused slots hold ``n``.
        count: ``(n,)`` number of neighbours found (may exceed ``k`` on overflow).
        cell_overflow: a cell held more particles than ``cell_capacity``.
        neighbour_overflow: a particle had more than ``max_neighbours`` neighbours.
        outside: a live particle lay outside the grid (it has no neighbours).
        radius_too_large: the search radius exceeded the cell size (3 x 3 cells would miss pairs).
    """

    idx: Int[Array, "n k"]
    count: Int[Array, " n"]
    cell_overflow: Bool[Array, ""]
    neighbour_overflow: Bool[Array, ""]
    outside: Bool[Array, ""]
    radius_too_large: Bool[Array, ""]

    @property
    def valid(self) -> Bool[Array, "n k"]:
        """``(n, k)`` True where ``idx`` names a real neighbour."""
        return self.idx < self.idx.shape[0]

    @property
    def overflow(self) -> Bool[Array, ""]:
        """A cell or neighbour capacity was exceeded (the list is incomplete)."""
        return self.cell_overflow | self.neighbour_overflow


def build_neighbours(pos: Float[Array, "n 2"], mask: Bool[Array, " n"], radius, grid: Grid) -> Neighbours:
    """All pairs ``|r_i - r_j| < radius`` among live particles, by a cell list.

    Particles are sorted by cell index and laid into a dense ``(cells, cell_capacity)`` table; the
    ``9 * cell_capacity`` candidates of a particle are read from its 3 x 3 cells, filtered by distance
    and compacted (in cell order) into ``max_neighbours`` slots.

    Args:
        pos: ``(n, 2)`` positions [m];  mask: ``(n,)`` live particles.
        radius: search radius [m] (may be traced; at most ``grid.cell``, else ``radius_too_large``).
        grid: the cell grid and its capacities.
    Returns:
        ``Neighbours`` with an ``(n, grid.max_neighbours)`` index array and the overflow flags.
    """
    n = pos.shape[0]
    nx, ny = grid.shape
    cap, kmax = grid.cell_capacity, grid.max_neighbours
    ij = jnp.floor((pos - jnp.asarray(grid.origin)) / grid.cell).astype(jnp.int32)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
    live = mask & inside
    cell_id = jnp.where(live, ij[:, 0] + nx * ij[:, 1], grid.n_cells)  # sentinel cell for the rest
    order = _order_by_cell(cell_id, grid.n_cells)
    sorted_id = cell_id[order]
    counts = jnp.bincount(cell_id, length=grid.n_cells + 1)  # the sentinel's count last
    start = jnp.cumsum(counts) - counts  # first sorted slot of each cell

    # dense cell table (n_cells + 1, cap) of particle indices (n = empty); the sentinel row stays empty
    slot = jnp.arange(n) - start[sorted_id]
    table = jnp.full((grid.n_cells + 1, cap), n, jnp.int32)
    table = table.at[sorted_id, slot].set(order.astype(jnp.int32), mode="drop").at[grid.n_cells].set(n)

    offs = np.array([(dx, dy) for dy in (-1, 0, 1) for dx in (-1, 0, 1)], np.int32)  # (9, 2)
    nbx = ij[:, :1] + offs[None, :, 0]
    nby = ij[:, 1:] + offs[None, :, 1]
    nb_ok = (nbx >= 0) & (nbx < nx) & (nby >= 0) & (nby < ny) & live[:, None]
    nb_id = jnp.where(nb_ok, nbx + nx * nby, grid.n_cells)  # (n, 9)
    cand = table[nb_id].reshape(n, -1)  # (n, 9 cap)
    far = jnp.full((1, 2), jnp.inf, pos.dtype)
    d = jnp.concatenate([pos, far])[cand] - pos[:, None, :]  # (n, 9 cap, 2)
    ok = (d[..., 0] ** 2 + d[..., 1] ** 2 < radius**2) & (cand != jnp.arange(n)[:, None])

    # slot of each accepted candidate: its rank among the accepted ones, by a prefix sum within each
    # cell and over the 9 cells (two small triangular matmuls; exact in float32 below 2^24)
    within = ok.reshape(n, 9, cap).astype(jnp.float32) @ jnp.triu(jnp.ones((cap, cap), jnp.float32))
    before = within[..., -1] @ jnp.triu(jnp.ones((9, 9), jnp.float32), 1)  # (n, 9) exclusive
    rank = (within + before[..., None]).reshape(n, -1).astype(jnp.int32) - 1
    count = rank[:, -1] + 1
    return Neighbours(
        idx=compact(ok, rank, cand, kmax, n),
        count=count,
        cell_overflow=jnp.max(counts[: grid.n_cells]) > cap,
        neighbour_overflow=jnp.max(count) > kmax,
        outside=jnp.any(mask & ~inside),
        radius_too_large=jnp.asarray(radius > grid.cell),
    )


def compact(keep: Bool[Array, "m c"], rank: Int[Array, "m c"], values: Array, width: int, fill) -> Array:
    """``(m, width)``: each row's kept ``values`` at the slots ``rank`` gives them (``rank`` counts the kept entries
    before each one), ``fill`` in the slots left over; kept entries ranked ``width`` or later are dropped.

    The entries are scattered into a flat ``(m (width + 1),)`` array whose last slot of each row takes the
    rejected and the dropped ones (a flat scatter is faster than a 2-d one or a sort on XLA:CPU, and here faster
    than dropping them by an index out of range).
    """
    m = keep.shape[0]
    dest = jnp.arange(m)[:, None] * (width + 1) + jnp.where(keep & (rank < width), rank, width)
    out = jnp.full((m * (width + 1),), fill, values.dtype).at[dest.reshape(-1)].set(
        jnp.where(keep, values, fill).reshape(-1), mode="promise_in_bounds")
    return out.reshape(m, width + 1)[:, :width]


def _order_by_cell(cell_id: Int[Array, " n"], n_cells: int) -> Int[Array, " n"]:
    """The stable argsort of ``cell_id`` (values in ``[0, n_cells]``), as one sort of packed keys
    ``cell_id * 2^b + i`` (faster than a stable argsort, which sorts a (key, index) pair on XLA:CPU;
    docs/performance.md);
    a plain stable argsort where the keys do not fit the integer type."""
    n = cell_id.shape[0]
    b = max(1, (n - 1).bit_length())
    if (n_cells + 1) << b < 2**31:
        itype = jnp.int32
    elif jax.dtypes.canonicalize_dtype(jnp.int64) == jnp.int64 and (n_cells + 1) << b < 2**63:
        itype = jnp.int64
    else:
        return jnp.argsort(cell_id, stable=True)
    key = (cell_id.astype(itype) << b) | jnp.arange(n, dtype=itype)
    return (lax.sort(key) & ((1 << b) - 1)).astype(jnp.int32)


def brute_force_neighbours(pos, mask, radius) -> list[set[int]]:
    """Reference all-pairs search (numpy, O(n^2)): for each particle the set of neighbour indices."""
    pos = np.asarray(pos)
    mask = np.asarray(mask)
    d2 = np.sum((pos[:, None] - pos[None]) ** 2, axis=-1)
    close = (d2 < float(radius) ** 2) & mask[:, None] & mask[None, :]
    np.fill_diagonal(close, False)
    return [set(np.nonzero(row)[0].tolist()) for row in close]
