"""Batched (``jax.vmap``) against sequential runs of several spacings: ``python experiments/vmap_spacings.py``.

Case 1 at dr = 0.003, 0.004, 0.006, 0.008 m, all padded to the finest scene's capacity, on one grid
(cells of the coarsest support, capacities of the finest density) and the finest spacing's time step.
Reports the wall time (medians of ``--repeats``) of the batched call, of the same members one after
the other, and of ordinary ``simulate`` runs (each with its own grid and time step), and checks that
batched equals sequential. Writes ``experiments/results/vmap_spacings.json``.
"""

import argparse
import json
import os
import sys

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxsph import koshizuka_oka, simulate  # noqa: E402
from jaxsph.batch import run_spacings  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--drs", default="0.003,0.004,0.006,0.008")
    p.add_argument("--t-end", type=float, default=0.02, help="end time [s] (the batch costs the finest step)")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--out", default="experiments/results")
    a = p.parse_args(argv)
    drs = [float(v) for v in a.drs.split(",")]
    rows = {"batched": [], "sequential": [], "simulate": []}
    for _ in range(a.repeats):
        b = run_spacings(koshizuka_oka, drs, a.t_end, dt_out=a.t_end / 4)
        s = run_spacings(koshizuka_oka, drs, a.t_end, dt_out=a.t_end / 4, batched=False)
        rows["batched"].append(b.runtime_s)
        rows["sequential"].append(s.runtime_s)
        rows["simulate"].append(sum(simulate(koshizuka_oka(dr=d), t_end=a.t_end, dt_out=a.t_end / 4, progress=False,
                                             snapshot_times=[]).runtime_s for d in drs))
    diff = float(np.max(np.abs(b.front - s.front)))
    med = {k: float(np.median(v)) for k, v in rows.items()}
    out = {"drs": drs, "t_end": a.t_end, "steps": int(b.cg_iterations.shape[1]), "dt": b.dt,
           "median_s": med, "runs_s": rows, "batched_over_sequential": med["batched"] / med["sequential"],
           "max_front_difference_m": diff, "compile_s": {"batched": b.compile_s, "sequential": s.compile_s},
           "device": jax.devices()[0].device_kind}
    print(f"{len(drs)} spacings, {out['steps']} steps of {b.dt:.2e} s on {out['device']}:")
    for k, v in med.items():
        print(f"  {k:10s} {v:8.2f} s (median of {a.repeats})")
    print(f"  batched / sequential = {out['batched_over_sequential']:.2f}; max |front difference| = {diff:.1e} m")
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "vmap_spacings.json"), "w") as f:
        json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
