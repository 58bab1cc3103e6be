"""The default model at rest and in motion, beside the paper's source and surface without tension.

    python experiments/model.py [--models default paper-no-tension] [--skip-fine]

1. **Still water through the dam-break path** (``dam_break`` filled wall to wall, 2 s): the 0.2 x 0.4 m column in
   a 0.2 x 0.45 m tank at dr = 0.01 and 0.005, and a 0.8 x 0.2 m column in a 0.8 x 0.25 m tank at dr = 0.01:
   largest fluid displacement [dr], fastest fluid particle [sqrt(g H)], pressure RMS against ``rho g (H - y)``
   over ``rho g H``.
2. **Dam breaks**, case 1 and case 2 at dr = 0.008, 0.006, 0.004, 0.003: energy gain (``stability.energy_gain``,
   % of the initial potential energy), wall-guard stops, fluid removed, unconverged CG solves, front MRE against
   every front file, the largest mean density error, run time (one core: the caller pins each run, ``taskset -c 0``;
   XLA's single-thread flag is not set, it makes a one-core step 1.6x slower, docs/performance.md).
3. **Self-convergence** of the case-1 front: each spacing against dr = 0.002 (both to t = 0.42 s), MRE over the
   frames after t = 0 until the reference front is within 2 dr of the right wall (``reproduce.self_error``), and
   the fitted order over the spacings.

The run records are cached in ``results/cache/model/`` (keyed by the engine hash). Writes
``results/model.json`` and ``results/model.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxsph.particles import FLUID  # noqa: E402
from jaxsph.reproduce import code_version, self_error  # noqa: E402
from jaxsph.scenes import dam_break, get_scene  # noqa: E402
from jaxsph.simulate import SimulationError, simulate  # noqa: E402
from jaxsph.models import PAPER_SOURCE_AND_SURFACE  # noqa: E402
from jaxsph.stability import energy_gain  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "results")
MODELS = {"default": {}, "wall-rows": {"wall": "source"}, "paper-no-tension": PAPER_SOURCE_AND_SURFACE}
STILL = {"0.2 x 0.4 m, dr = 0.01": ((0.2, 0.4), (0.2, 0.45), 0.01),
         "0.2 x 0.4 m, dr = 0.005": ((0.2, 0.4), (0.2, 0.45), 0.005),
         "0.8 x 0.2 m, dr = 0.01": ((0.8, 0.2), (0.8, 0.25), 0.01)}
SPACINGS = (0.008, 0.006, 0.004, 0.003)
REFERENCE = 0.002


def _cached(key: str, compute):
    path = os.path.join(OUT, "cache", "model", f"{key}_{code_version()}.json")
    if os.path.exists(path):
        with open(path) as f:
            return json.load(f)
    rec = compute()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(rec, f)
    return rec


def _run(scene, **kw):
    t0 = time.perf_counter()
    try:
        r, failed = simulate(scene, progress=False, snapshot_times=[], **kw), None
    except SimulationError as exc:
        r, failed = exc.result, str(exc)
    return r, failed, time.perf_counter() - t0


def still(name: str, model: str) -> dict:
    """One still-water record."""
    column, tank, dr = STILL[name]
    scene = dam_break(column=column, tank=tank, dr=dr, t_end=2.0)
    r, failed, wall = _run(scene, **MODELS[model])
    P, P0 = r.state.particles, scene.particles()
    f = np.asarray(P.kind) == FLUID
    pos0 = np.asarray(P0.pos)
    H = scene.column[1]
    disp = np.linalg.norm(np.asarray(P.pos) - pos0, axis=1)[f].max() / dr
    speed = np.linalg.norm(np.asarray(P.vel), axis=1)[f].max() / math.sqrt(9.81 * H)
    exact = 1000.0 * 9.81 * (H - pos0[f, 1])
    rms = float(np.sqrt(np.mean((np.asarray(P.p)[f] - exact) ** 2)) / (1000.0 * 9.81 * H))
    return {"case": name, "model": model, "engine": code_version(), "failed": failed, "t": float(r.t[-1]), "displacement_dr": float(disp),
            "speed_sqrt_gH": float(speed), "pressure_rms": rms, "run_s": r.runtime_s, "steps": r.n_steps}


def dam(case: str, dr: float, model: str) -> dict:
    """One dam-break record, with its front series."""
    scene = get_scene(case, dr=dr)
    r, failed, wall = _run(scene, **MODELS[model])
    errors = {e["file"]: e["mre"] for e in r.errors() if e.get("quantity") == "front" and "mre" in e}
    return {"case": case, "dr": dr, "model": model, "engine": code_version(), "failed": failed, "t_end": float(r.t[-1]),
            "energy_gain_pct": 100 * (energy_gain(r) or 0.0), "wall_stops": r.wall_stops,
            "removed": int(np.sum(r.steps["removed"])), "unconverged": int(np.sum(~np.asarray(r.steps["cg_converged"]))),
            "cg_mean": float(np.mean(r.steps["cg_iterations"])),
            "density_error_mean_max_pct": 100 * float(np.max(r.steps["density_error_mean"])),
            "front_mre": errors, "run_s": r.runtime_s, "compile_s": r.compile_s, "steps": r.n_steps,
            "particles": r.scene.counts()["total"],
            "t": [float(v) for v in r.t], "front": [float(v) for v in r.front]}


def self_convergence(records: dict, reference: dict) -> dict:
    """MRE [%] of each spacing's front against the reference's over the common frames, and the fitted order."""
    length = get_scene("koshizuka-oka").length
    out = {dr: self_error(rec, reference, "front", length) for dr, rec in sorted(records.items())}
    drs = np.array(sorted(out))
    errs = np.array([out[d] for d in drs])
    order = float(np.polyfit(np.log(drs), np.log(errs), 1)[0]) if len(drs) > 1 and np.all(errs > 0) else None
    return {"mre_pct": {f"{d:g}": e for d, e in out.items()}, "fitted_order": order, "reference_dr": reference["dr"]}


def _table(rows, cols) -> list[str]:
    lines = ["| " + " | ".join(c for c, _ in cols) + " |", "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r) for _, fmt in cols) + " |")
    return lines


def _engines(result: dict) -> dict:
    """The engine hash of each model's records."""
    return {r["model"]: r.get("engine", "?") for r in result["still"] + result["dams"]}


