"""Reproduce the reference paper: spacing and kernel sweeps, Tables 1-5, convergence orders, figures
and ``REPORT.md`` (``jaxsph reproduce`` / ``python experiments/reproduce_paper.py``).

Every run is cached as JSON under ``<out>/cache/``, keyed by case, spacing, kernel, end time and a hash
of the physics source files, so a rerun only computes what changed (new runs, or all of them after a
change to the engine). Tables, figures and the report are regenerated from the cache on every call.
Every run uses the paper's method (``models.PAPER_METHOD``), not the package's defaults.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.resources
import json
import math
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from .diagnostics import DATASETS, datasets_for

__all__ = ["PAPER", "Sweep", "FULL", "QUICK", "reproduce", "main"]

CASES = ("koshizuka-oka", "cruchaga")
CASE_LABEL = {"koshizuka-oka": "case 1 (Koshizuka & Oka 1996)", "cruchaga": "case 2 (Cruchaga et al. 2007)"}
#: the data file whose errors the paper's tables are compared with (front; case-1 residual height)
MAIN_FRONT = {"koshizuka-oka": "ko1996_front_pysph", "cruchaga": "cruchaga2007_front"}
MAIN_HEIGHT = {"koshizuka-oka": "ko1996_height", "cruchaga": None}

#: published numbers (``../shared/docs/paper.md``): Tables 1-2 (MRE / NRMSE %), 3 (CPU s), 4-5 (kernels)
PAPER = {
    "koshizuka-oka": {
        "front_mre": {0.003: 8.9, 0.004: 10.95, 0.006: 15.13, 0.008: 20.41},
        "front_nrmse": {0.003: 12.16, 0.004: 15.22, 0.006: 18.4, 0.008: 24.3},
        "height_mre": {0.003: 9.32, 0.004: 11.05, 0.006: 18.7, 0.008: 21.6},
        "height_nrmse": {0.003: 8.1, 0.004: 8.5, 0.006: 16.1, 0.008: 16.0},
        "cpu_s": {0.003: 590400, 0.004: 99080, 0.006: 17680, 0.008: 4800},
        "particles": {0.003: 5953, 0.004: 3531, 0.006: 1834, 0.008: 1165},
        "kernel_front_mre": {"cubic": 15.13, "beta": 15.9, "quintic": 17.3},
        "gauge_x": 0.3,
    },
    "cruchaga": {
        "front_mre": {0.003: 10.06, 0.004: 10.42, 0.006: 11.32, 0.008: 10.5},
        "front_nrmse": {0.003: 9.9, 0.004: 9.6, 0.006: 10.01, 0.008: 8.6},
        "height_mre": {0.003: 17.7, 0.004: 33.9, 0.006: 44.2, 0.008: 56.7},
        "height_nrmse": {0.003: 18.14, 0.004: 21.4, 0.006: 21.5, 0.008: 34.6},
        "cpu_s": {0.003: 48000, 0.004: 14400, 0.006: 3920, 0.008: 1720},
        "particles": {0.003: 2479, 0.004: 1621, 0.006: 886, 0.008: 636},
        "kernel_front_mre": {"cubic": 11.32, "beta": 18.9, "quintic": 26.3},
        "gauge_x": 0.27,
    },
}

#: engine modules whose source defines the physics of a run (their hash keys the cache)
PHYSICS_MODULES = ("kernels", "particles", "neighbours", "operators", "pressure", "surface", "step", "scenes",
                   "simulate", "diagnostics")


@dataclass(frozen=True)
class Sweep:
    """What to run: ``spacings`` [m] (cubic), a finer ``reference`` spacing for self-convergence, the
    ``kernels`` compared at ``kernel_dr``, and ``t_end`` (``None``: each case's own end time)."""

    spacings: tuple = (0.003, 0.004, 0.006, 0.008)
    reference: float = 0.002
    kernel_dr: float = 0.006
    kernels: tuple = ("cubic", "beta", "quintic", "wendland")
    t_end: float | None = None
    name: str = "full"
    #: end time of the reference run per case (default ``t_end``): case 1 only needs the front before
    #: the impact on the right wall (t ~ 0.27 s), and the violent phase at dr = 0.002 is the costliest
    reference_t_end: tuple = (("koshizuka-oka", 0.3),)


FULL = Sweep()
QUICK = Sweep(spacings=(0.016, 0.02), reference=0.012, kernel_dr=0.02, kernels=("cubic", "wendland"),
              t_end=0.12, name="quick", reference_t_end=())


def code_version() -> str:
    """A short hash of the physics source files (``PHYSICS_MODULES``)."""
    hsh = hashlib.sha256()
    root = importlib.resources.files("jaxsph")
    for mod in PHYSICS_MODULES:
        hsh.update((root / f"{mod}.py").read_bytes())
    return hsh.hexdigest()[:12]


def _key(case, dr, kernel, t_end, version):
    return f"{case}_dr{dr:g}_{kernel}_t{t_end:g}_{version}"


def run_cached(case: str, dr: float, kernel: str, t_end: float | None, cache: str) -> dict:
    """One simulation's summary (``Result.summary()`` plus ``cached``), from ``cache`` if present."""
    from .scenes import get_scene
    from .models import PAPER_METHOD
    from .simulate import SimulationError, simulate

    scene = get_scene(case, dr=dr, kernel=kernel)
    t_end = scene.t_end if t_end is None else t_end
    path = os.path.join(cache, _key(case, dr, kernel, t_end, code_version()) + ".json")
    if os.path.exists(path):
        with open(path) as f:
            out = json.load(f)
        out["cached"] = True
        return out
    t0 = time.perf_counter()
    try:
        result = simulate(scene, t_end=t_end, progress=False, snapshot_times=[], **PAPER_METHOD)
        failed = None
    except SimulationError as exc:
        result, failed = exc.result, str(exc)
    out = result.summary()
    out["failed"] = failed
    out["wall_s"] = time.perf_counter() - t0
    os.makedirs(cache, exist_ok=True)
    with open(path, "w") as f:
        json.dump(out, f)
    out["cached"] = False
    return out


# ---------------------------------------------------------------- analysis


def error_of(run: dict, key: str | None, what: str = "mre"):
    """The run's ``what`` (``mre``/``nrmse``) against dataset ``key`` (``None`` if it does not apply)."""
    if key is None:
        return None
    fname = DATASETS[key].filename
    for e in run["errors"]:
        if e["file"] == fname:
            return e[what]
    return None


def self_error(run: dict, ref: dict, quantity: str, tank_length: float | None = None) -> float | None:
    """MRE [%] of ``quantity`` against the reference run at the common frame times (t > 0).

    For the front, only frames before the reference front reaches the right wall (within 2 dr of the
    reference spacing) count: after that every run reads the tank length.
    """
    t, tr = np.asarray(run["t"]), np.asarray(ref["t"])
    a, b = np.asarray(run[quantity]), np.asarray(ref[quantity])
    n = min(len(t), len(tr))
    if n < 3 or not np.allclose(t[:n], tr[:n]):
        return None
    keep = np.arange(n) > 0
    if quantity == "front" and tank_length is not None:
        keep &= b[:n] < tank_length - 2 * ref["dr"]
    keep &= np.abs(b[:n]) > 1e-12
    if keep.sum() < 2:
        return None
    return float(np.mean(np.abs(a[:n][keep] - b[:n][keep]) / np.abs(b[:n][keep])) * 100)


def orders(errs: dict) -> dict:
    """Convergence order from ``{dr: E}``: the paper's two-point ``n = ln(E_max/E_min) / ln(dr_max/dr_min)``
    (its ``E_0.008 / E_0.003 = (8/3)^n``) and a least-squares slope of ``ln E`` on ``ln dr`` over all."""
    pts = sorted((d, e) for d, e in errs.items() if e is not None and e > 0)
    if len(pts) < 2:
        return {"two_point": None, "fitted": None}
    (d0, e0), (d1, e1) = pts[0], pts[-1]
    two = math.log(e1 / e0) / math.log(d1 / d0)
    fit = float(np.polyfit(np.log([d for d, _ in pts]), np.log([e for _, e in pts]), 1)[0])
    return {"two_point": two, "fitted": fit}


def data_spread() -> list[dict]:
    """How far the data files for the same quantity disagree: each pair in metres at common times."""
    from .scenes import get_scene

    out = []
    for case in CASES:
        scene = get_scene(case)
        W, H = scene.column
        sets = [d for d in datasets_for(case) if d.quantity == "front" and d.experimental]
        for i, a in enumerate(sets):
            for b in sets[i + 1:]:
                ta, va = a.load()
                tb, vb = b.load()
                ta, tb = a.to_time(ta, W, H), b.to_time(tb, W, H)
                xa = _to_metres(a, va, W, H)
                xb = _to_metres(b, vb, W, H)
                lo, hi = max(ta.min(), tb.min()), min(ta.max(), tb.max())
                keep = (tb >= lo) & (tb <= hi)
                if keep.sum() < 1:
                    continue
                xa_at = np.interp(tb[keep], ta, xa)
                rel = np.abs(xa_at - xb[keep]) / xb[keep] * 100
                j = int(np.argmax(rel))
                out.append({"case": case, "a": a.key, "b": b.key, "n_points": int(keep.sum()),
                            "mre": float(np.mean(rel)), "max": float(rel[j]), "t_max": float(tb[keep][j])})
    return out


def _to_metres(d, v, W, H):
    """Invert a dataset's normalisation (it is affine in the value)."""
    v0, v1 = d.normalise(0.0, W, H), d.normalise(1.0, W, H)
    return (np.asarray(v) - v0) / (v1 - v0)


# ---------------------------------------------------------------- output


def _fmt(v, nd=2):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.{nd}f}"


