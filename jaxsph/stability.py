"""Stability suite: stiff and extreme cases, each run to its end and checked for bounded physics
(``jaxsph stability`` / ``python experiments/stability.py``).

Every case records the largest density error of the fluid off the free surface, the mechanical energy
``E = sum m (|u|^2 / 2 + g y)`` of the fluid over time, fluid mass and particle count, CG iterations and
residuals, the time step, and whether the run stopped (with its named error). A case is *stable* when it
reaches its end time with finite values, no fluid through a wall or the floor (spray thrown over the
top of the open tank's walls is counted, not a failure), every CG solve converged and no energy gain
(``max E(t) - E(0)`` at most 0.1 % of the initial potential energy ``sum m g y`` above the tank floor):
the projection and the free-surface condition only remove energy, so a gain is a numerical instability.
A tank at rest must also stay at rest (displacement and velocity bounds of its own). "wall stops"
counts the particle-steps in which the wall guard (``step.Physics.walls``) stopped fluid at a wall face
(shown next to "stable": the guard keeps such a run bounded, but the pressure alone did not). Rows named
"probe: ..." run what the defaults avoid, to show why: time steps that ``simulate`` rejects (with its
range check off), the paper's pressure with tension, and the paper's method and its source and surface
(``models.PAPER_SOURCE_AND_SURFACE``) at rest and at small time steps.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from .models import PAPER_METHOD, PAPER_SOURCE_AND_SURFACE, PPE_SOURCES, SURFACES
from .simulate import CFL_DEFAULT

#: the float64 run the float32 case is compared with: case 1 at the default Courant number
REFERENCE = f"cfl {CFL_DEFAULT['continuity']:g}"

__all__ = ["Case", "CASES", "QUICK_CASES", "energy_gain", "run_case", "run_suite", "main"]


@dataclass(frozen=True)
class Case:
    """One stability case: a scene (``scene`` preset name and its keyword arguments), an end time and
    the options of ``simulate`` (``cfl``, ``dtype`` "float32"/"float64", physics options)."""

    name: str
    scene: str
    scene_kw: dict = field(default_factory=dict)
    t_end: float | None = None
    sim_kw: dict = field(default_factory=dict)
    what: str = ""


def _cases(quick: bool) -> list[Case]:
    dr = 0.02 if quick else 0.008
    t1 = 0.15 if quick else 0.42
    tank = {"width": 0.2, "depth": 0.2 if quick else 0.4, "dr": 0.02 if quick else 0.01}
    t_rest = 0.3 if quick else 2.0
    c = [
        Case("hydrostatic", "hydrostatic", tank, t_rest, what="tank at rest, the defaults"),
        Case("probe: hydrostatic, the paper's method", "hydrostatic", tank, t_rest, PAPER_METHOD,
             what="the paper's method at rest"),
        Case("probe: hydrostatic, paper's source and surface", "hydrostatic", tank, t_rest,
             PAPER_SOURCE_AND_SURFACE,
             what="the paper's source and surface without tension at rest"),
        Case("probe: hydrostatic, paper's source", "hydrostatic", tank, t_rest, PPE_SOURCES["paper"],
             what="extrapolated free surface with the summation-density source"),
        Case("probe: hydrostatic, paper's surface", "hydrostatic", tank, t_rest, SURFACES["paper"],
             what="continuity source with eq. (7) on the free surface"),
    ]
    for cfl in ((0.05, 0.5) if quick else (0.05, 0.1, 0.2, 0.3, 0.35, 0.5)):
        c.append(Case(f"cfl {cfl:g}", "koshizuka-oka", {"dr": dr}, t1, {"cfl": cfl}, what="time-step sweep, case 1"))
    if not quick:  # why the enforced range is what it is: the rejected time steps, run with the check off
        paper = ", paper's source and surface"
        for cfl, kw, label in ((0.5, {}, ""), (0.05, {"wall": "source"}, ", wall rows"),
                               (0.05, PAPER_SOURCE_AND_SURFACE, paper), (0.1, PAPER_SOURCE_AND_SURFACE, paper)):
            c.append(Case(f"probe: cfl {cfl:g}{label}", "koshizuka-oka", {"dr": dr}, t1,
                          {"cfl": cfl, "check_cfl": False, **kw},
                          what="outside the enforced CFL range, range check off (not a user setting)"))
    c.append(Case("cfl 1.0", "koshizuka-oka", {"dr": dr}, t1, {"cfl": 1.0}, what="above the enforced limit"))
    for nu in ((1e-6, 1e-1) if quick else (1e-6, 1e-4, 1e-2, 1e-1)):
        c.append(Case(f"nu {nu:g}", "koshizuka-oka", {"dr": dr, "nu": nu}, t1,
                      what="viscosity; dt limited by 0.125 h^2/nu"))
    c += [
        Case("tall column (aspect 4)", "dam-break", {"column": (0.1, 0.4), "tank": (0.6, 0.45), "dr": dr}, t1),
        Case("wide shallow (aspect 0.25)", "dam-break", {"column": (0.4, 0.1), "tank": (1.0, 0.15), "dr": dr}, t1),
        Case("probe: wide shallow, the paper's tension", "dam-break",
             {"column": (0.4, 0.1), "tank": (1.0, 0.15), "dr": dr}, t1, {"tension": True},
             what="negative pressures kept (step.Physics.tension)"),
        Case("fast gate 5 m/s", "cruchaga", {"dr": dr, "gate_speed": 5.0}, 0.15 if quick else 0.35),
        Case("slow gate 0.1 m/s", "cruchaga", {"dr": dr, "gate_speed": 0.1}, 0.15 if quick else 0.35),
        Case("coarse (5 across)", "cruchaga", {"dr": 0.114 / 5}, 0.15 if quick else 0.35),
        Case("float32", "koshizuka-oka", {"dr": dr}, t1, {"dtype": "float32"}, what=f"vs the float64 '{REFERENCE}' run"),
    ]
    if quick:
        c.append(Case(REFERENCE, "koshizuka-oka", {"dr": dr}, t1, {"cfl": CFL_DEFAULT["continuity"]},
                      what="float64 reference"))
    else:
        c += [
            Case("fine dr 0.002", "cruchaga", {"dr": 0.002}, 0.35),
            Case("probe: fine dr 0.002, paper's source and surface", "cruchaga", {"dr": 0.002}, 0.35,
                 PAPER_SOURCE_AND_SURFACE,
                 what="fine spacing, the paper's source and surface without tension"),
            Case("probe: fine dr 0.002, the paper's tension", "cruchaga", {"dr": 0.002}, 0.35, {"tension": True},
                 what="fine spacing, negative pressures kept (step.Physics.tension)"),
            Case("violent phase to 1.5 s", "koshizuka-oka", {"dr": dr}, 1.5,
                 what="impact on the right wall, overturning wave"),
        ]
    return c


CASES = _cases(False)
QUICK_CASES = _cases(True)


def run_case(case: Case, progress: bool = False) -> dict:
    """Run one case; returns its record (``status`` "stable", "unstable: ..." or "error: ...")."""
    import jax.numpy as jnp

    from .scenes import get_scene
    from .simulate import SimulationError, simulate

    rec = {"case": case.name, "what": case.what, "scene": case.scene, **case.scene_kw, **case.sim_kw}
    kw = dict(case.sim_kw)
    if kw.get("dtype") == "float32":
        kw["dtype"] = jnp.float32
    elif "dtype" in kw:
        kw["dtype"] = jnp.float64
    t0 = time.perf_counter()
    try:
        scene = get_scene(case.scene, **case.scene_kw)
        r = simulate(scene, t_end=case.t_end, progress=progress, snapshot_times=[], **kw)
        failed = None
    except ValueError as exc:  # rejected before any compilation
        rec.update(status=f"error: {exc}", wall_s=time.perf_counter() - t0)
        return rec
    except SimulationError as exc:
        r, failed = exc.result, str(exc)
    rec.update(_record(r))
    rec["wall_s"] = time.perf_counter() - t0
    problems = []
    if failed:
        problems.append(failed)
    if rec["fluid_lost"]:
        problems.append(f"{rec['fluid_lost']} fluid particles through a wall")
    if rec["cg_unconverged_steps"]:
        problems.append(f"CG unconverged in {rec['cg_unconverged_steps']} steps")
    if rec["energy_gain"] is not None and rec["energy_gain"] > 1e-3:
        problems.append(f"energy gain {rec['energy_gain'] * 100:.2f} % of the initial potential energy")
    if case.scene == "hydrostatic":
        rest = _at_rest(r)
        rec.update(rest)
        if rest["max_displacement_dr"] >= 0.5:
            problems.append(f"moved {rest['max_displacement_dr']:.2f} dr (bound 0.5)")
        if rest["max_speed_over_sqrt_gH"] >= 1e-3:
            problems.append(f"max speed {rest['max_speed_over_sqrt_gH']:.1e} sqrt(gH) (bound 1e-3)")
        if rest["pressure_rms"] >= 0.01:
            problems.append(f"pressure {rest['pressure_rms'] * 100:.2f} % RMS off rho g (H - y) (bound 1 %)")
    rec["status"] = "stable" if not problems else ("error: " if failed else "unstable: ") + "; ".join(problems)
    if rec["status"] == "stable" and rec["wall_stops"]:
        rec["status"] += f" ({rec['wall_stops']} wall stops)"
    rec["_result"] = r
    return rec


def _at_rest(r) -> dict:
    """A tank at rest: largest fluid displacement [dr], speed [sqrt(g H)], pressure RMS error."""
    from .particles import FLUID

    s = r.scene
    P = r.state.particles
    P0 = s.particles()
    f = np.asarray(P.kind) == FLUID
    pos0 = np.asarray(P0.pos)
    H = s.column[1]
    disp = np.linalg.norm(np.asarray(P.pos) - pos0, axis=1)[f] / s.dr
    speed = np.linalg.norm(np.asarray(P.vel), axis=1)[f] / math.sqrt(9.81 * H)
    exact = 1000.0 * 9.81 * (H - pos0[:, 1])
    rms = float(np.sqrt(np.mean((np.asarray(P.p)[f] - exact[f]) ** 2)) / (1000.0 * 9.81 * H))
    return {"max_displacement_dr": float(disp.max()), "max_speed_over_sqrt_gH": float(speed.max()),
            "pressure_rms": rms}


def _energy(r) -> np.ndarray:
    """The fluid's kinetic + potential energy at the frames of ``Result`` ``r``."""
    return np.asarray(r.kinetic) + np.asarray(r.potential)


