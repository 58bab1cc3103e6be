"""Gradient-based calibration and the cost of gradients: ``python experiments/calibrate.py``.

1. the gradient cost: forward and gradient time (medians) and peak memory of a 1,000-step rollout of
   case 1 at dr = 0.008 (``--cost-only`` for just this);
2. gradient against rollout length (AD vs central differences, figure ``gradient_vs_length.png``);
3. the calibration itself (``jaxsph calibrate``): Adam on the gate speed, the viscosity and the cubic/Wendland
   blend weight through the full run against the PySPH digitization of Koshizuka & Oka, with its
   Latin-hypercube baseline and its transfer to runs it did not see.

Writes ``experiments/results/calibration.json``, ``gradient_cost.json``, ``gradient_vs_length.json``
and the figure.
"""

import argparse
import json
import os
import sys

from jaxsph import calibrate as cal


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    cal.add_arguments(p)
    p.set_defaults(out=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
    p.add_argument("--cost-only", action="store_true", help="only measure the 1,000-step gradient cost")
    p.add_argument("--skip-cost", action="store_true")
    p.add_argument("--skip-length", action="store_true")
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    if not args.skip_cost:
        cost = cal.gradient_cost(args.dr, 1000, repeats=5)
        print(json.dumps(cost, indent=1), flush=True)
        json.dump(cost, open(os.path.join(args.out, "gradient_cost.json"), "w"), indent=1)
        if args.cost_only:
            return 0
    if not args.skip_length:
        rows = cal.gradient_vs_length(args.dr)
        for r in rows:
            print(f"  {r['steps']:5d} steps  AD {r['ad']:+.4e}  FD {r['fd']:+.4e}  |AD-FD|/|FD| {r['rel_diff']:.3f}",
                  flush=True)
        json.dump(rows, open(os.path.join(args.out, "gradient_vs_length.json"), "w"), indent=1)
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.semilogy([r["steps"] for r in rows], [max(r["rel_diff"], 1e-8) for r in rows], "o-")
        ax.axhline(0.02, color="0.5", ls="--", label="2 %")
        ax.set_xlabel("rollout length [steps] (case 1, dr = %g m)" % args.dr)
        ax.set_ylabel("|AD - FD| / |FD|  (d front / d h_ratio)")
        ax.legend()
        fig.tight_layout()
        fig.savefig(os.path.join(args.out, "gradient_vs_length.png"), dpi=90)
    return cal.run_from_args(args)


if __name__ == "__main__":
    sys.exit(main())
