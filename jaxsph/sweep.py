"""Sweeps: one function over many members, spread over every available device with ``jax.sharding``.

``sweep(fn, xs)`` computes ``[fn(x) for x in xs]`` as one compiled program: the members lie on a leading axis
sharded over a one-dimensional mesh ``("members",)`` of the devices, and each device runs its own members one
after another (``lax.map`` inside ``jax.shard_map``). A member therefore costs what it costs alone (no batched
``while_loop`` waiting for the slowest CG, no ``cond`` turned into both branches), and ``d`` devices run a sweep
``d`` times faster. The same code runs on one CPU, on several GPUs, and on several hosts started with
``jax.distributed.initialize`` (every process passes the same ``xs``; the global array is assembled from it).
``Members`` is the building block: ``batch.run_spacings`` keeps its members on the devices from frame to frame.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

__all__ = ["Members", "sweep"]


@dataclasses.dataclass(frozen=True)
class Members:
    """``m`` members on a leading axis padded to ``size``, a multiple of the device count, and sharded over the
    devices (default: ``jax.devices()``)."""

    m: int
    devices: tuple = ()

    def __post_init__(self):
        if self.m < 1:
            raise ValueError(f"members: need at least one, got {self.m}")
        if not self.devices:
            object.__setattr__(self, "devices", tuple(jax.devices()))

    @property
    def size(self) -> int:
        """The padded number of members: ``m`` rounded up to a multiple of the device count."""
        d = len(self.devices)
        return -(-self.m // d) * d

    @property
    def sharding(self) -> NamedSharding:
        """The member axis over a one-dimensional mesh ``("members",)`` of the devices."""
        mesh = jax.make_mesh((len(self.devices),), ("members",), axis_types=(jax.sharding.AxisType.Auto,),
                             devices=self.devices)  # Auto: the compiler propagates the sharding (vmap, shard_map)
        return NamedSharding(mesh, PartitionSpec("members"))

    def put(self, xs):
        """The stacked pytree ``xs`` (leading axis ``m``) padded with its last member and sharded."""
        idx = np.minimum(np.arange(self.size), self.m - 1)
        leaves, tree = jax.tree_util.tree_flatten(xs)
        if any(np.shape(a)[0] != self.m for a in leaves):
            raise ValueError(f"xs: every leaf needs {self.m} members, got {[np.shape(a) for a in leaves]}")
        host = [np.asarray(a)[idx] for a in leaves]
        sharding = self.sharding
        arrays = [jax.make_array_from_callback(a.shape, sharding, lambda i, a=a: a[i]) for a in host]
        return jax.tree_util.tree_unflatten(tree, arrays)

    def map(self, fn):
        """``fn`` (one member's arguments -> its result) over sharded members: a jitted function of stacked
        pytrees in which each device runs its members one after another."""
        spec = self.sharding.spec
        mesh = self.sharding.mesh

        def local(*args):
            return jax.lax.map(lambda a: fn(*a), args)

        return jax.jit(jax.shard_map(local, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False))

    def get(self, ys):
        """The first ``m`` members of the sharded result ``ys``, as numpy, on every host."""
        return jax.tree_util.tree_map(lambda y: _gather(y)[: self.m], ys)


def sweep(fn, xs, devices=None, chunk: int = 8, progress=None):
    """``fn`` over the leading axis of ``xs`` (an array or pytree of arrays with ``m`` members), sharded over
    ``devices`` (default: ``jax.devices()``).

    Args:
        fn: ``x -> y``, traceable, for one member (``x`` a slice of ``xs``).
        xs: the members, stacked along axis 0.
        chunk: members per device in one call (the calls are compiled once; ``progress`` reports after each).
        progress: ``None`` or ``str -> None``.
    Returns: ``fn``'s outputs stacked along axis 0 (``m`` members, numpy).
    """
    leaves, tree = jax.tree_util.tree_flatten(xs)
    m = np.shape(leaves[0])[0] if leaves else 0
    if m == 0 or any(np.shape(a)[0] != m for a in leaves):
        raise ValueError(f"xs: every leaf needs the same number of members (> 0), got {[np.shape(a) for a in leaves]}")
    devices = tuple(jax.devices() if devices is None else devices)
    per_call = len(devices) * chunk
    part = Members(per_call, devices)
    run = part.map(fn)
    outs = []
    for start in range(0, m, per_call):
        idx = np.minimum(np.arange(start, start + per_call), m - 1)  # the last call padded with the last member
        outs.append(part.get(run(part.put(jax.tree_util.tree_map(lambda a: np.asarray(a)[idx], xs)))))
        if progress:
            progress(f"  sweep: {min(start + per_call, m)}/{m} members")
    return jax.tree_util.tree_map(lambda *ys: np.concatenate(ys)[:m], *outs)


def _gather(y) -> np.ndarray:
    """A sharded result on this host: every process gets the whole array."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(y, tiled=True))
    return np.asarray(jax.device_get(y))
