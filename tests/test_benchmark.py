"""The benchmark script's quick mode: per-step breakdown and scaling tables are written, the phases add
up, and memory grows linearly with the particle count (no N x N arrays)."""

import json

from jaxsph.cli import main


def test_benchmark_quick_breakdown_and_scaling(tmp_path):
    assert main(["benchmark", "--quick", "--only", "breakdown", "scaling", "--repeats", "1",
                 "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "benchmark.json").read_text())
    b = res["breakdown"]
    for k in ("neighbours_ms", "pairs_density_ms", "ppe_assembly_ms", "cg_ms", "step_ms"):
        assert b[k] > 0, k
    assert b["cg_iterations"] > 0 and b["cg_ms_per_iteration"] > 0
    assert b["coarse_ms"] > 0 and b["coarse_every"] > 1 and b["step_mean_ms"] > b["step_ms"]
    assert b["cg_ms"] < b["step_ms"] * 2  # a phase compiled alone is not wildly off the whole step
    s = res["scaling"]
    n = [r["particles"] for r in s["rows"]]
    assert n == sorted(n) and n[-1] > 2 * n[0]
    assert 0.8 < s["exponent_memory"] < 1.2  # compiled memory linear in N
    assert not any(r["overflow"] for r in s["rows"])
    md = (tmp_path / "benchmark.md").read_text()
    assert "## Scaling" in md and "## One step" in md and "Fitted exponents" in md


def test_largest_step_is_the_enforced_limit():
    from jaxsph.benchmark import LARGEST_CFL
    from jaxsph.simulate import CFL_RANGE

    assert LARGEST_CFL == CFL_RANGE["density"][1]
