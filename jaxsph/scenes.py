"""Scenes: a rectangular dam break (optionally behind a lifting gate), its laboratory presets (two fronts,
one wall pressure), and a hydrostatic tank.

Geometry (all lengths in m). The tank's inner faces are ``x = 0`` (left), ``x = L`` (right) and
``y = 0`` (bottom); the top is open. The fluid fills the ``W x H`` column exactly: ``nx x ny`` particles
(``n_cols``, the nearest whole numbers of spacings) at ``((i + 1/2) dx, (j + 1/2) dy)`` with ``dx = W / nx``
and ``dy = H / ny``, within half a spacing of ``dr`` wherever ``dr`` does not divide the column (a lattice of
``floor(W / dr)`` columns of ``dr`` would start case 1 at dr = 0.003 with 1.4 % less width and water). The
tank's lattice has the spacing ``L / nL`` along ``x`` and ``dr`` along ``y``: the wall row half a spacing
outside each face and ``n_dummy`` rows of dummy particles behind it (two for the cubic spline at
``h = 1.2 dr``, as in the paper; as many as the kernel support needs otherwise). A dummy takes the pressure of
the wall particle on its normal line (for the corner blocks: the corner wall particle). The gate of case 2 is
a wall row at ``x = W + dr/2`` with dummies behind it, lifted at ``gate_speed``. Each lattice's particles have
the mass of eq. (9) on that lattice (``lattice_mass``).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from .kernels import Kernel
from .neighbours import Grid, make_grid
from .particles import DUMMY, FLUID, PAD, WALL, Particles

__all__ = ["Scene", "dam_break", "koshizuka_oka", "cruchaga", "hydrostatic", "buchner", "get_scene", "SCENES",
           "lattice_mass", "PAPER_COUNTS"]

# Total particles (fluid + wall + dummy) reported by the paper, per dr.
PAPER_COUNTS = {
    "koshizuka-oka": {0.003: 5953, 0.004: 3531, 0.006: 1834, 0.008: 1165},
    "cruchaga": {0.003: 2479, 0.004: 1621, 0.006: 886, 0.008: 636},
}

H_RATIO_RANGE = (1.0, 2.0)


def check_parameters(h_ratio, nu) -> None:
    """``ValueError`` naming ``h_ratio`` outside ``H_RATIO_RANGE`` or ``nu`` [m^2/s] that is not a finite number
    >= 0 (a NaN fails both)."""
    lo, hi = H_RATIO_RANGE
    if isinstance(h_ratio, bool) or not (isinstance(h_ratio, (int, float)) and lo <= h_ratio <= hi):
        raise ValueError(f"h_ratio: {h_ratio} outside the supported range [{lo}, {hi}]")
    if isinstance(nu, bool) or not (isinstance(nu, (int, float)) and math.isfinite(nu) and nu >= 0):
        raise ValueError(f"nu: must be >= 0 m^2/s, got {nu!r}")


def _check_positive(name, value):
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name}: must be a positive number, got {value!r}")


@dataclasses.dataclass(frozen=True)
class Scene:
    """A rectangular water column in a rectangular open tank.

    Attributes:
        name: scene name (``dam-break``, ``koshizuka-oka``, ``cruchaga``, ``hydrostatic``, ``buchner``).
        column: ``(W, H)`` width and height of the water column against the left wall [m].
        tank: ``(L, H_t)`` tank length and wall height [m].
        dr: particle spacing [m].
        kernel: kernel name;  h_ratio: ``h / dr``;  nu: kinematic viscosity (0: inviscid).
        kernel_weight: the weight ``w`` of a blended kernel ``a+b``, ``(1 - w) W_a + w W_b`` (0 otherwise).
        gate_speed: lifting speed of a gate at ``x = W`` [m/s]; ``None``: released instantly (no gate).
        gauge_x: x of the water-height gauge (m from the left face).
        t_end: default end time [s].
        released: False for a tank at rest (hydrostatic); only changes reporting.
        physics: ``((name, value), ...)`` options of ``step.Physics`` this scene runs with unless the
            caller sets them (``simulate(..., **physics_kw)``, ``--ppe-source``, ``--surface``); empty:
            the package's defaults. A caller's ``source`` also replaces the scene's ``relaxation``.
        probes: ``((x, y), ...)`` pressure probes [m] every run of the scene samples (``probes``), before
            any the caller adds.
    """

    name: str
    column: tuple[float, float]
    tank: tuple[float, float]
    dr: float
    kernel: str = "cubic"
    h_ratio: float = 1.2
    nu: float = 1e-6
    kernel_weight: float = 0.0
    gate_speed: float | None = None
    gauge_x: float | None = None
    t_end: float = 0.42
    released: bool = True
    physics: tuple = ()
    probes: tuple = ()

    def __post_init__(self):
        for what, pair, dims in (("column", self.column, ("width", "height")),
                                 ("tank", self.tank, ("length", "height"))):
            if len(pair) != 2:
                raise ValueError(f"{what}: expected two numbers ({' '.join(dims)}), got {pair!r}")
            for dim, v in zip(dims, pair):
                if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                    raise ValueError(f"{what}: the {dim} must be a positive number of metres, got {v!r}")
        for dim, k in (("width", 0), ("height", 1)):
            if self.column[k] > self.tank[k] + 1e-12:
                raise ValueError(f"column: the {dim} {self.column[k]} m exceeds the tank's "
                                 f"{'length' if k == 0 else 'height'} {self.tank[k]} m")
        _check_positive("dr", self.dr)
        if self.dr > min(self.column) / 4:
            raise ValueError(f"dr: {self.dr} m is too large for the {self.column[0]} x {self.column[1]} m column; "
                             f"allowed range (0, {min(self.column) / 4:g}] (four particles across its smaller side)")
        kernel = Kernel(self.kernel)  # ValueError naming the allowed kernels (or blends 'a+b')
        w = self.kernel_weight
        if isinstance(w, bool) or not (isinstance(w, (int, float)) and 0.0 <= w <= 1.0):
            raise ValueError(f"kernel_weight: {w!r} outside the allowed range [0, 1]")
        if w and not kernel.is_blend:
            raise ValueError(f"kernel_weight: {w} needs a blended kernel 'a+b' (kernel {self.kernel!r})")
        check_parameters(self.h_ratio, self.nu)
        if self.gate_speed is not None and not (math.isfinite(self.gate_speed) and self.gate_speed > 0):
            raise ValueError(f"gate_speed: must be > 0 m/s (or no gate), got {self.gate_speed!r}")
        if self.gate_speed is not None and self.column[0] > self.tank[0] - 4 * self.dr:
            raise ValueError("gate_speed: a gate needs the column narrower than the tank by 4 dr")
        _check_positive("t_end", self.t_end)
        if not all(isinstance(kv, tuple) and len(kv) == 2 and isinstance(kv[0], str) for kv in self.physics):
            raise ValueError(f"physics: expected ((name, value), ...) pairs of Physics options, got {self.physics!r}")

    def replace(self, **kw) -> "Scene":
        """A copy with the fields ``kw`` changed (checked again)."""
        return dataclasses.replace(self, **kw)

    @property
    def n_dummy(self) -> int:
        """Rows of dummy particles: enough for the wall row's full kernel support, at least two."""
        return max(2, math.floor(Kernel(self.kernel).support * self.h_ratio + 1e-9))

    @property
    def n_cols(self) -> tuple[int, int]:
        """Fluid lattice size ``(nx, ny)``: ``W / dr`` and ``H / dr`` rounded half up."""
        return (_cells(self.column[0], self.dr), _cells(self.column[1], self.dr))

    @property
    def fluid_spacing(self) -> tuple[float, float]:
        """``(dx, dy)`` of the fluid lattice: ``(W / nx, H / ny)`` [m] (``dr`` where it divides the side)."""
        return tuple(_spacing(side, n, self.dr) for side, n in zip(self.column, self.n_cols))

    @property
    def tank_spacing(self) -> tuple[float, float]:
        """``(L / nL, dr)``: the spacing of the tank's lattice (walls and dummies) [m]."""
        return (_spacing(self.tank[0], self.tank_cells[0], self.dr), self.dr)

    @property
    def tank_cells(self) -> tuple[int, int]:
        """The tank in lattice cells: ``L / dr`` and ``H_t / dr`` rounded half up."""
        return (_cells(self.tank[0], self.dr), _cells(self.tank[1], self.dr))

    @property
    def length(self) -> float:
        """The tank length ``L``: the inner face of the right wall [m]."""
        return self.tank[0]

    @property
    def wall_top(self) -> float:
        """Height of the top face of the tank walls on the lattice [m] (``tank[1]`` rounded to rows)."""
        return self.tank_cells[1] * self.dr

    @property
    def velocity_scale(self) -> float:
        """Largest expected fluid speed: ``2 sqrt(g H)`` (Ritter front speed). A gate's own speed bounds
        the time step separately (``step.time_step``)."""
        return 2.0 * math.sqrt(9.81 * self.column[1])

    def lattice(self):
        """Host-side particle lattice: ``(pos (m, 2), kind (m,), wall_of (m,), moving (m,))`` (numpy)."""
        dr, nd = self.dr, self.n_dummy
        nx, ny = self.n_cols
        nL, nH = self.tank_cells
        sites, kinds, moving = [], [], []

        ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        fluid_ij = np.stack([ii.ravel(), jj.ravel()], 1)

        ii, jj = np.meshgrid(np.arange(-(nd + 1), nL + nd + 1), np.arange(-(nd + 1), nH), indexing="ij")
        ij = np.stack([ii.ravel(), jj.ravel()], 1)
        interior = (ij[:, 0] >= 0) & (ij[:, 0] < nL) & (ij[:, 1] >= 0)
        ij = ij[~interior]
        layer = np.maximum.reduce([-ij[:, 0] - 1, ij[:, 0] - nL, -ij[:, 1] - 1])
        wall_ij = np.stack([np.clip(ij[:, 0], -1, nL), np.maximum(ij[:, 1], -1)], 1)
        tank = (ij, np.where(layer == 0, WALL, DUMMY), wall_ij)

        parts = [(fluid_ij, np.full(len(fluid_ij), FLUID), fluid_ij, False), (*tank, False)]
        if self.gate_speed is not None:
            ng = ny + nd + 2
            gi, gj = np.meshgrid(nx + np.arange(nd + 1), np.arange(ng), indexing="ij")
            gij = np.stack([gi.ravel(), gj.ravel()], 1)
            gkind = np.where(gij[:, 0] == nx, WALL, DUMMY)
            parts.append((gij, gkind, np.stack([np.full(len(gij), nx), gij[:, 1]], 1), True))

        offset = 0
        owners = []
        for ij_, kind_, own_ij, mov in parts:
            lookup = {tuple(s): offset + k for k, s in enumerate(ij_.tolist())}
            owners.append(np.array([lookup[tuple(s)] for s in own_ij.tolist()], np.int64))
            sites.append(ij_)
            kinds.append(kind_)
            moving.append(np.full(len(ij_), mov))
            offset += len(ij_)
        return (np.concatenate(self._positions(sites)), np.concatenate(kinds).astype(np.int32),
                np.concatenate(owners), np.concatenate(moving))

    def _positions(self, sites):
        """The ``(m, 2)`` positions [m] of the lattice sites of each part (fluid, tank, gate) of ``lattice``."""
        dr = self.dr
        out = [(ij + 0.5) * np.asarray(d) for ij, d in zip(sites, (self.fluid_spacing, self.tank_spacing))]
        if len(sites) > 2:  # the gate: spacing dr from the column's face
            out.append(np.asarray([self.column[0] - self.n_cols[0] * dr, 0.0]) + (sites[2] + 0.5) * dr)
        return out

    def counts(self) -> dict:
        """Particle counts by kind, and the paper's total for this preset and spacing (if any)."""
        _, kind, _, _ = self.lattice()
        c = {"fluid": int(np.sum(kind == FLUID)), "wall": int(np.sum(kind == WALL)),
             "dummy": int(np.sum(kind == DUMMY))}
        c["total"] = c["fluid"] + c["wall"] + c["dummy"]
        paper = PAPER_COUNTS.get(self.name, {})
        c["paper_total"] = next((v for k, v in paper.items() if abs(k - self.dr) < 1e-9), None)
        return c

    def grid(self, t_end: float | None = None, h_ratio_max: float | None = None) -> Grid:
        """A neighbour grid covering everything the scene can reach by ``t_end`` (the gate's travel
        included), with cells as wide as the kernel support at ``h_ratio_max`` (default: ``h_ratio``)."""
        t_end = self.t_end if t_end is None else t_end
        hr = max(self.h_ratio, h_ratio_max or 0.0)
        radius = Kernel(self.kernel).support * hr * self.dr
        margin = (self.n_dummy + 2) * self.dr
        # open tank: a jet thrown up a wall at the Ritter speed 2 sqrt(g H) rises up to 2 H
        top = max(self.tank[1], self.column[1]) + 3.0 * self.column[1]
        if self.gate_speed is not None:
            top += (self.n_cols[1] + self.n_dummy + 2) * self.dr + self.gate_speed * t_end
        return make_grid((-margin, -margin), (self.length + margin, top), radius, self.dr)

    def particles(self, h_ratio=None, capacity: int | None = None, dtype=None, kernel_weight=0.0,
                  gate_speed=None) -> Particles:
        """The initial particles, padded to ``capacity`` rows (default: the live count).

        Masses follow eq. (9), ``m = rho0 / sum_j W_ij``, with the sum over a complete neighbourhood of each
        particle's own lattice (fluid, tank or gate; see ``lattice_mass``); ``h_ratio`` and a blended kernel's
        ``kernel_weight`` may be traced values, and so may ``gate_speed`` [m/s] (default: the scene's), the gate's
        velocity.
        """
        pos, kind, owner, moving = self.lattice()
        m = len(pos)
        n = m if capacity is None else capacity
        if n < m:
            raise ValueError(f"capacity: {n} is smaller than the scene's {m} particles")
        pad = n - m
        dtype = dtype or jnp.result_type(float)
        hr = self.h_ratio if h_ratio is None else h_ratio
        kernel = Kernel(self.kernel, kernel_weight)
        fluid, gate, tank = (lattice_mass(kernel, hr, self.dr, spacing=d)
                             for d in (self.fluid_spacing, None, self.tank_spacing))
        mass = jnp.where(kind == FLUID, fluid, jnp.where(moving, gate, tank))
        lift = self.gate_speed if gate_speed is None else gate_speed
        up = jnp.asarray(np.concatenate([moving, np.zeros(pad, bool)]))
        vel = jnp.zeros((n, 2), dtype).at[:, 1].set(jnp.where(up, lift if lift is not None else 0.0, 0.0))
        P = Particles(
            pos=jnp.asarray(np.concatenate([pos, np.zeros((pad, 2))]), dtype),
            vel=vel,
            rho=jnp.full((n,), 1000.0, dtype),
            p=jnp.zeros((n,), dtype),
            mass=jnp.concatenate([mass, jnp.zeros((pad,), mass.dtype)]).astype(dtype),
            kind=jnp.asarray(np.concatenate([kind, np.full(pad, PAD)]), jnp.int32),
            wall_of=jnp.asarray(np.concatenate([owner, np.full(pad, n)]), jnp.int32),
            moving=jnp.asarray(np.concatenate([moving, np.zeros(pad, bool)])),
        )
        return P


