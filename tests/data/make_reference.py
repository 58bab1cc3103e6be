"""Regenerate ``case1_front_dr0.008.csv``, the stored reference of ``tests/test_physics.py``: case 1 at
dr = 0.008 to t = 0.3 s with the default model. Run it only after a deliberate change of the model, and
say in the commit why the front moved."""

from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxsph import koshizuka_oka, simulate  # noqa: E402

if __name__ == "__main__":
    r = simulate(koshizuka_oka(dr=0.008), t_end=0.3, progress=False)
    out = Path(__file__).with_name("case1_front_dr0.008.csv")
    header = "case 1 (koshizuka-oka), dr = 0.008 m, default model, made by tests/data/make_reference.py\nt_s,front_m"
    np.savetxt(out, np.stack([r.t, r.front], axis=1), delimiter=",", header=header, fmt="%.12g")
    print(f"wrote {out}")
