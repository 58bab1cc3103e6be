"""Try every bad input and fault on the command line and write the table of what happens (``docs/faults.md``).

    python experiments/faults.py            # about 3 minutes on 2 cores

Each case runs ``jaxsph run ...`` (or a short Python snippet, for faults that need a patched writer or the
Python API) in a subprocess in a fresh temporary directory and records the exit status, the message (the
last line on stderr) and how long it took.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "docs", "faults.md")
SMALL = ["dam-break", "--column", "0.05", "0.1", "--tank", "0.15", "0.12", "--dr", "0.01"]
NUMERIC = {"--dr": ["nan"], "--h-ratio": ["nan"], "--t-end": ["nan"], "--dt-out": ["nan"], "--column": ["0.1", "nan"],
           "--tank": ["0.3", "nan"], "--gate-speed": ["nan"], "--nu": ["nan"], "--cfl": ["nan"]}



def _with(flag, values):
    """A run that sets ``flag`` to ``values``: the case-1 preset, or a small dam break for the geometry flags."""
    if flag == "--column":
        return ["dam-break", "--tank", "0.15", "0.12", "--dr", "0.01", flag, *values]
    if flag == "--tank":
        return ["dam-break", "--column", "0.05", "0.1", "--dr", "0.01", flag, *values]
    return ["koshizuka-oka", flag, *values]


#: (what, argv of ``jaxsph run``)
CLI_CASES = [
    ("output directory that cannot be created", ["koshizuka-oka", "--out", "/proc/nope"]),
    ("17 million particles", ["koshizuka-oka", "--dr", "0.00005"]),
    ("a gate lifted for 1e9 s", ["cruchaga", "--t-end", "1e9"]),
    ("a column of width 0", ["dam-break", "--column", "0", "0.1", "--tank", "0.5", "0.3"]),
    ("a column wider than the tank", ["dam-break", "--column", "1.0", "0.2", "--tank", "0.5", "0.5"]),
    ("a column taller than the tank", ["dam-break", "--column", "0.2", "1.0", "--tank", "0.5", "0.5"]),
    ("a negative tank height", ["dam-break", "--column", "0.1", "0.1", "--tank", "0.5", "-1"]),
    ("geometry flags on a laboratory preset", ["koshizuka-oka", "--column", "0.1", "0.1"]),
    ("--tank on the hydrostatic scene", ["hydrostatic", "--tank", "1", "1"]),
    ("an unknown scene", ["nosuchscene"]),
    ("an unknown kernel", ["koshizuka-oka", "--kernel", "nosuchkernel"]),
    ("a negative spacing", ["koshizuka-oka", "--dr", "-0.004"]),
    ("a spacing larger than a quarter of the column", ["koshizuka-oka", "--dr", "0.2"]),
    ("h/dr out of range", ["koshizuka-oka", "--h-ratio", "25"]),
    ("a negative end time", ["koshizuka-oka", "--t-end", "-1"]),
    ("an output interval longer than the run", ["koshizuka-oka", "--t-end", "0.01", "--dt-out", "0.02"]),
    ("a negative gate speed", ["cruchaga", "--gate-speed", "-1"]),
    ("a negative viscosity", ["koshizuka-oka", "--nu", "-1"]),
    ("a Courant number out of range", ["koshizuka-oka", "--cfl", "0.9"]),
    ("a spacing that is not a number", ["koshizuka-oka", "--dr", "abc"]),
    ("an unknown PPE source", ["koshizuka-oka", "--ppe-source", "magic"]),
    ("an unknown wall pressure", ["koshizuka-oka", "--wall-pressure", "magic"]),
    ("an unknown free-surface flag", ["koshizuka-oka", "--surface-flag", "magic"]),
] + [(f"{flag} {bad}", _with(flag, values[:-1] + [bad])) for bad in ("nan", "inf") for flag, values in NUMERIC.items()
] + [
    ("an end time shorter than the default output interval (runs)", SMALL + ["--t-end", "0.001"]),
]

#: (what, Python snippet run with ``python -c``)
PY_CASES = [
    ("a full disk at the end of the run (writer raising ENOSPC into --out)", """
import errno, sys, jaxsph.cli as cli
real = cli._write_files
def full(out, r, s):
    if out == 'OUT':
        raise OSError(errno.ENOSPC, 'No space left on device')
    real(out, r, s)
cli._write_files = full
sys.exit(cli.main(['run'] + SMALL + ['--t-end', '0.01', '--out', 'OUT', '--quiet']))
"""),
    ("a corrupt data file (a non-numeric row)", """
