"""Reproduce every table and figure of the reference paper: ``python experiments/reproduce_paper.py [--quick]``.

Writes ``experiments/results/`` (Tables 1-5 as CSV and in ``REPORT.md``, convergence orders, figures).
Runs are cached in ``experiments/results/cache/``; a rerun computes only what changed. The same as
``jaxsph reproduce``; the code is ``jaxsph.reproduce``.
"""

import sys

from jaxsph.reproduce import main

if __name__ == "__main__":
    sys.exit(main())
