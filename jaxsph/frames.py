"""Particle frames for ParaView and a movie of them, from the snapshots a run kept on the host.

Frames are VTK unstructured-grid files (``.vtu``, one vertex cell per particle, written by ``meshio``) with a
``.pvd`` collection that gives each file its time; ParaView opens the ``.pvd`` as a time series. Fields per
particle: ``velocity`` (3 components, z = 0), ``pressure`` [Pa], ``density`` [kg/m^3] (the state's density:
the summation density of the step's predicted positions, or the continuity density), ``kind``
(``particles.FLUID`` / ``WALL`` / ``DUMMY``) and ``free_surface`` (eq. 17, ``rho < beta rho0``, evaluated at
the frame's positions).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import numpy as np

from .particles import DUMMY, FLUID, PAD, WALL

__all__ = ["frame_times", "surface_flags", "write_frames", "read_collection", "write_movie"]


def frame_times(t_end: float, n_frames: int, every: int) -> list[float]:
    """The times [s] of the kept frames: every ``every``-th of the ``n_frames`` output intervals of a run to
    ``t_end`` (``simulate.setup``), from 0 to ``t_end``."""
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f"frames: must be a whole number of output intervals >= 1, got {every!r}")
    return [k * t_end / n_frames for k in range(0, n_frames + 1, every)]


def surface_flags(result) -> list[np.ndarray]:
    """``(m,)`` free-surface flags of every snapshot of ``result``: the run's flag (``surface.free_surface`` with its
    ``Physics``: the position divergence or eq. (17), the water line's wall particles wet) at the snapshot's
    positions, for fluid and wall particles."""
    import jax
    import jax.numpy as jnp

    from .kernels import Kernel
    from .neighbours import build_neighbours
    from .operators import density, make_pairs
    from .simulate import physics_for
    from .surface import free_surface

    scene, grid = result.scene, result.grid
    physics = result.physics or physics_for(scene, coarse=None)
    kernel, h = Kernel(scene.kernel), result.params["h_ratio"] * scene.dr
    mass = np.asarray(result.state.particles.mass)

    @jax.jit
    def flags(pos, kind):
        pairs = make_pairs(pos, build_neighbours(pos, kind != PAD, kernel.support * h, grid), kernel, h)
        return free_surface(pairs, pos, density(pairs, mass), kind, physics.rho0, physics.beta, scene.dr,
                            physics.surface, physics.flag)

    return [np.asarray(flags(jnp.asarray(sn["pos"]), jnp.asarray(sn["kind"]))) for sn in result.snapshots]


def write_frames(result, directory: str, name: str = "frames") -> str:
    """Write ``directory/name_NNNN.vtu`` for every snapshot of ``result`` and ``directory/name.pvd``; returns the
    ``.pvd`` path."""
    import meshio

    os.makedirs(directory, exist_ok=True)
    collection = ET.Element("VTKFile", type="Collection", version="0.1")
    files = ET.SubElement(collection, "Collection")
    for k, (sn, free) in enumerate(zip(result.snapshots, surface_flags(result))):
        live = sn["kind"] != PAD
        pos = np.zeros((int(live.sum()), 3))
        pos[:, :2] = sn["pos"][live]
        vel = np.zeros_like(pos)
        vel[:, :2] = sn["vel"][live]
        mesh = meshio.Mesh(pos, [("vertex", np.arange(len(pos))[:, None])], point_data={
            "velocity": vel, "pressure": sn["p"][live], "density": sn["rho"][live],
            "kind": sn["kind"][live].astype(np.int32), "free_surface": free[live].astype(np.int8)})
        fname = f"{name}_{k:04d}.vtu"
        mesh.write(os.path.join(directory, fname))
        ET.SubElement(files, "DataSet", timestep=repr(float(sn["t"])), group="", part="0", file=fname)
    path = os.path.join(directory, f"{name}.pvd")
    ET.ElementTree(collection).write(path, xml_declaration=True)
    return path


def read_collection(path: str) -> list[tuple[float, str]]:
    """``(time, file path)`` of every data set of a ``.pvd`` collection."""
    root = ET.parse(path).getroot()
    base = os.path.dirname(path)
    return [(float(d.get("timestep")), os.path.join(base, d.get("file"))) for d in root.iter("DataSet")]


def write_movie(result, path: str, fps: int = 20) -> str:
    """A movie of the snapshots: particles coloured by pressure, the time and the front drawn. Writes
    ``path`` as MP4 where matplotlib finds ffmpeg, else the same name with ``.gif`` (Pillow); returns the path
    written."""
    from matplotlib import animation

    from .plotting import plt  # the non-interactive backend

    scene, snaps = result.scene, result.snapshots
    if not animation.writers.is_available("ffmpeg"):
        path = os.path.splitext(path)[0] + ".gif"
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    top = max(scene.tank[1], scene.column[1]) * 1.1
    ax.set_xlim(-0.03, scene.length + 0.03)
    ax.set_ylim(-0.03, top)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    first = snaps[0]
    solid = (first["kind"] == WALL) | (first["kind"] == DUMMY)
    ax.scatter(first["pos"][solid, 0], first["pos"][solid, 1], s=1, c="0.6", lw=0)
    pmax = 1000.0 * 9.81 * scene.column[1]
    fluid = ax.scatter([], [], s=3, c=[], cmap="viridis", vmin=0.0, vmax=pmax, lw=0)
    fig.colorbar(fluid, ax=ax, label="p [Pa]", shrink=0.8)
    front = ax.axvline(np.nan, color="C3", lw=1)
    label = ax.text(0.02, 0.93, "", transform=ax.transAxes)

    def draw(k):
        sn = snaps[k]
        f = sn["kind"] == FLUID
        fluid.set_offsets(sn["pos"][f])
        fluid.set_array(sn["p"][f])
        x = float(np.interp(sn["t"], result.t, result.front))
        front.set_xdata([x, x])
        label.set_text(f"t = {sn['t']:.3f} s   front {x:.3f} m")
        return fluid, front, label

    movie = animation.FuncAnimation(fig, draw, frames=len(snaps), blit=False)
    writer = animation.FFMpegWriter(fps=fps) if path.endswith(".mp4") else animation.PillowWriter(fps=fps)
    movie.save(path, writer=writer, dpi=90)
    plt.close(fig)
    return path
