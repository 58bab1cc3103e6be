"""The wall pressure's time-step dependence and noise, with each wall model (``step.Physics.wall``).

    python experiments/wall_pressure.py [--walls hydrostatic source neumann] [--cfl 0.35 0.25 0.15 0.1]

For each wall model and Courant number:

- ``buchner`` at dr = 0.015 (H/dr = 40) to t = 1.5 s: the mean of the raw P1 series over T = t sqrt(g/H) = 3-5,
  its noise (RMS of the raw series minus its centred running mean over 0.1 in T, for T > 3) and the mean
  ``pressure_roughness`` over the frames in T = 3-5, all in rho g H;
- case 1 at dr = 0.004 to 0.42 s with a probe on the right wall at (0.584, 0.01) m: the same over t = 0.2-0.4 s.

Writes ``results/wall_pressure.json`` (merged with what is there, keyed by wall and cfl), ``results/wall_pressure.md``
and ``docs/figures/roughness.png`` (the roughness per frame at cfl 0.35, both scenes, each wall model run).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxsph import koshizuka_oka, simulate  # noqa: E402
from jaxsph.diagnostics import running_mean  # noqa: E402
from jaxsph.scenes import BUCHNER_H, buchner  # noqa: E402
from jaxsph.stability import energy_gain  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "results", "wall_pressure.json")
FIGURE = os.path.join(HERE, "..", "docs", "figures", "roughness.png")
CASES = {  # scene, end time [s], window of the means (in T for buchner, t for case 1); the first probe is read
    "buchner": (lambda: buchner(dr=0.015), 1.5, "T", (3.0, 5.0)),
    "case1": (lambda: koshizuka_oka(dr=0.004), 0.42, "t", (0.2, 0.4)),
}


def measure(case: str, wall: str, cfl: float) -> dict:
    """One run: the probe's mean, noise and the roughness over the case's window, in rho g H."""
    make, t_end, axis, (lo, hi) = CASES[case]
    scene = make()
    probes = [] if case == "buchner" else [(0.584, 0.01)]
    H = scene.column[1]
    t0 = time.perf_counter()
    r = simulate(scene, t_end=t_end, cfl=cfl, progress=False, snapshot_times=[], probes=probes, wall=wall,
                 check_cfl=False)
    wall_s = time.perf_counter() - t0
    scale = 1000.0 * 9.81 * H
    t = np.asarray(r.probes[0]["t"])
    p = np.asarray(r.probes[0]["p"]) / scale
    T = t * math.sqrt(9.81 / H)
    x = T if axis == "T" else t
    window = (x >= lo) & (x <= hi)
    late = (x > lo) if case == "buchner" else window
    mean = running_mean(T, p)
    xf = r.t * math.sqrt(9.81 / H) if axis == "T" else r.t
    rough = r.pressure_roughness()
    return {"case": case, "wall": wall, "cfl": cfl, "steps": r.n_steps, "wall_s": wall_s,
            "probe_mean": float(p[window].mean()), "noise": float(np.sqrt(np.mean((p - mean)[late] ** 2))),
            "roughness": float(np.nanmean(rough[(xf >= lo) & (xf <= hi)])), "energy_gain": energy_gain(r),
            "wall_stops": r.wall_stops, "t": r.t.tolist(), "roughness_series": [None if not np.isfinite(v) else
                                                                              float(v) for v in rough]}


def table(rows: list[dict]) -> str:
    """The results as a Markdown table."""
    lines = ["| case | wall | cfl | steps | probe mean | noise | roughness | energy gain | wall stops |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["case"], r["wall"], -r["cfl"])):
        lines.append(f"| {r['case']} | {r['wall']} | {r['cfl']:g} | {r['steps']} | {r['probe_mean']:.3f} | "
                     f"{r['noise']:.3f} | {r['roughness']:.3f} | {100 * r['energy_gain']:.4f} % | {r['wall_stops']} |")
    return "\n".join(lines) + "\n"


def figure(rows: list[dict]) -> None:
    """The roughness per frame at cfl 0.35: one panel a case, one line a wall model."""
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.2))
    for ax, case in zip(axes, CASES):
        for r in rows:
            if r["case"] == case and abs(r["cfl"] - 0.35) < 1e-9:
                ax.plot(r["t"], [np.nan if v is None else v for v in r["roughness_series"]], lw=0.9,
                        label=f"walls: {r['wall']}" + (" (default)" if r["wall"] == "hydrostatic" else ""))
        ax.set_title({"buchner": "buchner, dr = 0.015 m", "case1": "case 1, dr = 0.004 m"}[case], fontsize=9)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("pressure roughness [rho0 g H]")
        ax.legend(fontsize=7)
    fig.suptitle("RMS of p_i minus the Shepard mean of its neighbours, raw p, cfl 0.35", fontsize=9)
    fig.tight_layout()
    fig.savefig(FIGURE, dpi=100)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--walls", nargs="+", default=["hydrostatic", "source", "neumann"])
    ap.add_argument("--cfl", nargs="+", type=float, default=[0.35, 0.25, 0.15, 0.1])
    ap.add_argument("--cases", nargs="+", default=list(CASES))
    args = ap.parse_args()
    for wall in args.walls:
        for case in args.cases:
            for cfl in args.cfl:
                row = measure(case, wall, cfl)
                print(json.dumps({k: v for k, v in row.items() if k not in ("t", "roughness_series")}), flush=True)
                old = json.load(open(OUT)) if os.path.exists(OUT) else []
                old = [r for r in old if (r["case"], r["wall"], r["cfl"]) != (case, wall, cfl)] + [row]
                with open(OUT, "w") as f:
                    json.dump(old, f)
    rows = json.load(open(OUT))
    with open(OUT.replace(".json", ".md"), "w") as f:
        f.write(table(rows))
    figure(rows)


if __name__ == "__main__":
    main()