def _md_table(head, rows) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def _write_csv(path, head, rows):
    import csv

    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        w.writerows(rows)


def build_tables(sweep: Sweep, runs: dict, refs: dict, kern: dict) -> dict:
    """All tables as ``{name: (head, rows)}`` plus the numbers behind them (``"numbers"``)."""
    from .scenes import get_scene

    tables, numbers = {}, {"self": {}, "orders": {}, "beat": {}}
    for case in CASES:
        paper = PAPER[case]
        length = get_scene(case).length
        head = ["dr [m]", "particles (paper)", "front MRE % (paper)", "front NRMSE % (paper)",
                "front MRE % vs 2nd file", "height MRE % (paper*)", "height NRMSE % (paper*)",
                f"front self-MRE % vs dr={sweep.reference:g}", f"gauge x={paper['gauge_x']} at t_end [m]"]
        rows, beat = [], []
        fmain, hmain = MAIN_FRONT[case], MAIN_HEIGHT[case]
        other = [d.key for d in datasets_for(case) if d.quantity == "front" and d.key != fmain and d.experimental]
        selfs = {}
        for dr in sweep.spacings:
            r = runs[(case, dr)]
            pd = paper["front_mre"].get(dr)
            fm = error_of(r, fmain)
            if pd is not None and fm is not None:
                beat.append((dr, fm, pd, fm < pd))
            se = self_error(r, refs[case], "front", length) if refs.get(case) else None
            selfs[dr] = se
            hm, hn = error_of(r, hmain), error_of(r, hmain, "nrmse")
            rows.append([
                f"{dr:g}", f"{r['particles']['total']} ({paper['particles'].get(dr, '-')})",
                f"{_fmt(fm)} ({_fmt(pd)})", f"{_fmt(error_of(r, fmain, 'nrmse'))} ({_fmt(paper['front_nrmse'].get(dr))})",
                _fmt(error_of(r, other[0])) if other else "-",
                f"{_fmt(hm)} ({_fmt(paper['height_mre'].get(dr))})",
                f"{_fmt(hn)} ({_fmt(paper['height_nrmse'].get(dr))})",
                _fmt(se), _fmt(r["height_gauge"][-1], 4),
            ])
        tables[f"table{1 if case == CASES[0] else 2}_{case}"] = (head, rows)
        numbers["beat"][case] = beat
        numbers["self"][case] = selfs
        numbers["orders"][case] = {
            "front (data)": orders({dr: error_of(runs[(case, dr)], fmain) for dr in sweep.spacings}),
            "front (self)": orders(selfs),
            "paper front": orders(paper["front_mre"]),
            "paper height": orders(paper["height_mre"]),
        }
        if hmain:
            numbers["orders"][case]["height (data)"] = orders(
                {dr: error_of(runs[(case, dr)], hmain) for dr in sweep.spacings})
    # Table 3: run time
    head = ["dr [m]"]
    for case in CASES:
        head += [f"{case} steps", f"{case} run s", f"{case} compile s", f"{case} paper CPU s", f"{case} speed-up"]
    rows = []
    for dr in sweep.spacings:
        row = [f"{dr:g}"]
        for case in CASES:
            r = runs[(case, dr)]
            pc = PAPER[case]["cpu_s"].get(dr)
            row += [r["steps"], _fmt(r["runtime_s"], 1), _fmt(r["compile_s"], 1), pc or "-",
                    f"{pc / r['runtime_s']:.0f}" if pc else "-"]
        rows.append(row)
    tables["table3_runtime"] = (head, rows)
    # Tables 4-5: kernels
    for n, case in ((4, CASES[0]), (5, CASES[1])):
        head = ["kernel", "front MRE % (paper)", "front NRMSE %", "front MRE % vs 2nd file", "run s", "CG median"]
        other = [d.key for d in datasets_for(case) if d.quantity == "front" and d.key != MAIN_FRONT[case]
                 and d.experimental]
        rows = []
        for k in sweep.kernels:
            r = kern[(case, k)]
            pk = PAPER[case]["kernel_front_mre"].get(k) if abs(sweep.kernel_dr - 0.006) < 1e-12 else None
            rows.append([k, f"{_fmt(error_of(r, MAIN_FRONT[case]))} ({_fmt(pk)})",
                         _fmt(error_of(r, MAIN_FRONT[case], "nrmse")),
                         _fmt(error_of(r, other[0])) if other else "-", _fmt(r["runtime_s"], 1),
                         _fmt(r["cg"]["median"], 0)])
        tables[f"table{n}_kernels_{case}"] = (head, rows)
    # convergence orders
    rows = []
    for case in CASES:
        for what, o in numbers["orders"][case].items():
            rows.append([case, what, _fmt(o["two_point"]), _fmt(o["fitted"])])
    tables["convergence_orders"] = (["case", "error", "two-point n (paper's formula)", "fitted n (all spacings)"],
                                    rows)
    spread = data_spread()
    tables["data_spread"] = (["case", "file a", "file b", "points", "MRE % between them", "max %", "at t [s]"],
                             [[s["case"], s["a"], s["b"], s["n_points"], _fmt(s["mre"]), _fmt(s["max"]),
                               _fmt(s["t_max"], 3)] for s in spread])
    numbers["spread"] = spread
    tables["numbers"] = numbers
    return tables


