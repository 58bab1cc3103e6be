"""Batched (``jax.vmap``) against sequential runs of several spacings: ``python experiments/vmap_spacings.py``.

Case 1 at dr = 0.003, 0.004, 0.006, 0.008 m to 0.42 s in the batches of ``batch.batch_groups`` (two neighbouring
spacings each, padded to the finer one's capacity and stepped at its time step, on one grid in lattice units).
Reports the run time after compilation (medians of ``--repeats``) of the batched calls, of the same members one
after the other, and of ordinary ``simulate`` runs at their own defaults (each with its own grid, walls and time
step), one after the other; the largest front difference of each member from its unbatched run up to t = 0.2 s
and after; and the finest member against ``simulate`` with the same time step and walls. Writes
``experiments/results/vmap_spacings.json``.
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
    p.add_argument("--t-end", type=float, default=0.42, help="end time [s]")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default="experiments/results")
    a = p.parse_args(argv)
    drs = [float(v) for v in a.drs.split(",")]
    rows = {"batched": [], "sequential": [], "simulate": []}
    for _ in range(a.repeats):
        b = run_spacings(koshizuka_oka, drs, a.t_end)
        s = run_spacings(koshizuka_oka, drs, a.t_end, batched=False)
        rows["batched"].append(b.runtime_s)
        rows["sequential"].append(s.runtime_s)
        rows["simulate"].append(sum(simulate(koshizuka_oka(dr=d), t_end=a.t_end, progress=False,
                                             snapshot_times=[]).runtime_s for d in drs))
        print({k: round(v[-1], 2) for k, v in rows.items()}, flush=True)
    early = b.t <= 0.2 + 1e-9
    diff = np.abs(b.front - s.front)
    k = int(np.argmin(drs))
    plain = simulate(koshizuka_oka(dr=drs[k]), t_end=a.t_end, progress=False, snapshot_times=[], walls=None,
                     wall="source")
    fine = np.abs(b.front[k] - plain.front)
    med = {key: float(np.median(v)) for key, v in rows.items()}
    out = {"drs": drs, "t_end": a.t_end, "batches": [[drs[j] for j in g] for g in b.groups],
           "steps": [len(c) for c in b.cg_iterations], "dt": b.dt.tolist(),
           "median_s": med, "runs_s": rows, "batched_over_simulate": med["batched"] / med["simulate"],
           "batched_over_sequential": med["batched"] / med["sequential"],
           "front_difference_from_unbatched_m": {"to_0.2_s": diff[:, early].max(axis=1).tolist(),
                                                 "after": diff[:, ~early].max(axis=1).tolist()},
           "finest_against_simulate_m": {"to_0.2_s": float(fine[early].max()), "after": float(fine[~early].max()),
                                         "same_dt": bool(plain.dt == b.dt[k])},
           "front_mre": [[round(e["mre"], 3) for e in b.errors(j)] for j in range(len(drs))],
           "compile_s": {"batched": b.compile_s, "sequential": s.compile_s},
           "device": jax.devices()[0].device_kind}
    print(json.dumps(out, indent=1))
    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "vmap_spacings.json"), "w") as f:
        json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
