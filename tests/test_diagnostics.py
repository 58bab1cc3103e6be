"""Diagnostics: front and water level on known particle sets, the error measures, the data files."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import DATASETS, FLUID, errors, front, height_at, koshizuka_oka, load_csv
from jaxsph.particles import WALL


def test_front_and_level_of_the_initial_column():
    s = koshizuka_oka(dr=0.004)
    P = s.particles()
    W, H = s.n_cols[0] * s.dr, s.n_cols[1] * s.dr
    assert abs(float(front(P.pos, P.kind, s.dr)) - W) < 1e-12
    level = float(height_at(P.pos, P.kind, 0.5 * s.dr, s.dr, 0.5))
    assert abs(level - H) <= 0.25 * s.dr + 1e-9  # the sampling step
    assert float(height_at(P.pos, P.kind, 0.3, s.dr, 0.5)) == 0.0  # dry gauge


def test_level_ignores_spray_and_walls():
    dr = 0.01
    g = (np.arange(10) + 0.5) * dr
    pos = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)  # a 0.1 x 0.1 block
    pos = np.concatenate([pos, [[0.05, 0.3]], [[0.05, 0.4], [0.05, 0.41]]])  # a droplet, a wall pair
    kind = np.array([FLUID] * 101 + [WALL, WALL])
    level = float(height_at(jnp.asarray(pos), jnp.asarray(kind), 0.05, dr, 0.5))
    assert abs(level - 0.1) <= 0.25 * dr


def test_error_measures():
    e = errors([1.0, 2.0, 4.0], [1.1, 1.8, 4.0])
    assert e["mre"] == pytest.approx(100 * (0.1 + 0.1 + 0) / 3)
    assert e["rmse"] == pytest.approx(np.sqrt((0.01 + 0.04) / 3))
    assert e["nrmse"] == pytest.approx(100 * np.sqrt((0.01 + 0.04) / 3) / 3.0)
    assert errors([0.0, 1.0], [0.5, 1.0])["mre"] == 0.0  # e = 0 points are left out of the MRE


def test_data_files_load_and_bad_files_are_named(tmp_path):
    for d in DATASETS.values():
        T, V = d.load()
        assert len(T) >= 4 and np.all(np.diff(T) > 0)
    bad = tmp_path / "bad.csv"
    bad.write_text("# c\nT,Z\n0.0,abc\n")
    with pytest.raises(ValueError, match="data file"):
        load_csv(str(bad))
    with pytest.raises(ValueError, match="data file"):
        load_csv(str(tmp_path / "missing.csv"))