def lattice_mass(kernel: Kernel, h_ratio, dr: float, rho0: float = 1000.0, spacing=None):
    """Eq. (9), ``m = rho0 / sum_j W(|r_i - r_j|, h)`` [kg/m], the sum over a complete lattice.

    Args:
        kernel: the kernel;  h_ratio: ``h / dr`` (may be traced: the mass follows it differentiably).
        dr: the particle spacing that sets ``h`` [m];  rho0: rest density [kg/m^3].
        spacing: ``(dx, dy)`` of the lattice [m] (default: square, ``dr``).

    One mass for every particle of the lattice, ``rho0 dx dy (1 + O(h))``, so interior particles start exactly at
    ``rho0``. The paper's per-particle sum makes particles with a truncated support (surface, walls)
    heavier and the rows beneath them over-dense at t = 0, which the PPE answers with a spurious pressure
    pulse (docs/decisions.md).
    """
    h = h_ratio * dr
    reach = math.ceil(kernel.support * 2.0 + 1)  # covers h_ratio up to 2
    k = np.arange(-reach, reach + 1)
    ox, oy = np.meshgrid(k, k)
    dx, dy = (dr, dr) if spacing is None else spacing
    r = jnp.asarray(np.hypot(ox, oy).ravel() * dr if dx == dy == dr else np.hypot(ox * dx, oy * dy).ravel())
    return rho0 / jnp.sum(kernel.w(r, h))


