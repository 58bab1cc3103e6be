"""Several runs side by side: ``jaxsph compare DIR DIR ...`` (spacing or model studies).

Reads each directory's ``summary.json`` (written by ``jaxsph run``) and writes ``compare.png``, the fronts
against time, and ``compare.md``, one row per run.
"""

from __future__ import annotations

import json
import os

__all__ = ["load_runs", "comparison_table", "compare_runs"]


def load_runs(dirs) -> list[tuple[str, dict]]:
    """``(name, summary)`` of every run directory; ``ValueError`` naming a directory without a readable
    ``summary.json``."""
    runs = []
    for d in dirs:
        path = os.path.join(d, "summary.json")
        try:
            with open(path) as f:
                runs.append((os.path.basename(os.path.normpath(d)) or d, json.load(f)))
        except (OSError, json.JSONDecodeError) as exc:
            raise ValueError(f"runs: {path!r} is not a readable run summary ({exc})") from None
    return runs


def comparison_table(runs) -> str:
    """A Markdown table: run, scene, dr, particles, steps, run time, wall-guard stops and the front MRE
    against each data file of the runs (``-`` where a run has none)."""
    files = []
    for _, s in runs:
        files += [e["file"] for e in s.get("errors", []) if "mre" in e and e["file"] not in files]
    head = ["run", "scene", "dr [m]", "particles", "steps", "run time [s]", "wall stops"] + \
           [f"MRE {f.removesuffix('.csv')} [%]" for f in files]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, s in runs:
        mre = {e["file"]: e["mre"] for e in s.get("errors", []) if "mre" in e}
        row = [name, s.get("scene", "?"), f"{s.get('dr', float('nan')):g}",
               str(s.get("particles", {}).get("total", "?")), str(s.get("steps", "?")),
               f"{s.get('runtime_s', float('nan')):.2f}", str(s.get("fluid_wall_stops", "?"))]
        row += [f"{mre[f]:.2f}" if f in mre else "-" for f in files]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def compare_runs(dirs, out: str) -> str:
    """Write ``out/compare.png`` and ``out/compare.md`` for the run directories ``dirs``; returns the table."""
    from .plotting import plt  # the non-interactive backend

    runs = load_runs(dirs)
    table = comparison_table(runs)
    os.makedirs(out, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5.6, 3.8))
    for name, s in runs:
        ax.plot(s["t"], s["front"], "-", label=f"{name} (dr = {s.get('dr', float('nan')):g} m)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("front [m]")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "compare.png"), dpi=110)
    plt.close(fig)
    with open(os.path.join(out, "compare.md"), "w") as f:
        f.write(table + "\n")
    return table
