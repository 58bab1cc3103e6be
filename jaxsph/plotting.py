"""Figures of a run: front and height against the data, particle snapshots coloured by pressure, and the
pressure probes (against a pressure record where the scene has one)."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .diagnostics import datasets_for  # noqa: E402
from .particles import FLUID, PAD  # noqa: E402

__all__ = ["plot_series", "plot_snapshots", "plot_probes", "plot_roughness"]


def plot_series(result, quantity: str, path) -> None:
    """The simulated ``front`` or ``height_left`` against every data file for it, in each file's units
    (one panel per normalisation)."""
    s = result.scene
    series = result.front if quantity == "front" else result.height_left
    sets = [d for d in datasets_for(s.name) if d.quantity == quantity]
    n = max(1, len(sets))
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.4), squeeze=False)
    if not sets:
        ax = axes[0, 0]
        ax.plot(result.t, series, "-", label="jaxsph")
        ax.set_xlabel("t [s]")
        ax.set_ylabel(f"{quantity} [m]")
        ax.legend()
    for ax, d in zip(axes[0], sets):
        _against_data(ax, d, result.t, series, s, "T (file units)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _against_data(ax, d, t, series, scene, xlabel: str, **style) -> None:
    """On ``ax``: a simulated ``series`` (at ``t`` [s], in SI) and data file ``d``, both in the file's units."""
    W, H = scene.column
    scale = d.to_time(1.0, W, H)  # t per unit of the file's time
    ax.plot(np.asarray(t) / scale, d.normalise(np.asarray(series), W, H), "-", label=f"jaxsph dr={scene.dr:g}",
            **style)
    try:
        T, V = d.load()
        ax.plot(T, V, "o" if d.experimental else "x", ms=3 if style else 6,
                label=("data: " if d.experimental else "MPS: ") + d.key)
    except ValueError:  # an unreadable data file: the run's table and summary say why
        pass
    ax.set_xlabel(xlabel)
    ax.set_ylabel(d.unit)
    ax.legend(fontsize=7)
    ax.set_title(d.filename, fontsize=7)


def plot_snapshots(result, path) -> None:
    """Particles at the stored snapshot times (like the paper's Fig. 5), fluid coloured by pressure; of more
    than four snapshots (a run that keeps frames), the four nearest to 0, 1/3, 2/3 and 1 of the run."""
    snaps = result.snapshots
    if not snaps:
        return
    if len(snaps) > 4:
        t = np.array([sn["t"] for sn in snaps])
        snaps = [snaps[k] for k in sorted({int(np.argmin(np.abs(t - t[-1] * q / 3))) for q in range(4)})]
    n = len(snaps)
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    s = result.scene
    fig, axes = plt.subplots(rows, cols, figsize=(5.0 * cols, 2.9 * rows), squeeze=False)
    pmax = max(float(np.max(sn["p"][sn["kind"] == FLUID], initial=1.0)) for sn in snaps)
    for ax, sn in zip(axes.ravel(), snaps):
        k = sn["kind"]
        solid = (k != FLUID) & (k != PAD)
        ax.scatter(sn["pos"][solid, 0], sn["pos"][solid, 1], s=1, c="0.6", lw=0)
        f = k == FLUID
        sc = ax.scatter(sn["pos"][f, 0], sn["pos"][f, 1], s=2, c=sn["p"][f], cmap="viridis", vmin=0,
                        vmax=pmax, lw=0)
        ax.set_aspect("equal")
        ax.set_xlim(-0.03, s.length + 0.03)
        ax.set_ylim(-0.03, max(s.tank[1], s.column[1]) * 1.1)
        ax.set_title(f"t = {sn['t']:.3f} s", fontsize=9)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.colorbar(sc, ax=axes.ravel().tolist(), label="p [Pa]", shrink=0.8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_probes(result, path) -> None:
    """Each probe's pressure against time [Pa, s]; with a pressure record for the scene, a second panel
    of the first probe against it in the record's units."""
    s = result.scene
    sets = [d for d in datasets_for(s.name) if d.quantity == "pressure"]
    fig, axes = plt.subplots(1, 1 + len(sets), figsize=(5.0 * (1 + len(sets)), 3.4), squeeze=False)
    ax = axes[0, 0]
    for q in result.probes:
        ax.plot(q["t"], q["p"], "-", lw=0.8, label=f"({q['x']:g}, {q['y']:g}) m")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("p [Pa]")
    ax.legend(fontsize=7)
    for ax, d in zip(axes[0, 1:], sets):
        _against_data(ax, d, result.probes[0]["t"], result.probes[0]["p"], s, "T = t sqrt(g/H)", lw=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_roughness(result, path) -> None:
    """The pressure roughness (``Result.pressure_roughness``: RMS of ``p_i`` minus the Shepard average of its
    neighbours, over the fluid off the free surface, per frame) against time, in ``rho0 g H``."""
    fig, ax = plt.subplots(figsize=(5.0, 3.2))
    ax.plot(result.t, result.pressure_roughness(), "-", lw=0.9)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("pressure roughness [rho0 g H]")
    ax.set_title("RMS of p_i - Shepard mean of neighbours (raw p)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
