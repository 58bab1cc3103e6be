"""Wall pressure: the probe's interpolation, and the Buchner (2002) impact at three spacings.

    python experiments/impact.py [--spacings 40 80 160] [--models default wall-rows paper] [--cached-only]

1. The probe's interpolation (``jaxsph.probes``): the Shepard sum over fluid and wall particles (the
   package's) against the same sum over fluid only, in a tank at rest (``hydrostatic``, 1 s, probes on the
   right wall's face and mid-tank, against ``rho g (H - y)``) and at Buchner's P1 (H/dr = 40).
2. ``buchner`` at H/dr = 40, 80, 160 with each model: RMSE of P = p/(rho g H) over the data, the first
   impact's peak and time, the noise (``diagnostics.pressure_errors``), particles, steps, run time.

Writes ``results/impact.json``, ``results/impact.md`` and ``results/impact.png``.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxsph.diagnostics import DATASETS, load_csv, pressure_errors, running_mean  # noqa: E402
from jaxsph.particles import FLUID  # noqa: E402
from jaxsph.probes import probe_pressure  # noqa: E402
from jaxsph.scenes import BUCHNER_H, buchner, hydrostatic  # noqa: E402
from jaxsph.models import PAPER_METHOD, PAPER_SOURCE_AND_SURFACE  # noqa: E402
from jaxsph.simulate import SimulationError, simulate  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "results")
#: the package's defaults, the same with the paper's wall rows (``--wall-pressure source``), the paper's method, and
#: its source and surface without tension
MODELS = {"default": {}, "wall-rows": {"wall": "source"}, "paper": PAPER_METHOD,
          "paper-no-tension": PAPER_SOURCE_AND_SURFACE}
SIMULATE = importlib.import_module("jaxsph.simulate")  # the module (``jaxsph.simulate`` is also the function)
DATA = DATASETS["buchner2002_p1"]


def run(scene, interpolation="walls", **kw):
    """``simulate`` with the probes read by the package's sum or (``"fluid"``) the fluid-only one."""
    if interpolation == "fluid":
        SIMULATE.probe_pressure = functools.partial(probe_pressure, kinds=(FLUID,))
    try:
        return simulate(scene, progress=False, snapshot_times=[], **kw)
    finally:
        SIMULATE.probe_pressure = probe_pressure


def at_rest() -> dict:
    """Probe readings at the end of 1 s in the hydrostatic tank against ``rho g (H - y)``."""
    scene = hydrostatic()
    L, H = scene.length, scene.column[1]
    points = [(L, y) for y in (0.05, 0.1, 0.2, 0.3, 0.35)] + [(0.5 * L, y) for y in (0.05, 0.1, 0.2, 0.3)]
    rows = []
    for interp in ("walls", "fluid"):
        r = run(scene, interp, probes=points)
        for q in r.probes:
            exact = 1000.0 * 9.81 * (H - q["y"])
            shifted = 1000.0 * 9.81 * (H - 0.5 * scene.dr - q["y"])  # p = 0 on the surface particles' centres
            rows.append({"interpolation": interp, "x": q["x"], "y": q["y"], "p": q["p"][-1], "exact": exact,
                         "error_pct": 100 * (q["p"][-1] - exact) / exact,
                         "error_shifted_pct": 100 * (q["p"][-1] - shifted) / shifted})
    return {"scene": "hydrostatic 0.2 x 0.4 m, dr = 0.01, 1 s (its model)", "rows": rows}


def _cache_path(h_over_dr: int, model: str, interpolation: str) -> str:
    return os.path.join(OUT, "cache", "impact", f"{h_over_dr}_{model}_{interpolation}.json")


def impact(h_over_dr: int, model: str, interpolation: str = "walls") -> dict:
    """One Buchner run's record. The probe's full series is cached in ``results/cache/impact/`` (keyed by
    the spacing, model and probe sum; delete it after changing the engine), the errors are computed from it."""
    key = _cache_path(h_over_dr, model, interpolation)
    scene = buchner(BUCHNER_H / h_over_dr)
    if os.path.exists(key):
        with open(key) as f:
            record = json.load(f)
    else:
        t0 = time.perf_counter()
        failed = None
        try:
            r = run(scene, interpolation, **MODELS[model])
        except SimulationError as exc:
            r, failed = exc.result, str(exc)
        q = r.probes[0]
        record = {"model": model, "interpolation": interpolation, "h_over_dr": h_over_dr, "dr": scene.dr,
                  "failed": failed, "t_reached": float(r.t[-1]), "particles": scene.counts()["total"],
                  "steps": r.n_steps, "runtime_s": r.runtime_s, "wall_s": time.perf_counter() - t0,
                  "wall_stops": r.wall_stops, "removed": int(np.sum(r.steps["removed"])), "probe": [q["x"], q["y"]],
                  "t": q["t"], "p": q["p"]}
        os.makedirs(os.path.dirname(key), exist_ok=True)
        with open(key, "w") as f:
            json.dump(record, f)
    t, p = np.asarray(record.pop("t")), np.asarray(record.pop("p"))
    e = pressure_errors(DATA, t, p, scene.column)
    record.update({k: e[k] for k in ("rmse", "peak_P", "peak_T", "data_peak_P", "data_peak_T", "noise",
                                       "rmse_mean", "peak_mean_P", "peak_mean_T")})
    return {**record, **_decimated(t * np.sqrt(9.81 / BUCHNER_H), p / (1000.0 * 9.81 * BUCHNER_H))}