def _figures(sweep: Sweep, runs, refs, kern, out) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .scenes import get_scene

    made = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(os.path.join(out, name), dpi=90)
        plt.close(fig)
        made.append(name)

    def series_panel(ax, case, quantity, results, labels, key):
        scene = get_scene(case)
        W, H = scene.column
        d = DATASETS[key] if key else None
        for res, lab in zip(results, labels):
            t = np.asarray(res["t"])
            v = np.asarray(res[quantity])
            if d is not None:
                ax.plot(t / d.to_time(1.0, W, H), d.normalise(v, W, H), "-", lw=1.2, label=lab)
            else:
                ax.plot(t, v, "-", lw=1.2, label=lab)
        if d is not None:
            for dd in datasets_for(case):
                if dd.quantity != quantity:
                    continue
                T, V = dd.load()
                T = dd.to_time(T, W, H) / d.to_time(1.0, W, H)
                V = d.normalise(_to_metres(dd, V, W, H), W, H)
                ax.plot(T, V, "o" if dd.experimental else "x", ms=4, mfc="none",
                        label=("data " if dd.experimental else "MPS ") + dd.key)
            ax.set_xlabel("T (units of " + d.filename.split(".")[0] + ")")
            ax.set_ylabel(d.unit)
        else:
            ax.set_xlabel("t [s]")
            ax.set_ylabel(f"{quantity} [m]")
        ax.legend(fontsize=7)

    for case, fig_f, fig_h in ((CASES[0], "fig06", "fig07"), (CASES[1], "fig10", "fig11")):
        rs = [runs[(case, dr)] for dr in sweep.spacings]
        labels = [f"dr={dr:g}" for dr in sweep.spacings]
        if refs.get(case):
            rs.append(refs[case])
            labels.append(f"dr={sweep.reference:g} (reference)")
        fig, ax = plt.subplots(figsize=(5.5, 4))
        series_panel(ax, case, "front", rs, labels, MAIN_FRONT[case])
        ax.set_title(f"{CASE_LABEL[case]}: surge front", fontsize=9)
        save(fig, f"{fig_f}_{case}_front.png")
        fig, axes = plt.subplots(1, 2, figsize=(10, 4))
        series_panel(axes[0], case, "height_left", rs, labels, MAIN_HEIGHT[case])
        axes[0].set_title("residual height at the left wall", fontsize=9)
        series_panel(axes[1], case, "height_gauge", rs, labels, None)
        axes[1].set_title(f"height at x = {PAPER[case]['gauge_x']} m (no public data)", fontsize=9)
        save(fig, f"{fig_h}_{case}_height.png")
        fig, ax = plt.subplots(figsize=(5.5, 4))
        series_panel(ax, case, "front", [kern[(case, k)] for k in sweep.kernels],
                     [f"{k} dr={sweep.kernel_dr:g}" for k in sweep.kernels], MAIN_FRONT[case])
        ax.set_title(f"{CASE_LABEL[case]}: kernels", fontsize=9)
        save(fig, f"{'fig13' if case == CASES[0] else 'fig14'}_{case}_kernels.png")

    # Fig. 12: error per spacing, ours beside the paper's
    panels = [(c, q) for c in CASES for q in ("front", "height")]
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.4))
    x = np.arange(len(sweep.spacings))
    for ax, (case, q) in zip(axes, panels):
        key = MAIN_FRONT[case] if q == "front" else MAIN_HEIGHT[case]
        ours = [error_of(runs[(case, dr)], key) if key else None for dr in sweep.spacings]
        paper = [PAPER[case][f"{q}_mre"].get(dr) for dr in sweep.spacings]
        ax.bar(x - 0.2, [o or 0 for o in ours], 0.4, label="jaxsph" + ("" if key else " (no data)"))
        ax.bar(x + 0.2, [p or 0 for p in paper], 0.4, label="paper")
        ax.set_xticks(x, [f"{d:g}" for d in sweep.spacings])
        ax.set_xlabel("dr [m]")
        ax.set_ylabel("MRE %")
        ax.set_title(f"{case} {q}" + ("" if q == "front" or case == CASES[1] else " (ours: left wall)"), fontsize=8)
        ax.legend(fontsize=7)
    save(fig, "fig12_error_per_spacing.png")

    # error against run time
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    for ax, (case, q) in zip(axes.ravel(), panels):
        key = MAIN_FRONT[case] if q == "front" else MAIN_HEIGHT[case]
        for dr in sweep.spacings:
            r = runs[(case, dr)]
            if key:
                e = error_of(r, key)
            else:  # no laboratory data: the error against the fine reference run
                e = self_error(r, refs[case], "height_gauge") if refs.get(case) else None
            if e is not None:
                ax.plot(r["runtime_s"], e, "o", color="C0")
                ax.annotate(f"{dr:g}", (r["runtime_s"], e), fontsize=7, xytext=(3, 3), textcoords="offset points")
        for k in sweep.kernels:
            r = kern[(case, k)]
            e = error_of(r, key) if key else None
            if e is not None and k != "cubic":
                ax.plot(r["runtime_s"], e, "s", color="C2", mfc="none")
                ax.annotate(k, (r["runtime_s"], e), fontsize=6, xytext=(3, -8), textcoords="offset points")
        for dr, e in PAPER[case][f"{q}_mre"].items():
            ax.plot(PAPER[case]["cpu_s"][dr], e, "^", color="C3")
            ax.annotate(f"{dr:g}", (PAPER[case]["cpu_s"][dr], e), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
        ax.plot([], [], "o", color="C0", label="jaxsph, spacings (cubic)")
        ax.plot([], [], "s", color="C2", mfc="none", label=f"jaxsph, kernels at dr={sweep.kernel_dr:g}")
        ax.plot([], [], "^", color="C3", label="paper (CPU s)")
        ax.set_xscale("log")
        ax.set_xlabel("run time [s] (log)")
        what = (f"vs {key}" if key else f"ours vs dr={sweep.reference:g} reference (no lab data)")
        if q == "height" and case == CASES[0]:
            what += "; paper: gauge x=0.3"
        ax.set_ylabel(f"{q} MRE %")
        ax.set_title(f"{case} {q}: {what}", fontsize=8)
        ax.legend(fontsize=7)
    save(fig, "fig_error_vs_runtime.png")
    return made


def _default_model_section(out) -> list[str]:
    """The REPORT's section on the package's default model beside the paper's source and surface, with the numbers
    of ``model.json`` when ``experiments/model.py`` has written it next to the report."""
    from .models import PAPER_TOL
    from .simulate import CFL_DEFAULT
    from .step import TOL

    lines = ["## The default model beside the paper's", "",
             "The paper's method cannot hold a tank of water at rest: p = 0 on the surface particles' centres leaves a "
             "flat surface half the force that holds it up. The package's default model (every scene's; "
             "docs/method.md) extrapolates the surface particles' pressure to zero half a spacing outside them "
             "(`p_s = sum_j e_sj p_j`, rows of the PPE's prolongation, so the PPE stays SPD), writes eq. (7) and the "
             "divergence with `rho0` (an adjoint pair: the pressure does no work on a divergence-free flow), "
             "multiplies the surface pressure in eq. (7) by a factor from the kernel that balances the top rows at "
             "rest (1.122, phased out where the water below is thin), keeps a pressure on the water line's wall "
             "particles and none on dry walls, and takes the PPE source from the divergence of the predicted velocity plus "
             "half of the continuity density's error per step (a cut-off support below the surface is not read as "
             "expansion; correcting all of it at once overshoots, as the projection is approximate). Negative "
             f"pressures are set to 0; the step runs at CFL {CFL_DEFAULT['continuity']:g} with CG tolerance {TOL:g} "
             f"(the paper's method at CFL {CFL_DEFAULT['density']:g} and {PAPER_TOL:g}). "
             "`paper-no-tension` below is `models.PAPER_SOURCE_AND_SURFACE`: the paper's source and surface with "
             "negative pressures set to 0.", ""]
    path = os.path.join(out, "model.json")
    if not os.path.exists(path):
        return lines + ["(`python experiments/model.py` writes its measurements to `model.json`/`model.md`.)", ""]
    with open(path) as f:
        model = json.load(f)
    main = {"koshizuka-oka": "koshizuka_oka_1996_front_pysph.csv", "cruchaga": "cruchaga_2007_front_ethersph.csv"}
    lines += ["From `model.md` (`python experiments/model.py`, one core): still water through the dam-break path "
              "for 2 s, and the dam breaks.", "",
              "| case | model | displacement [dr] | speed [sqrt(gH)] | pressure RMS % |", "|---|---|---|---|---|"]
    for r in model["still"]:
        lines.append(f"| {r['case']} | {r['model']} | {r['displacement_dr']:.3f} | {r['speed_sqrt_gH']:.1e} | "
                     f"{100 * r['pressure_rms']:.2f} |")
    lines += ["", "| case | dr | model | front MRE % | E gain % of PE0 | wall stops | run s |", "|---|---|---|---|---|---|---|"]
    for r in model["dams"]:
        mre = r["front_mre"].get(main[r["case"]])
        lines.append(f"| {r['case']} | {r['dr']:g} | {r['model']} | {mre:.2f} | {r['energy_gain_pct']:.4f} | "
                     f"{r['wall_stops']} | {r['run_s']:.1f} |")
    lines.append("")
    for name, sc in model.get("self", {}).items():
        lines.append(f"- Self-convergence of the case-1 front, {name}, against dr = {sc['reference_dr']:g}: "
                     + ", ".join(f"{d}: {e:.2f} %" for d, e in sc["mre_pct"].items())
                     + (f" MRE; fitted order {sc['fitted_order']:.2f}." if sc["fitted_order"] else " MRE."))
    return lines + [""]


def write_report(sweep: Sweep, tables: dict, figures: list[str], runs, refs, kern, out, total_s: float,
                 n_computed: int) -> str:
    """``REPORT.md``: the tables, figures and a reading generated from the numbers."""
    num = tables["numbers"]
    lines = [f"# Reproducing Sheybanifard et al. (2018) with jaxsph ({sweep.name} sweep)", "",
             f"Generated by `python experiments/reproduce_paper.py{' --quick' if sweep.name == 'quick' else ''}` "
             f"(engine hash `{code_version()}`); {n_computed} runs computed, the rest from the cache; "
             f"{total_s:.0f} s in this call. Errors are in each data file's own normalisation (eqs. 20-21). "
             "Run time excludes compilation (given separately). Numbers in parentheses are the paper's. "
             "Every run uses the paper's method (`models.PAPER_METHOD`: the pressure keeps its tension; "
             "the package's default sets negative pressures to 0, see docs/method.md).", ""]
    lines += _default_model_section(out)
    lines += ["## Reading", ""]
    for case in CASES:
        beat = num["beat"][case]
        parts = []
        if beat:
            better = [b for b in beat if b[3]]
            desc = ", ".join(f"{dr:g}: {fm:.2f} vs {pd:.2f}" for dr, fm, pd, _ in beat)
            parts.append(f"front MRE vs `{MAIN_FRONT[case]}`, ours vs the paper's per spacing: {desc} %; ours "
                         f"is lower at {len(better)} of {len(beat)} spacings.")
        selfs = {dr: e for dr, e in num["self"][case].items() if e is not None}
        if selfs:
            parts.append(f"Self-convergence of the front against dr = {sweep.reference:g} (independent of the "
                         "data): " + ", ".join(f"{dr:g}: {e:.2f} %" for dr, e in sorted(selfs.items()))
                         + " MRE; fitted order " + _fmt(num["orders"][case]["front (self)"]["fitted"])
                         + ", against the data: " + _fmt(num["orders"][case]["front (data)"]["fitted"]) + ".")
        ref = refs.get(case)
        if ref and ref.get("failed"):
            parts.append(f"The reference run stopped at t = {ref['t_end']:.3f} s ({ref['failed']}); the "
                         "self-convergence uses the frames before that.")
        if parts:
            lines.append(f"- {CASE_LABEL[case]}: " + " ".join(parts))
    fastest = [(c, dr, runs[(c, dr)]) for c in CASES for dr in sweep.spacings
               if PAPER[c]["cpu_s"].get(dr)]
    if fastest:
        sp = [PAPER[c]["cpu_s"][dr] / r["runtime_s"] for c, dr, r in fastest]
        lines.append(f"- Run time: {min(sp):.0f}x to {max(sp):.0f}x less than the paper's CPU seconds "
                     "(different hardware, 2018 dual core vs a 2-core cloud VM; see Table 3).")
    for s in num["spread"]:
        lines.append(f"- Data spread, {s['case']}: `{s['a']}` and `{s['b']}` differ by {s['mre']:.1f} % on average "
                     f"and {s['max']:.1f} % at most (t = {s['t_max']:.3f} s) over {s['n_points']} common points: "
                     "an error below this spread cannot be told apart from digitization error.")
    lines += [
        "",
        "## Where the data is thin and the paper is inconsistent",
        "",
        "- The \"beta spline\" (eq. 18) as printed is algebraically the cubic spline (eq. 3), so our `beta` and "
        "`cubic` runs are identical, while the paper reports different errors for them (Tables 4-5).",
        "- The convergence order is printed as 1.18 in the text and 2.18 in the conclusion; the paper's own "
        "formula on its case-2 heights gives ln(56.7/17.7)/ln(8/3) = "
        f"{math.log(56.7 / 17.7) / math.log(8 / 3):.2f}.",
        "- No public measurement of the water height at the paper's gauges (x = 0.3 m in case 1, x = 0.27 m in "
        "case 2) exists: we report our gauge heights as numbers and plot them, and compare the case-1 *residual "
        "height at the left wall* with `koshizuka_oka_1996_height_smoothedparticles.csv` instead. The paper's "
        "height columns are therefore not like for like with ours. Case 2 has no height data at all; in the "
        "error-vs-time figure its height panel shows our gauge height against the fine reference run.",
        "- The case-2 front has 4 points in two digitizations that disagree at t = 0.2 s (see the data-spread "
        "table).",
        "- The case-1 front data runs slower than the classical Martin & Moyce (1952) measurements for the same "
        "aspect ratio, which jaxsph (like most SPH codes) follows more closely at early times: part of the "
        "remaining front error is in the data.",
        "- The paper does not state its end times or its normalisation; we use T = t sqrt(2g/L), Z = x/L, and "
        "each case's end time (0.42 s, 0.35 s).",
        "",
    ]
    titles = {
        "table1_koshizuka-oka": "Table 1: case 1, per spacing (cubic spline)",
        "table2_cruchaga": "Table 2: case 2, per spacing (cubic spline)",
        "table3_runtime": "Table 3: run time per spacing and case (ours on this machine; the paper's CPU s)",
        "table4_kernels_koshizuka-oka": f"Table 4: kernels, case 1, dr = {sweep.kernel_dr:g}",
        "table5_kernels_cruchaga": f"Table 5: kernels, case 2, dr = {sweep.kernel_dr:g}",
        "convergence_orders": "Convergence orders",
        "data_spread": "Spread between the data files",
    }
    notes = {
        "table1_koshizuka-oka": "*The paper's height is at the gauge x = 0.3 m (no public data); ours is the "
                                "residual height at the left wall against `ko1996_height`. \"2nd file\": "
                                "the independent digitization `ko1996_front_lobovsky`, whose normalisation "
                                "Z = (x - L)/H is the displacement from the initial face: relative errors of a "
                                "displacement are large at early times, when it is small, so its MRE is not "
                                "comparable with the first file's even though the two digitizations agree "
                                "(see the data-spread table).",
        "table2_cruchaga": "*The paper's height is at x = 0.27 m; no public height data exists for case 2. "
                           "\"2nd file\": `cruchaga2007_front_bcynuaa`.",
    }
    for name, title in titles.items():
        head, rows = tables[name]
        lines += [f"## {title}", "", _md_table(head, rows), ""]
        if name in notes:
            lines += [notes[name], ""]
    lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]
    every = list(runs.items()) + [((c, sweep.reference), r) for c, r in refs.items() if r]
    every += [((c, f"{sweep.kernel_dr:g} {k}"), r) for (c, k), r in kern.items()]
    fails = [f"{c} dr={dr}: {r['failed']} (at t = {r['t_end']:.3f} s)" for (c, dr), r in every if r.get("failed")]
    if fails:
        lines += ["## Failed runs", ""] + [f"- {f}" for f in fails] + [""]
    text = "\n".join(lines)
    with open(os.path.join(out, "REPORT.md"), "w") as f:
        f.write(text)
    return text