def energy_gain(r) -> float | None:
    """The largest rise of the fluid's kinetic + potential energy above its initial value over the
    frames of ``Result`` ``r``, as a fraction of the initial potential energy (None without frames).
    No work is done on the fluid (walls are fixed or slide along it), so a gain is numerical."""
    e = _energy(r)
    pe0 = float(r.potential[0])
    return float(np.max(e - e[0])) / pe0 if len(e) > 1 and pe0 > 0 else None


def _record(r) -> dict:
    """Numbers of one ``Result``."""
    e = _energy(r)
    gain = energy_gain(r)
    cg = r.cg_stats()
    de = r.steps["density_error"]  # the compression, max (rho* - rho0) / rho0: sparse water is not an error
    return {
        "particles": r.scene.counts()["total"], "t_end": float(r.t[-1]), "steps": r.n_steps, "dt": r.dt,
        "runtime_s": r.runtime_s, "compile_s": r.compile_s,
        "density_error_max": float(np.max(de, initial=0.0)),
        "energy_initial": float(e[0]), "energy_final": float(e[-1]), "energy_gain": gain,
        "fluid_count": [int(r.fluid_count[0]), int(r.fluid_count[-1])],
        "fluid_mass": [float(r.fluid_mass[0]), float(r.fluid_mass[-1])],
        "fluid_lost": r.fluid_through_walls(), "fluid_over_walls": r.fluid_over_walls(),
        "wall_stops": r.wall_stops,
        "cg_median": cg["median"], "cg_max": cg["max"], "cg_max_residual": cg["max_residual"],
        "cg_unconverged_steps": cg["unconverged_steps"], "cfl_max": float(np.max(r.steps["cfl"], initial=0.0)),
        "front_final": float(r.front[-1]),
    }


