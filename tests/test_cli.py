"""The command line: a tiny run writes a valid summary.json; bad input is a clear error, not a traceback."""

import json
import subprocess
import sys

import pytest

from jaxsph.cli import main


def test_tiny_run_writes_summary(tmp_path, capsys):
    """A tiny dam break through ``main``: exit 0, every summary key, equal-length series that start at the column's
    width at t = 0, and the CSV and PNG files. Catches a summary key renamed or dropped, series of different lengths or
    without the initial frame, or an output file not written."""
    rc = main(["run", "dam-break", "--column", "0.05", "0.1", "--tank", "0.15", "0.12", "--dr", "0.01",
               "--t-end", "0.03", "--out", str(tmp_path), "--quiet"])
    assert rc == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    for key in ["runtime_s", "compile_s", "t", "front", "height_left", "height_gauge", "errors", "particles",
                "cg", "steps", "dr", "kernel", "h_ratio"]:
        assert key in s
    assert len(s["t"]) == len(s["front"]) == len(s["height_left"]) == len(s["height_gauge"]) > 2
    assert abs(s["front"][0] - 0.05) < 1e-12 and s["t"][0] == 0.0
    assert s["front"][-1] >= s["front"][0]
    assert s["runtime_s"] > 0 and s["compile_s"] > 0 and s["steps"] > 0
    for f in ["series.csv", "steps.csv", "front.png", "height.png", "snapshots.png"]:
        assert (tmp_path / f).stat().st_size > 0
    out = capsys.readouterr().out
    assert "run time" in out and "CG iterations" in out


@pytest.mark.parametrize("argv, word", [
    (["run", "koshizuka-oka", "--dr", "-0.004"], "dr"),
    (["run", "koshizuka-oka", "--dr", "0.2"], "dr"),
    (["run", "koshizuka-oka", "--kernel", "nosuchkernel"], "kernel"),
    (["run", "dam-break", "--column", "1.0", "1.0", "--tank", "0.5", "0.5"], "column"),
    (["run", "nosuchscene"], "scene"),
    (["run", "koshizuka-oka", "--h-ratio", "5"], "h_ratio"),
    (["run", "koshizuka-oka", "--t-end", "0"], "t_end"),
    (["run", "cruchaga", "--gate-speed", "-1"], "gate_speed"),
])
def test_bad_input_is_a_named_error(argv, word, capsys, tmp_path):
    """Each bad input returns 2 with a message naming the option. Catches an input that is not validated before the run
    (it starts, or fails later with another error) or a message that does not name the option."""
    assert main(argv + ["--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert word in err


def test_help_lists_the_flags():
    """Catches a flag renamed or dropped from ``jaxsph run --help``, or ``python -m jaxsph.cli`` failing to start."""
    out = subprocess.run([sys.executable, "-m", "jaxsph.cli", "run", "--help"], capture_output=True,
                         text=True, check=True).stdout
    for flag in ["--dr", "--kernel", "--h-ratio", "--t-end", "--column", "--tank", "--gate-speed", "--out"]:
        assert flag in out


def test_ppe_source_option_reaches_the_physics():
    """Each ``--ppe-source`` name sets ``Physics.source`` (``paper`` is ``density``) and its relaxation. Catches a name
    mapped to another source, a relaxation that is dropped, or a source added or removed from the option."""
    from jaxsph import dam_break
    from jaxsph.cli import PPE_SOURCES
    from jaxsph.simulate import physics_for

    scene = dam_break(column=(0.05, 0.1), tank=(0.15, 0.12), dr=0.01)
    assert set(PPE_SOURCES) == {"paper", "mixed", "continuity"}
    for name, kw in PPE_SOURCES.items():
        physics = physics_for(scene, **kw)
        assert physics.source == {"paper": "density"}.get(name, name)
        assert physics.relaxation == kw.get("relaxation")


def test_surface_option_and_the_scene_model_reach_the_summary(tmp_path, capsys):
    """``--surface``/``--ppe-source`` default to the scene's model, and summary.json names what ran. Catches a
    ``--surface`` name mapped to other ``Physics`` options, the hydrostatic scene's model not used when no option is
    given, or a summary that names something other than what ran."""
    from jaxsph import dam_break
    from jaxsph.cli import SURFACES
    from jaxsph.simulate import physics_for

    scene = dam_break(column=(0.05, 0.1), tank=(0.15, 0.12), dr=0.01)
    for name, kw in SURFACES.items():
        physics = physics_for(scene, **kw)
        assert (physics.surface_gradient, physics.dry_walls) == (kw["surface_gradient"], kw["dry_walls"])
    assert main(["run", "hydrostatic", "--column", "0.1", "0.1", "--dr", "0.02", "--t-end", "0.02",
                 "--out", str(tmp_path), "--quiet"]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert (s["ppe_source"], s["surface"], s["tension"]) == ("continuity", "consistent", False)
    assert main(["run", "hydrostatic", "--column", "0.1", "0.1", "--dr", "0.02", "--t-end", "0.02",
                 "--ppe-source", "paper", "--surface", "paper", "--out", str(tmp_path), "--quiet"]) == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert (s["ppe_source"], s["surface"]) == ("paper", "paper")
    assert "PPE source paper, surface paper" in capsys.readouterr().out