def _cells(side: float, dr: float) -> int:
    """``side / dr`` rounded half up: the number of lattice cells along a side of ``side`` [m]."""
    return max(1, math.floor(side / dr + 0.5 + 1e-9))


def _spacing(side: float, cells: int, dr: float) -> float:
    """``side / cells`` [m], or exactly ``dr`` where ``dr`` divides ``side`` (to round-off)."""
    return dr if abs(side / dr - cells) < 1e-9 * cells else side / cells


def dam_break(column=(0.146, 0.292), tank=(0.584, 0.3), dr=0.008, **kw) -> Scene:
    """A generic rectangular dam break (defaults: the geometry of case 1)."""
    kw.setdefault("gauge_x", 0.3)
    return Scene("dam-break", tuple(column), tuple(tank), dr, **kw)


def koshizuka_oka(dr=0.008, **kw) -> Scene:
    """Case 1: Koshizuka & Oka (1996), 0.146 x 0.292 m column in a 0.584 x 0.3 m tank, instant release;
    height gauge at x = 0.3 m."""
    kw.setdefault("gauge_x", 0.3)
    kw.setdefault("t_end", 0.42)
    return Scene("koshizuka-oka", (0.146, 0.292), (0.584, 0.3), dr, **kw)


def cruchaga(dr=0.008, **kw) -> Scene:
    """Case 2: Cruchaga, Celentano & Tezduyar (2007), 0.114 x 0.114 m column in a 0.42 x 0.44 m tank,
    gate lifted at 0.86 m/s; height gauge at x = 0.27 m."""
    kw.setdefault("gauge_x", 0.27)
    kw.setdefault("gate_speed", 0.86)
    kw.setdefault("t_end", 0.35)
    return Scene("cruchaga", (0.114, 0.114), (0.42, 0.44), dr, **kw)