def run_suite(cases, out: str | None = None, progress=print) -> list[dict]:
    """Run ``cases``, print a table, write ``stability.json`` and ``stability.md`` to ``out``."""
    import jax

    jax.config.update("jax_enable_x64", True)
    recs = []
    for i, c in enumerate(cases):
        rec = run_case(c)
        recs.append(rec)
        progress(f"[{i + 1}/{len(cases)}] {c.name}: {rec['status']}"
                 + (f"  ({rec['steps']} steps, {rec['runtime_s']:.1f} s)" if "steps" in rec else ""))
    ref = next((r for r in recs if r["case"] == REFERENCE), None)
    f32 = next((r for r in recs if r["case"] == "float32"), None)
    if ref and f32 and "_result" in ref and "_result" in f32:
        a, b = ref["_result"], f32["_result"]
        n = min(len(a.front), len(b.front))
        f32["front_diff_vs_float64_m"] = float(np.max(np.abs(np.asarray(a.front[:n]) - np.asarray(b.front[:n]))))
        f32["runtime_ratio_vs_float64"] = b.runtime_s / a.runtime_s if a.runtime_s > 0 else None
    table = format_table(recs)
    progress(table)
    if out:
        os.makedirs(out, exist_ok=True)
        clean = [{k: v for k, v in r.items() if k != "_result"} for r in recs]
        with open(os.path.join(out, "stability.json"), "w") as fh:
            json.dump(clean, fh, indent=1, default=float)
        with open(os.path.join(out, "stability.md"), "w") as fh:
            fh.write(table + "\n")
    return recs