def write(result: dict) -> None:
    with open(os.path.join(OUT, "model.json"), "w") as f:
        json.dump({k: v for k, v in result.items() if k != "dams_series"}, f, indent=1)
    lines = ["# The default model at rest and in motion", "",
             "Generated by `python experiments/model.py`, one core; engine hashes: "
             + ", ".join(f"{m} `{h}`" for m, h in _engines(result).items()) + ". "
             "`default`: the package's defaults (the continuity source with the extrapolated free surface and the "
             "hydrostatic walls); `wall-rows`: the same with the paper's wall rows (`wall=\"source\"`, eq. (17)'s flag, "
             "the per-step density terms); `paper-no-tension`: `models.PAPER_SOURCE_AND_SURFACE` (the paper's source "
             "and surface, negative pressures set to 0).",
             "", "## Still water through the dam-break path (2 s)", "",
             "Bounds: displacement 0.5 dr, speed 1e-3 sqrt(gH), pressure 1 % RMS of rho g H.", ""]
    lines += _table(result["still"], [("case", lambda r: r["case"]), ("model", lambda r: r["model"]),
                                      ("displacement [dr]", lambda r: f"{r['displacement_dr']:.3f}"),
                                      ("speed [sqrt(gH)]", lambda r: f"{r['speed_sqrt_gH']:.1e}"),
                                      ("pressure RMS %", lambda r: f"{100 * r['pressure_rms']:.2f}"),
                                      ("run s", lambda r: f"{r['run_s']:.0f}")])
    lines += ["", "## Dam breaks", "",
              "Energy gain: % of the initial potential energy (bound 0.1 %). Front MRE over the data points after t = 0. "
              "The lattice fills the column exactly (`scenes.Scene.n_cols`); the `paper-no-tension` rows are the "
              "former defaults on the same lattice (their 10.57 % at 0.008 and 11.54 % at 0.003 were measured on a "
              "lattice of floor(W / dr) columns, 1.4 % narrower at 0.003).",
              ""]
    main = {"koshizuka-oka": "koshizuka_oka_1996_front_pysph.csv", "cruchaga": "cruchaga_2007_front_ethersph.csv"}
    lines += _table(result["dams"], [
        ("case", lambda r: r["case"]), ("dr", lambda r: f"{r['dr']:g}"), ("model", lambda r: r["model"]),
        ("E gain %", lambda r: f"{r['energy_gain_pct']:.4f}"),
        ("wall stops / removed / unconverged", lambda r: f"{r['wall_stops']} / {r['removed']} / {r['unconverged']}"),
        ("front MRE %", lambda r: f"{r['front_mre'].get(main[r['case']], float('nan')):.2f}"),
        ("max mean density error %", lambda r: f"{r['density_error_mean_max_pct']:.2f}"),
        ("CG mean", lambda r: f"{r['cg_mean']:.1f}"), ("run s", lambda r: f"{r['run_s']:.1f}"),
        ("stopped", lambda r: r["failed"] or "")])
    if result.get("self"):
        lines += ["", "## Self-convergence of the case-1 front", ""]
        for model, sc in result["self"].items():
            lines.append(f"- {model}: MRE against dr = {sc['reference_dr']:g} (`reproduce.self_error`): "
                         + ", ".join(f"{d}: {e:.2f} %" for d, e in sc["mre_pct"].items())
                         + (f"; fitted order {sc['fitted_order']:.2f}" if sc["fitted_order"] else ""))
    with open(os.path.join(OUT, "model.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="+", default=list(MODELS), choices=list(MODELS))
    ap.add_argument("--skip-fine", action="store_true", help="no dr = 0.002 reference (no self-convergence)")
    args = ap.parse_args()
    result = {"still": [], "dams": [], "self": {}}
    if os.path.exists(os.path.join(OUT, "model.json")):  # the models not run now keep their records
        with open(os.path.join(OUT, "model.json")) as f:
            old = json.load(f)
        result["still"] = [r for r in old["still"] if r["model"] not in args.models]
        result["dams"] = [r for r in old["dams"] if r["model"] not in args.models]
        result["self"] = {m: v for m, v in old.get("self", {}).items() if m not in args.models}
    for model in args.models:
        for name in STILL:
            result["still"].append(_cached(f"still_{name.replace(' ', '')}_{model}", lambda: still(name, model)))
            print(result["still"][-1]["case"], model, "done", flush=True)
        per = {}
        for case in ("koshizuka-oka", "cruchaga"):
            for dr in SPACINGS:
                rec = _cached(f"{case}_{dr:g}_{model}", lambda: dam(case, dr, model))
                result["dams"].append(rec)
                if case == "koshizuka-oka":
                    per[dr] = rec
                print(case, dr, model, "done", flush=True)
        if not args.skip_fine:
            ref = _cached(f"koshizuka-oka_{REFERENCE:g}_{model}", lambda: dam("koshizuka-oka", REFERENCE, model))
            result["self"][model] = self_convergence(per, ref)
    for rec in result["dams"]:
        rec.pop("t", None), rec.pop("front", None)
    write(result)


if __name__ == "__main__":
    main()
