"""The stability suite: ``python experiments/stability.py [--quick] [--only NAME]``.

Writes ``experiments/results/stability.md`` and ``stability.json``; the same as ``jaxsph stability``.
The code is ``jaxsph.stability``.
"""

import sys

from jaxsph.stability import main

if __name__ == "__main__":
    sys.exit(main())
