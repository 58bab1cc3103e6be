"""The performance benchmark: ``python experiments/benchmark.py [--quick] [--repeats N] [--only PART ...]``.

Writes ``experiments/results/benchmark.json`` and ``benchmark.md``; the same as ``jaxsph benchmark``.
The code is ``jaxsph.benchmark``; it runs unchanged on a GPU (jax picks the default backend).
"""

import sys

from jaxsph.cli import main

if __name__ == "__main__":
    sys.exit(main(["benchmark", *sys.argv[1:]]))
