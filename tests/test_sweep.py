"""Sweeps over devices: a sweep sharded over two host devices equals the same members run one by one."""

import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph.sweep import sweep

pytestmark = pytest.mark.slow  # integration: runs with `pytest -m slow` (CI runs both)

SCRIPT = textwrap.dedent("""
    import json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp, numpy as np
    from jaxsph.calibrate import objective
    from jaxsph.sweep import sweep
    obj = objective(0.016, 0.02, ("gate_speed", "nu", "kernel_weight"))
    loss = lambda u: obj(u)[0]
    pts = np.array([[0.6, 0.2, 0.5], [0.9, 0.5, 0.1], [0.3, 0.8, 0.9]])
    out = sweep(loss, pts, chunk=1)
    one = [float(jax.jit(loss)(jnp.asarray(p))) for p in pts]
    from functools import partial
    from jaxsph import dam_break
    from jaxsph.batch import run_spacings
    fn = partial(dam_break, column=(0.06, 0.12), tank=(0.2, 0.15), nu=0.0)
    a = run_spacings(fn, [0.01, 0.0125, 0.015], 0.02, dt_out=0.01)
    b = run_spacings(fn, [0.01, 0.0125, 0.015], 0.02, dt_out=0.01, batched=False)
    import dataclasses
    from jaxsph.batch import lattice_grid
    drs = [0.01, 0.0125, 0.015]
    low = dataclasses.replace(lattice_grid([fn(dr=d) for d in drs], 0.02), max_neighbours=12)  # overflows at once
    c = run_spacings(fn, drs, 0.02, dt_out=0.01, grid=low)
    d = run_spacings(fn, drs, 0.02, dt_out=0.01, grid=low, batched=False)
    print(json.dumps({"devices": len(jax.devices()), "sweep": [float(v) for v in out], "one": one,
                      "batched": a.front.tolist(), "sequential": b.front.tolist(),
                      "regrown": c.front.tolist(), "regrown_sequential": d.front.tolist(),
                      "neighbours": [c.grids[0].max_neighbours, d.grids[0].max_neighbours]}))
""")


def test_sweep_over_two_host_devices_equals_the_members_one_by_one():
    """In a process with two CPU devices (``--xla_force_host_platform_device_count=2``): the fit's loss at three
    points by ``sweep`` (two calls of two members, one per device, the last padded) equals each point's loss from its
    own ``jit``, to 1e-12; three spacings batched by ``run_spacings`` (their member axis sharded over both devices,
    padded to four) equal the same members run one after the other, to 1e-9 m, also from a grid whose neighbour
    capacity overflows at once (both grow it alike). Catches members mixed up between devices, the padding member
    returned, a sharded program that computes something else, or a sharded batch that stops at an overflow."""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-2000:]
    import json

    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["devices"] == 2
    np.testing.assert_allclose(r["sweep"], r["one"], rtol=1e-12, atol=0)
    assert np.shape(r["batched"]) == (3, 3)
    np.testing.assert_allclose(r["batched"], r["sequential"], rtol=0, atol=1e-9)
    # a common grid too small from the start: both grow it alike, and the sharded batch still equals the members
    assert r["neighbours"][0] == r["neighbours"][1] > 12
    np.testing.assert_allclose(r["regrown"], r["regrown_sequential"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(r["regrown"], r["batched"], rtol=0, atol=1e-9)


def test_sweep_keeps_the_order_of_a_pytree_of_members():
    """``sweep`` over a dict of arrays returns each member's result in order, the padding left out. Catches a
    padded call that returns extra members or members out of order."""
    xs = {"a": np.arange(5.0), "b": np.arange(5.0) * 10}
    out = sweep(lambda x: x["a"] + x["b"] ** 2, xs, chunk=2)
    np.testing.assert_array_equal(out, np.arange(5.0) + (np.arange(5.0) * 10) ** 2)
    with pytest.raises(ValueError, match="xs:"):
        sweep(lambda x: x, {"a": jnp.zeros(3), "b": jnp.zeros(4)})
