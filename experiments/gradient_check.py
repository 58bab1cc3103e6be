"""How far the calibration's low-passed gradient can be trusted: ``python experiments/gradient_check.py``.

At a few points of the box (coordinates in [0, 1] per parameter, ``calibrate.PARAMETERS``), case 1 at dr = 0.008 to
0.42 s: the gradient the fit uses (``calibrate.objective``, ``low_pass`` after every frame) against central
differences of the full-run loss with a fifth of each box as the step (``calibrate.gradient_check``), for the
default fitted set (gate speed, viscosity, blend weight) and for viscosity, weight and h_ratio without a gate.
Writes ``experiments/results/gradient_check.json``.
"""

import argparse
import json
import os

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxsph.calibrate import gradient_check, objective  # noqa: E402

SETS = {
    ("gate_speed", "nu", "kernel_weight"): [(0.6, 0.2, 0.5), (0.3, 0.7, 0.2), (0.95, 0.3, 0.4), (0.85, 0.5, 0.8)],
    ("nu", "kernel_weight", "h_ratio"): [(0.2, 0.5, 1 / 3), (0.5, 0.2, 0.2)],
}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dr", type=float, default=0.008)
    p.add_argument("--step", type=float, default=0.2)
    p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
    a = p.parse_args(argv)
    rows = []
    for fit, points in SETS.items():
        obj = objective(a.dr, 0.42, fit)
        plain = jax.jit(lambda u, o=obj: o(u)[0])
        grad = jax.jit(jax.grad(lambda u, o=obj: o(u)[0]))
        for u in points:
            u = np.asarray(u)
            chk = gradient_check(plain, grad(jnp.asarray(u)), u, a.step)
            rows.append({"fitted": list(fit), "point": u.tolist(), **chk})
            print(f"{','.join(fit)} at {np.round(u, 3).tolist()}: cosine {chk['cosine']:.3f}  gradient "
                  f"{np.round(chk['gradient'], 5).tolist()}  differences {np.round(chk['fd'], 5).tolist()}", flush=True)
    with open(os.path.join(a.out, "gradient_check.json"), "w") as f:
        json.dump({"dr": a.dr, "t_end": 0.42, "fd_step": a.step, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