import sys, jaxsph.cli as cli, jaxsph.diagnostics as d
open('OUT.csv', 'w').write('# source\\nT,Z\\n0,1\\n0.5,abc\\n')
real = d.load_csv
d.load_csv = lambda name: real('OUT.csv')
rc = cli.main(['run', 'koshizuka-oka', '--t-end', '0.02', '--out', 'OUT', '--quiet'])
print('summary errors:', __import__('json').load(open('OUT/summary.json'))['errors'][0]['error'], file=sys.stderr)
sys.exit(rc)
"""),
    ("a neighbour capacity that keeps overflowing (Python API, max_regrow=0)", """
import jax; jax.config.update('jax_enable_x64', True)
from jaxsph import dam_break, make_grid, simulate
s = dam_break(column=(0.05, 0.1), tank=(0.15, 0.12), dr=0.01)
g = s.grid()
tight = make_grid(g.origin, (g.origin[0] + g.cell * g.shape[0], g.origin[1] + g.cell * g.shape[1]), g.cell, s.dr,
                  max_neighbours=4)
simulate(s, t_end=0.01, progress=False, grid=tight, max_regrow=0)
"""),
    ("non-finite values in the run (Python API, h_ratio = NaN)", """
from jaxsph import Params, dam_break, simulate
simulate(dam_break(column=(0.05, 0.1), tank=(0.15, 0.12), dr=0.01), Params(float('nan'), 0.0), t_end=0.02,
         progress=False)
"""),
]


def _message(stderr: str) -> str:
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    for ln in reversed(lines):
        if ln.startswith(("error:", "jaxsph: error:", "interrupted:", "summary errors:")) or "Error:" in ln:
            return ln.strip()
    return lines[-1].strip() if lines else ""


def run_cli(argv, timeout=300):
    with tempfile.TemporaryDirectory() as tmp:
        out = [] if "--out" in argv else ["--out", os.path.join(tmp, "run")]
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-m", "jaxsph.cli", "run", *argv, *out], capture_output=True, text=True,
                           timeout=timeout, cwd=tmp)
        return p.returncode, _message(p.stderr) or p.stdout.strip().splitlines()[-1], time.perf_counter() - t0


def run_py(code, timeout=300):
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "run")
        code = f"SMALL = {SMALL!r}\n" + code.replace("OUT", out)
        t0 = time.perf_counter()
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, cwd=tmp)
        return p.returncode, _message(p.stderr), time.perf_counter() - t0


def run_signal(argv, wait_for, after_s=0.0):
    """Start ``jaxsph run argv``, wait for a stderr line containing ``wait_for`` (plus ``after_s``), send SIGINT."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        p = subprocess.Popen([sys.executable, "-m", "jaxsph.cli", "run", *argv, "--out", os.path.join(tmp, "run")],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp)
        seen, first = [], None
        for line in p.stderr:
            seen.append(line)
            first = first or time.perf_counter() - t0
            if wait_for in line:
                break
        time.sleep(after_s)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=300)
        return p.returncode, _message(err), time.perf_counter() - t0, first, seen[0].strip()


def main():
    rows = []
    for what, argv in CLI_CASES:
        rc, msg, s = run_cli(argv)
        rows.append((what, "`jaxsph run " + " ".join(argv) + "`", rc, msg, s))
        print(rows[-1], flush=True)
    for what, code in PY_CASES:
        rc, msg, s = run_py(code)
        rows.append((what, "Python (see `experiments/faults.py`)", rc, msg, s))
        print(rows[-1], flush=True)
    rc, msg, s, first, line = run_signal(["koshizuka-oka", "--dr", "0.003"], "] t = ")
    rows.append(("Ctrl-C during a run", "`jaxsph run koshizuka-oka --dr 0.003`, SIGINT at the first progress line",
                 rc, msg, s))
    rc2, msg2, s2, first2, line2 = run_signal(["koshizuka-oka", "--t-end", "1e9"], "compiling", after_s=8.0)
    rows.append(("an end time of 1e9 s (estimate first, then Ctrl-C after 8 s)", "`jaxsph run koshizuka-oka --t-end 1e9`",
                 rc2, f"first line after {first2:.1f} s: {line2}; then {msg2}", s2))
    with open(OUT, "w") as f:
        f.write("# Bad input and faults: what each one does\n\n"
                "Every case below was run by `python experiments/faults.py`, which writes this file: the exit\n"
                "status (0: ran, 1: the run failed or its results went to a fallback directory, 2: refused before\n"
                "anything was built, 130: stopped by Ctrl-C with its results written), the message (the last line\n"
                "on stderr) and the wall time of the whole command on the 2-core benchmark machine. The tests\n"
                "(`tests/test_cli.py`, `tests/test_faults.py`) cover each class.\n\n"
                f"{len(rows)} cases.\n\n| case | command | exit | message | s |\n|---|---|---|---|---|\n")
        for what, cmd, rc, msg, s in rows:
            f.write(f"| {what} | {cmd} | {rc} | {msg.replace('|', '/')} | {s:.1f} |\n")
    print("wrote", OUT)


if __name__ == "__main__":
    main()