def _f(v, spec):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec)


def format_table(recs) -> str:
    """The suite's Markdown table: one row per case record of ``run_case``."""
    head = ["case", "status", "particles", "steps", "dt [s]", "run s", "max (rho* - rho0)/rho0 %", "E gain % of PE0",
            "fluid through walls", "over walls", "wall stops", "CG median/max", "max CG residual", "max CFL"]
    rows = []
    for r in recs:
        if "steps" not in r:
            rows.append([r["case"], r["status"]] + ["-"] * (len(head) - 2))
            continue
        rows.append([r["case"], r["status"], r["particles"], r["steps"], _f(r["dt"], ".2e"), _f(r["runtime_s"], ".1f"),
                     _f(r["density_error_max"] * 100, ".2f"),
                     _f(None if r["energy_gain"] is None else r["energy_gain"] * 100, ".2f"), r["fluid_lost"],
                     r.get("fluid_over_walls", "-"), r.get("wall_stops", "-"),
                     f"{_f(r['cg_median'], '.0f')}/{r['cg_max']}", _f(r["cg_max_residual"], ".1e"),
                     _f(r["cfl_max"], ".2f")])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    extra = [r for r in recs if "front_diff_vs_float64_m" in r]
    for r in extra:
        lines.append("")
        lines.append(f"float32 vs float64 (case 1): max front difference {r['front_diff_vs_float64_m'] * 1000:.2f} mm, "
                     f"run-time ratio {_f(r['runtime_ratio_vs_float64'], '.2f')}; float64 is the default.")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``jaxsph stability`` on parser ``p``."""
    p.add_argument("--quick", action="store_true", help="coarse spacing and short times (the test-suite subset)")
    p.add_argument("--out", default="experiments/results", help="directory for stability.json / stability.md")
    p.add_argument("--only", default=None, help="run only the cases whose name contains this text")


def run_from_args(args) -> int:
    """Run the suite (or the cases ``--only`` names) and write ``stability.json`` / ``stability.md``. Exit status."""
    cases = QUICK_CASES if args.quick else CASES
    if args.only:
        cases = [c for c in cases if args.only in c.name]
    recs = run_suite(cases, args.out, progress=lambda m: print(m, flush=True))
    ok = [r["status"].startswith(("stable", "error")) for r in recs if not r["case"].startswith("probe")]
    return 0 if all(ok) else 1


def main(argv=None) -> int:
    """``experiments/stability.py``: parse ``argv`` and run the suite."""
    p = argparse.ArgumentParser(prog="stability", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return run_from_args(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
