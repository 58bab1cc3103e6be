"""XLA:CPU settings applied when ``jaxsph`` is imported (before jax creates its CPU backend).

jaxlib 0.10 routes reductions such as the ``(n, k)`` neighbour sums into YNNPACK fusions, which on
these small, gather-fed arrays are slower than XLA's own loops: switching them off made a case-1 step
at dr = 0.003 1.4x faster on a 2-core CPU (333 -> 232 ms for 4 steps; ``experiments/benchmark.py``
measures it as the ``ynn`` lever). The flag is only set for the jaxlib versions where it was
measured (an unknown flag aborts XLA), only when ``XLA_FLAGS`` does not mention it already, and not at
all with ``JAXSPH_KEEP_XLA_FLAGS=1``. It has no effect if a jax computation ran before the import.
"""

from __future__ import annotations

import os
from importlib import metadata

YNN_FLAG = "--xla_cpu_experimental_ynn_fusion_type="


def _jaxlib_version() -> tuple[int, ...]:
    try:
        return tuple(int(p) for p in metadata.version("jaxlib").split(".")[:2])
    except (metadata.PackageNotFoundError, ValueError):
        return ()


def configure() -> bool:
    """Disable YNNPACK fusions on XLA:CPU; returns whether the flag was added."""
    flags = os.environ.get("XLA_FLAGS", "")
    if os.environ.get("JAXSPH_KEEP_XLA_FLAGS") == "1" or "ynn_fusion_type" in flags:
        return False
    if not ((0, 10) <= _jaxlib_version() < (0, 11)):
        return False
    os.environ["XLA_FLAGS"] = (flags + " " + YNN_FLAG).strip()
    return True


configure()
