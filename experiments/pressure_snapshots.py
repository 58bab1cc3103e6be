"""Buchner's impact with the particles coloured by their raw pressure, at the impact, the run-up and the plateau,
at two resolutions (the defaults).

    python experiments/pressure_snapshots.py --dr 0.015      # one run; its snapshots cached
    python experiments/pressure_snapshots.py --dr 0.0075
    python experiments/pressure_snapshots.py --plot          # docs/figures/buchner_pressure.png from the cache

Snapshots at T = t sqrt(g/H) = 2.8 (the measured first peak at P1), 3.6 (the run-up) and 4.6 (the plateau), the
right part of the tank (x > 2 m), ``p / (rho g H)`` clipped to [0, 1.5]; P1 is marked.
"""

from __future__ import annotations

import argparse
import math
import os

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxsph import simulate  # noqa: E402
from jaxsph.particles import FLUID, PAD  # noqa: E402
from jaxsph.scenes import BUCHNER_H, buchner  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
CACHE = os.path.join(HERE, "results", "cache", "pressure_snapshots")
FIGURE = os.path.join(HERE, "..", "docs", "figures", "buchner_pressure.png")
T_SNAP = (2.8, 3.6, 4.6)
SCALE = math.sqrt(BUCHNER_H / 9.81)  # t per unit of T


def run(dr: float) -> str:
    """One run of ``buchner`` at ``dr`` to the last snapshot; the snapshots saved to the cache. Returns the file."""
    times = [T * SCALE for T in T_SNAP]
    r = simulate(buchner(dr=dr), t_end=times[-1] + 0.01, progress=False, snapshot_times=times)
    os.makedirs(CACHE, exist_ok=True)
    path = os.path.join(CACHE, f"dr{dr:g}.npz")
    snaps = [min(r.snapshots, key=lambda s: abs(s["t"] - t)) for t in times]
    np.savez_compressed(path, **{f"{k}{i}": s[k] for i, s in enumerate(snaps) for k in ("t", "pos", "p", "kind")},
                        length=r.scene.length)
    return path


def plot() -> None:
    """The figure from the cached runs: one row a resolution, one column a snapshot time."""
    files = sorted((f for f in os.listdir(CACHE) if f.endswith(".npz")), key=lambda f: -float(f[2:-4]))
    fig, axes = plt.subplots(len(files), len(T_SNAP), figsize=(3.6 * len(T_SNAP), 3.9 * len(files)), squeeze=False)
    for row, name in zip(axes, files):
        d = np.load(os.path.join(CACHE, name))
        dr = float(name[2:-4])
        for i, ax in enumerate(row):
            pos, p, kind = d[f"pos{i}"], d[f"p{i}"], d[f"kind{i}"]
            f = (kind == FLUID) & (pos[:, 0] > 2.6)
            solid = (kind != FLUID) & (kind != PAD) & (pos[:, 0] > 2.6) & (pos[:, 1] < 0.9)
            ax.scatter(pos[solid, 0], pos[solid, 1], s=0.5, c="0.6", lw=0)
            sc = ax.scatter(pos[f, 0], pos[f, 1], s=5.0 * (dr / 0.015) ** 2 + 0.6, c=p[f] / (1000 * 9.81 * BUCHNER_H),
                            cmap="viridis", vmin=0, vmax=1.5, lw=0)
            ax.plot([float(d["length"])], [0.2 * BUCHNER_H], "r+", ms=8)
            ax.set_aspect("equal")
            ax.set_xlim(2.6, float(d["length"]) + 0.04)
            ax.set_ylim(-0.05, 0.9)
            ax.set_title(f"H/dr = {BUCHNER_H / dr:.0f}, T = {float(d[f't{i}']) / SCALE:.2f}", fontsize=9)
    fig.colorbar(sc, ax=axes.ravel().tolist(), label="p / (rho g H), raw, clipped to [0, 1.5]", shrink=0.8)
    fig.savefig(FIGURE, dpi=80)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dr", type=float, help="run this spacing [m] and cache its snapshots")
    ap.add_argument("--plot", action="store_true", help="make the figure from the cached runs")
    args = ap.parse_args()
    if args.dr:
        print(run(args.dr))
    if args.plot:
        plot()


if __name__ == "__main__":
    main()