def reproduce(sweep: Sweep = FULL, out: str = "experiments/results", progress=print) -> dict:
    """Run (or load) every simulation of ``sweep`` and write tables, figures and ``REPORT.md`` to ``out``."""
    import jax

    jax.config.update("jax_enable_x64", True)
    cache = os.path.join(out, "cache")
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    ref_t = dict(sweep.reference_t_end)
    jobs = [(c, dr, "cubic", sweep.t_end) for c in CASES for dr in sweep.spacings]
    jobs += [(c, sweep.reference, "cubic", ref_t.get(c, sweep.t_end)) for c in CASES if sweep.reference]
    jobs += [(c, sweep.kernel_dr, k, sweep.t_end) for c in CASES for k in sweep.kernels
             if not (k == "cubic" and sweep.kernel_dr in sweep.spacings)]
    done, n_computed = {}, 0
    for i, (c, dr, k, te) in enumerate(jobs):
        r = run_cached(c, dr, k, te, cache)
        done[(c, dr, k)] = r
        n_computed += not r["cached"]
        err = error_of(r, MAIN_FRONT[c])
        progress(f"[{i + 1}/{len(jobs)}] {c} dr={dr:g} {k}: "
                 + ("cached" if r["cached"] else f"{r['runtime_s']:.1f} s run + {r['compile_s']:.1f} s compile")
                 + f", {r['particles']['total']} particles, {r['steps']} steps, front MRE {_fmt(err)} %"
                 + (f"  FAILED: {r['failed']}" if r.get("failed") else ""))
    runs = {(c, dr): done[(c, dr, "cubic")] for c in CASES for dr in sweep.spacings}
    refs = {c: done.get((c, sweep.reference, "cubic")) for c in CASES}
    kern = {(c, k): done[(c, sweep.kernel_dr, k)] for c in CASES for k in sweep.kernels}
    tables = build_tables(sweep, runs, refs, kern)
    for name, tab in tables.items():
        if name == "numbers":
            continue
        _write_csv(os.path.join(out, f"{name}.csv"), *tab)
    with open(os.path.join(out, "tables.json"), "w") as f:
        json.dump({k: {"head": v[0], "rows": v[1]} for k, v in tables.items() if k != "numbers"}
                  | {"numbers": _jsonable(tables["numbers"])}, f, indent=1)
    figures = _figures(sweep, runs, refs, kern, out)
    total = time.perf_counter() - t0
    write_report(sweep, tables, figures, runs, refs, kern, out, total, n_computed)
    progress(f"wrote {out}/REPORT.md, {len(tables) - 1} tables (CSV + tables.json), {len(figures)} figures "
             f"in {total:.0f} s ({n_computed} runs computed)")
    return {"tables": tables, "figures": figures, "runs": done, "n_computed": n_computed, "total_s": total}


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    return x


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``jaxsph reproduce`` on parser ``p``."""
    p.add_argument("--quick", action="store_true",
                   help="coarse spacings (0.016, 0.02 m; reference 0.012 m) to t = 0.12 s: checks the pipeline")
    p.add_argument("--out", default=None, help="output directory (default: experiments/results, "
                                               "or experiments/results/quick with --quick)")


def main(argv=None) -> int:
    """``experiments/reproduce_paper.py``: parse ``argv`` and run the sweep."""
    p = argparse.ArgumentParser(prog="reproduce_paper", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(p)
    return run_from_args(p.parse_args(argv))


def run_from_args(args) -> int:
    """Run the full (or ``--quick``) sweep, cached, and write the tables, figures and ``REPORT.md``. Exit status."""
    sweep = QUICK if args.quick else FULL
    out = args.out or ("experiments/results/quick" if args.quick else "experiments/results")
    reproduce(sweep, out, progress=lambda m: print(m, flush=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