def hydrostatic(width=0.2, depth=0.4, dr=0.01, **kw) -> Scene:
    """A tank of water at rest, filled wall to wall (``width`` x ``depth`` [m], walls ``1.25 depth`` high).

    It runs the defaults, like every scene. The paper's method (``simulate(..., **models.PAPER_METHOD)``) cannot
    hold it: eq. (7) with p = 0 on the surface particles leaves them about half the pressure force that balances
    gravity, and the paper's source reads the truncated ``rho*`` below the surface as an expansion growing like
    1/dt^2 (docs/decisions.md).
    """
    kw.setdefault("t_end", 1.0)
    kw.setdefault("released", False)
    return Scene("hydrostatic", (width, depth), (width, 1.25 * depth), dr, **kw)


#: Buchner's column height H [m] (``buchner``)
BUCHNER_H = 0.6


def buchner(dr=0.015, **kw) -> Scene:
    """The wall-pressure benchmark of Buchner (2002), as computed by Colagrossi & Landrini (2003) and
    Adami et al. (2012): a 2H x H column (H = 0.6 m) against the left wall of a 5.366H = 3.22 m long tank
    with walls 3H high, released at once; probe P1 on the right wall's face at y = 0.2H. Default end time
    1.85 s (T = t sqrt(g/H) = 7.5, past the data's last point)."""
    H = BUCHNER_H
    kw.setdefault("t_end", 1.85)
    scene = Scene("buchner", (2 * H, H), (5.366 * H, 3 * H), dr, **kw)
    return scene if "probes" in kw else scene.replace(probes=((scene.length, 0.2 * H),))  # on the lattice's face


SCENES = {"dam-break": dam_break, "koshizuka-oka": koshizuka_oka, "cruchaga": cruchaga,
          "hydrostatic": hydrostatic, "buchner": buchner}


def get_scene(name: str, **kw) -> Scene:
    """A scene by name; ``ValueError`` naming the allowed scenes for an unknown one."""
    if name not in SCENES:
        raise ValueError(f"scene: unknown scene {name!r}; allowed: {', '.join(SCENES)}")
    return SCENES[name](**{k: v for k, v in kw.items() if v is not None})
