"""Diagnostics: front and water level on known particle sets, the error measures, the data files."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import DATASETS, FLUID, errors, front, height_at, koshizuka_oka, load_csv
from jaxsph.particles import WALL


def test_front_and_level_of_the_initial_column():
    """Catches a front without the half spacing or over non-fluid particles, a level at the top particles' centres
    (half a spacing low) or at another fraction than 1/2, or a gauge beyond the column that is not dry."""
    s = koshizuka_oka(dr=0.004)
    P = s.particles()
    W, H = s.column
    dx = s.fluid_spacing[0]  # the front is max x + dr / 2; the lattice's last column ends at W, dx / 2 outside it
    assert abs(float(front(P.pos, P.kind, s.dr)) - W) <= 0.5 * abs(s.dr - dx) + 1e-12
    level = float(height_at(P.pos, P.kind, 0.5 * s.dr, s.dr, 0.5))
    assert abs(level - H) <= 0.25 * s.dr + 1e-9  # the sampling step
    assert float(height_at(P.pos, P.kind, 0.3, s.dr, 0.5)) == 0.0  # dry gauge


def test_level_ignores_spray_and_walls():
    """A 0.1 m block with a droplet and a close pair of wall particles above it on the line. Catches a level that counts
    wall particles (the pair reaches c = 0.65) or a threshold well below 1/2 (the droplet: 0.44)."""
    dr = 0.01
    g = (np.arange(10) + 0.5) * dr
    pos = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)  # a 0.1 x 0.1 block
    pos = np.concatenate([pos, [[0.05, 0.3]], [[0.05, 0.4], [0.05, 0.41]]])  # a droplet, a wall pair
    kind = np.array([FLUID] * 101 + [WALL, WALL])
    level = float(height_at(jnp.asarray(pos), jnp.asarray(kind), 0.05, dr, 0.5))
    assert abs(level - 0.1) <= 0.25 * dr


def test_error_measures():
    """Eqs. (20)-(21) on hand-computed points. Catches an MRE not in percent, an RMSE without the root, an NRMSE over
    another span than the data's max - min, or e = 0 points kept in the MRE (a division by zero)."""
    e = errors([1.0, 2.0, 4.0], [1.1, 1.8, 4.0])
    assert e["mre"] == pytest.approx(100 * (0.1 + 0.1 + 0) / 3)
    assert e["rmse"] == pytest.approx(np.sqrt((0.01 + 0.04) / 3))
    assert e["nrmse"] == pytest.approx(100 * np.sqrt((0.01 + 0.04) / 3) / 3.0)
    assert errors([0.0, 1.0], [0.5, 1.0])["mre"] == 0.0  # e = 0 points are left out of the MRE


def test_data_files_load_and_bad_files_are_named(tmp_path):
    """Catches a packaged data file missing, short or with times out of order (a front or height series), and a
    malformed or missing file that raises something other than a ``ValueError`` naming the data file. A pressure
    record is points along a digitised curve (not sorted in T): it only has to lie in its time span."""
    for d in DATASETS.values():
        T, V = d.load()
        assert len(T) >= 4
        if d.quantity == "pressure":
            assert 0 < T.min() < T.max() < 10 and np.all(np.isfinite(V))
        else:
            assert np.all(np.diff(T) > 0)
    bad = tmp_path / "bad.csv"
    bad.write_text("# c\nT,Z\n0.0,abc\n")
    with pytest.raises(ValueError, match="data file"):
        load_csv(str(bad))
    with pytest.raises(ValueError, match="data file"):
        load_csv(str(tmp_path / "missing.csv"))


@pytest.mark.parametrize("key, T, t, x, value", [
    # T = t sqrt(2 g / W), Z = x / W (W = 0.146 m): 1 / sqrt(2 * 9.81 / 0.146) = 0.0862635 s
    ("ko1996_front_pysph", 1.0, 0.0862635, 0.292, 2.0),
    ("ko1996_mps_front", 1.0, 0.0862635, 0.292, 2.0),
    # T = t sqrt(g / H), Z = (x - W) / H (H = 0.292 m): 1 / sqrt(9.81 / 0.292) = 0.1725269 s
    ("ko1996_front_lobovsky", 1.0, 0.1725269, 0.438, 1.0),
    # T = t sqrt(2 g / W), H = h / (2 W)
    ("ko1996_height", 2.0, 0.1725269, 0.146, 0.5),
    # case 2: T in s, Z = x / 0.114; the BCYNUAA file in metres
    ("cruchaga2007_front", 0.25, 0.25, 0.228, 2.0),
    ("cruchaga2007_front_bcynuaa", 0.25, 0.25, 0.228, 0.228),
])
def test_data_normalisation_by_hand(key, T, t, x, value):
    """Each data file's time and value units against a hand-computed point (case 1: W = 0.146 m,
    H = 0.292 m; case 2: 0.114 m). Catches a normalisation with the wrong length, a missing factor 2
    under the root or a wrong offset: each would compare the simulation with the data at other times."""
    d = DATASETS[key]
    W, H = (0.146, 0.292) if d.scene == "koshizuka-oka" else (0.114, 0.114)
    assert d.to_time(T, W, H) == pytest.approx(t, rel=1e-6)
    assert d.normalise(x, W, H) == pytest.approx(value, rel=1e-12)


def test_errors_use_only_the_measured_points_after_t0():
    """``compare`` leaves out a data point at t = 0 (the initial condition, equal to the simulation's by
    construction) and points after the run's end. Catches an error diluted by the free t = 0 point: here the
    series is exact at t = 0 and 10 % high after it, so the MRE must be exactly 10 %, not 8 % or 6.7 %."""
    from jaxsph import compare

    d = DATASETS["cruchaga2007_front_bcynuaa"]
    T, V = d.load()
    assert T[0] == 0.0
    t = np.asarray(T, float)
    series = np.where(t > 0, 1.1 * V, V)
    e = compare(d, t, series, (0.114, 0.114))
    assert e["n_points"] == len(T) - 1
    assert e["mre"] == pytest.approx(10.0, rel=1e-9)
    short = compare(d, t[:3], series[:3], (0.114, 0.114))
    assert short["n_points"] == 2