def _decimated(T, P, n_max=1000) -> dict:
    """The series ``T``, ``P`` at most ``n_max`` points long (every k-th step), rounded, for the JSON file."""
    k = max(1, -(-len(T) // n_max))
    return {"T": np.round(T[::k], 4).tolist(), "P": np.round(P[::k], 4).tolist(), "every": k}


def _table(runs) -> list[str]:
    lines = ["| model | probe sum | H/dr | particles | steps | run time [s] | RMSE | first peak P (T) | noise | "
             "running mean: RMSE | its first peak P (T) | wall stops |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['model']} | {r['interpolation']} | {r['h_over_dr']} | {r['particles']:,} | {r['steps']} | "
                     f"{r['runtime_s']:.0f} | {r['rmse']:.3f} | {r['peak_P']:.2f} ({r['peak_T']:.2f}) | {r['noise']:.3f} | "
                     f"{r['rmse_mean']:.3f} | {r['peak_mean_P']:.2f} ({r['peak_mean_T']:.2f}) | {r['wall_stops']} |"
                     + (f" blew up at t = {r['t_reached']:.2f} s (T = {r['t_reached'] * (9.81 / BUCHNER_H) ** 0.5:.1f}); "
                        "errors up to there" if r["failed"] else ""))
    d = runs[0]
    lines.append(f"\nData ({DATA.filename}): first peak P = {d['data_peak_P']:.2f} at T = {d['data_peak_T']:.2f}. "
                 "RMSE and noise in P = p/(rho g H) over the data's points; noise: the RMS of the probe minus its "
                 "running mean over T = 0.1 (0.025 s), over the data's time span; the first peak before T = 4.5. "
                 "Run time after compilation, one core of this 2-core machine.")
    return lines


def _figure(runs, path) -> None:
    models = list(dict.fromkeys(r["model"] for r in runs if r["interpolation"] == "walls"))
    fig, axes = plt.subplots(len(models), 1, figsize=(8, 3.0 * len(models)), squeeze=False)
    T, P = load_csv(DATA.filename)
    order = np.argsort(T)
    for ax, m in zip(axes[:, 0], models):
        for r in runs:
            if r["model"] == m and r["interpolation"] == "walls":
                T_, P_ = np.asarray(r["T"]), np.asarray(r["P"])
                line, = ax.plot(T_, P_, "-", lw=0.4, alpha=0.45)
                ax.plot(T_, running_mean(T_, P_), "-", lw=1.6, color=line.get_color(), label=f"H/dr = {r['h_over_dr']} (running mean)")
        ax.plot(T[order], P[order], "k.", ms=4, label="Buchner (2002)")
        ax.set_xlim(1.5, 7.5)
        ax.set_ylim(-0.2, 2.0)
        ax.set_ylabel("P = p / (rho g H)")
        ax.set_title(f"P1, {m} model", fontsize=9)
        ax.legend(fontsize=7, ncol=4)
    axes[-1, 0].set_xlabel("T = t sqrt(g/H)")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spacings", type=int, nargs="+", default=[40, 80, 160], help="H/dr values")
    ap.add_argument("--models", nargs="+", default=["default", "paper"], choices=list(MODELS))
    ap.add_argument("--cached-only", action="store_true",
                    help="report only the runs of --spacings x --models already in the cache (compute none)")
    args = ap.parse_args(argv)
    os.makedirs(OUT, exist_ok=True)
    rest = at_rest()
    runs = [impact(40, "default", "fluid")]
    for n in args.spacings:
        for m in args.models:
            if args.cached_only and not os.path.exists(_cache_path(n, m, "walls")):
                continue
            runs.append(impact(n, m))
            print(f"H/dr = {n}, {m}: RMSE {runs[-1]['rmse']:.3f}, peak {runs[-1]['peak_P']:.2f}, "
                  f"{runs[-1]['runtime_s']:.0f} s", flush=True)
    path = os.path.join(OUT, "impact.json")
    if os.path.exists(path):  # the runs of other spacings and models keep their records
        with open(path) as f:
            done = {(r["model"], r["interpolation"], r["h_over_dr"]) for r in runs}
            runs += [r for r in json.load(f)["runs"] if (r["model"], r["interpolation"], r["h_over_dr"]) not in done]
        runs.sort(key=lambda r: (r["interpolation"] != "fluid", list(MODELS).index(r["model"]), r["h_over_dr"]))
    with open(path, "w") as f:
        json.dump({"at_rest": rest, "runs": runs}, f, indent=1)
    lines = ["# Wall pressure: probe interpolation and the Buchner (2002) impact", "",
             "Written by `python experiments/impact.py`.", "", "## The probe at rest", "",
             f"{rest['scene']}: reading after 1 s against rho g (H - y).", "",
             "| probe sum | x [m] | y [m] | p [Pa] | rho g (H - y) [Pa] | error [%] | against rho g (H - dr/2 - y) [%] |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['interpolation']} | {r['x']:.3f} | {r['y']:.2f} | {r['p']:.1f} | {r['exact']:.1f} | "
              f"{r['error_pct']:+.2f} | {r['error_shifted_pct']:+.2f} |" for r in rest["rows"]]
    lines += ["", "## P1 of the Buchner dam break", ""] + _table(runs) + ["", "![P1](impact.png)"]
    with open(os.path.join(OUT, "impact.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    _figure(runs, os.path.join(OUT, "impact.png"))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
