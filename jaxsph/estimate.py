"""What a run will cost, known before anything is built or compiled: particles, steps, memory, time.

The particle count is counted from the scene's geometry (no lattice is built), the steps from the
time-step rule, and the memory and the run time from per-particle costs measured on the benchmark
machine (2 x86_64 cores, float64), an upper envelope of the measured peaks
(``docs/performance.md``):

    memory  = MEMORY_BASE + MEMORY_PER_PARTICLE * n      [bytes, peak resident set of ``jaxsph run``]
    runtime = SECONDS_PER_PARTICLE_STEP * n * steps      [s, excluding the compilation]
"""

from __future__ import annotations

import dataclasses
import math
import os

__all__ = ["RunEstimate", "estimate", "particle_count", "available_memory", "grid_bytes", "check_memory",
           "MEMORY_BASE", "MEMORY_PER_PARTICLE", "SECONDS_PER_PARTICLE_STEP"]

#: peak resident memory of ``jaxsph run`` without particles (the Python, JAX and XLA runtime, compilation) [bytes]
MEMORY_BASE = 900e6
#: peak resident memory per particle (particle arrays, neighbour lists and the compiled step's buffers) [bytes]
MEMORY_PER_PARTICLE = 18e3
#: measured cost of one step per particle of the default model (benchmark ``models``; docs/performance.md) [s]
SECONDS_PER_PARTICLE_STEP = 3.3e-6


@dataclasses.dataclass(frozen=True)
class RunEstimate:
    """``particles`` (fluid + wall + dummy), ``steps``, ``dt`` [s], ``memory_bytes`` and ``runtime_s``."""

    particles: int
    steps: int
    dt: float
    memory_bytes: float
    runtime_s: float

    def describe(self) -> str:
        """One line: ``N particles, S steps of dt, about M of memory and T of run time`` (and a warning for
        a run expected to take more than an hour)."""
        line = (f"{self.particles:,} particles, {self.steps:,} steps of {self.dt:.2e} s: about "
                f"{_bytes(self.memory_bytes)} of memory and {_duration(self.runtime_s)} of run time "
                "(after compilation, on 2 CPU cores)")
        if self.runtime_s > 3600:
            line += "; more than an hour: Ctrl-C stops it and keeps what was computed"
        return line


def particle_count(scene) -> int:
    """Fluid, wall and dummy particles of ``scene``'s lattice (``Scene.lattice``), from its geometry."""
    nx, ny = scene.n_cols
    nL, nH = scene.tank_cells
    nd = scene.n_dummy
    tank = (nL + 2 * nd + 2) * (nH + nd + 1) - nL * nH
    gate = (nd + 1) * (ny + nd + 2) if scene.gate_speed is not None else 0
    return nx * ny + tank + gate


def estimate(scene, steps: int, dt: float) -> RunEstimate:
    """The size and cost of ``steps`` steps of ``dt`` [s] of ``scene`` (``simulate.setup`` gives both)."""
    n = particle_count(scene)
    return RunEstimate(n, steps, dt, MEMORY_BASE + MEMORY_PER_PARTICLE * n, SECONDS_PER_PARTICLE_STEP * n * steps)


def available_memory() -> float | None:
    """Memory this machine can still give a process [bytes] (``MemAvailable``), or ``None`` if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return None


def grid_bytes(grid) -> float:
    """Memory of the cell list of ``grid`` (cell counts and slots, int32) [bytes]; ``inf`` beyond int32 indexing."""
    slots = math.prod(grid.shape) * (grid.cell_capacity + 1)
    return math.inf if slots >= 2**31 else 3 * 4.0 * slots


def check_memory(est: RunEstimate, scene, grid, t_end: float) -> None:
    """``ValueError`` when the particles of ``est`` and the cell list of ``grid`` need more memory than the
    machine has available: naming ``t_end`` when a gate's travel makes the grid that large, else ``dr``."""
    free = available_memory()
    cells = grid_bytes(grid)
    if free is None or est.memory_bytes + cells <= free:
        return
    if scene.gate_speed is not None and cells > est.memory_bytes:
        need = _bytes(cells) if math.isfinite(cells) else "more cells than int32 indexes"
        raise ValueError(f"t_end: {t_end:g} s lifts the gate {scene.gate_speed * t_end:g} m, and the neighbour grid "
                         f"that follows it needs {need} ({_bytes(free)} of memory available); use a shorter end time")
    raise ValueError(f"dr: {scene.dr:g} m needs about {_bytes(est.memory_bytes + cells)} of memory "
                     f"({est.particles:,} particles), more than the {_bytes(free)} available; use a larger spacing")


def _bytes(b: float) -> str:
    return f"{b / 2**30:.1f} GiB" if b >= 2**30 else f"{b / 2**20:.0f} MiB"


def _duration(s: float) -> str:
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    if s < 3 * 86400:
        return f"{s / 3600:.1f} h"
    return f"{s / 86400:,.0f} days"
