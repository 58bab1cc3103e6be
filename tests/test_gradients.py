"""Gradients through the rollout (float64): AD against central finite differences, for each continuous
parameter, on a short rollout and on a single step; the soft front; vmap over spacings equals the
separate runs."""

from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import FLUID, Params, State, dam_break, make_step
from jaxsph.batch import run_spacings
from jaxsph.calibrate import front_model, smooth_front
from jaxsph.simulate import physics_for

SMALL = dict(column=(0.06, 0.12), tank=(0.2, 0.15), dr=0.01)
BASE = (1.2, 1e-6, 0.3)  # h_ratio, nu, kernel_weight (cubic + wendland blend)


def _fd(f, x, i, eps):
    a, b = list(x), list(x)
    a[i] += eps
    b[i] -= eps
    return (f(*a) - f(*b)) / (2 * eps)


@pytest.fixture(scope="module")
def model():
    scene = dam_break(**SMALL, kernel="cubic+wendland")
    return front_model(scene, t_end=0.06, dt_out=0.01, cfl=0.3, tol=1e-12)  # 7 steps a frame


@pytest.mark.slow
def test_rollout_gradient_matches_finite_differences(model):
    """The soft front after the first frame (7 steps) and after 42 steps (0.06 s): d/d h_ratio, d/d nu,
    d/d kernel_weight within 2 % of central differences (measured at most 2e-5 %). Catches a parameter whose
    derivative is lost along the steps (a ``stop_gradient`` or a non-differentiable path), a wrong custom
    adjoint of the CG solve, or an adjoint that is not finite where the cotangent is zero (the steps after the
    first frame: an adjoint CG started from the forward pressure divides 0 by 0)."""
    assert (len(model.t) - 1) * model.n_sub == 42
    _, info = model(Params(*BASE))
    assert not bool(info["overflow"]) and bool(info["cg_converged"])
    for frame in (1, -1):
        def front(hr, nu, w):
            return model(Params(hr, nu, w))[0][frame]

        f = jax.jit(front)
        grads = jax.jit(jax.grad(front, argnums=(0, 1, 2)))(*BASE)
        for i, eps in enumerate((1e-4, 1e-7, 1e-4)):
            fd = float(_fd(f, BASE, i, eps))
            assert abs(float(grads[i]) - fd) <= 0.02 * abs(fd), (frame, i, float(grads[i]), fd)
            assert fd != 0.0


def test_single_step_gradient_matches_finite_differences():
    """One step from a sheared state (``u_x = 2 y^2`` on the fluid, so that the viscous term and with it
    d/d nu are not zero): the pressure-weighted mean height sum p y / sum p and the fluid's ``sum u_x^2``
    depend on h through the kernel, the masses and the PPE solve, and on nu through eq. (8); AD
    (implicit CG adjoint) against central differences within 1e-4, every derivative non-zero. Catches
    a wrong custom adjoint of the CG solve or a parameter that is cut from the graph."""
    scene = dam_break(**SMALL, kernel="cubic+wendland")
    # the paper's pressure: from rest the default clamp (no tension) zeroes this first step's pressure
    # (the source's free-surface artefact makes the whole solution negative), leaving nothing to compare
    physics = physics_for(scene, tol=1e-13, tension=True)
    grid = scene.grid(0.01, 1.5)
    step = make_step(physics, grid, 5e-4)

    def out(hr, nu, w):
        P = scene.particles(hr, None, None, w)
        shear = jnp.where(P.kind == FLUID, 2.0 * P.pos[:, 1] ** 2, 0.0)
        P = eqx.tree_at(lambda q: q.vel, P, P.vel.at[:, 0].set(shear))
        s, _ = step(State(P, jnp.zeros(())), Params(hr, nu, w))
        p, y = s.particles.p, s.particles.pos[:, 1]
        return jnp.sum(p * y) / jnp.sum(p) + 10.0 * jnp.sum(jnp.where(s.particles.kind == FLUID, s.particles.vel[:, 0] ** 2, 0.0))

    f = jax.jit(out)
    grads = jax.jit(jax.grad(out, argnums=(0, 1, 2)))(*BASE)
    for i, eps in enumerate((1e-5, 1e-8, 1e-5)):
        fd = float(_fd(f, BASE, i, eps))
        assert fd != 0.0 and abs(float(grads[i]) - fd) <= 1e-4 * abs(fd), (i, float(grads[i]), fd)


def test_smooth_front_is_a_soft_maximum():
    """The soft front lies within dr/4 below the hard ``max x + dr/2``, equals it where two particles share the lead and
    ignores walls. Catches a temperature too large (the front pulled back), wall particles counted, or weights that do
    not sum to one."""
    dr = 0.01
    pos = jnp.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.2, 0.01], [0.5, 0.0]])
    kind = jnp.array([FLUID, FLUID, FLUID, FLUID, 1])  # the last one is a wall: ignored
    hard = 0.2 + dr / 2
    soft = float(smooth_front(pos, kind, dr))
    assert hard - 0.25 * dr <= soft <= hard + 1e-12
    assert abs(soft - hard) < 1e-6  # two particles share the lead: the soft front is at the lead
    g = jax.grad(lambda p: smooth_front(p, kind, dr))(pos)
    np.testing.assert_allclose(float(jnp.sum(g[:, 0])), 1.0, rtol=1e-9)  # translation moves it one to one
    assert float(g[4, 0]) == 0.0


def test_vmap_over_spacings_equals_separate_runs():
    """Catches members that interact in the batch, or a vmapped CG whose solution or iteration count differs from the
    separate solve (a loop that changes converged members), and members that do not collapse."""
    fn = partial(dam_break, column=SMALL["column"], tank=SMALL["tank"], nu=0.0)
    drs = [0.01, 0.0125, 0.015]
    a = run_spacings(fn, drs, 0.05, batched=True)
    b = run_spacings(fn, drs, 0.05, batched=False)
    assert a.front.shape == (3, len(a.t))
    np.testing.assert_allclose(a.front, b.front, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.height_left, b.height_left, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.cg_iterations, b.cg_iterations)
    assert np.all(a.front[:, -1] > 1.2 * a.front[:, 0])  # every member collapsed


def test_a_batch_that_overflows_mid_run_regrows_and_equals_the_separate_runs():
    """A common grid whose neighbour capacity holds the lattice at rest but not the collapse (the initial largest
    count) overflows mid-run (measured: at t = 0.065 s): the batch grows it, re-runs the frame and finishes, equal to the same members run one
    after the other (which grow alike, to the same capacities) to 1e-12 m, and to the run that never overflowed to
    1e-9 m. Without the regrow (``max_regrow=0``) the same batch stops. Catches a batch that stops at an overflow,
    keeps the overflowed frame, or grows other capacities than the unbatched run."""
    import dataclasses

    from jaxsph.batch import lattice_grid
    from jaxsph.kernels import Kernel
    from jaxsph.neighbours import build_neighbours

    fn = partial(dam_break, column=SMALL["column"], tank=SMALL["tank"], nu=0.0)
    drs = [0.01, 0.0125]
    scenes = [fn(dr=d) for d in drs]
    g = lattice_grid(scenes, 0.1)
    s = scenes[0]
    P = s.particles(s.h_ratio)
    at_rest = int(jnp.max(build_neighbours(P.pos / s.dr, P.mask, Kernel(s.kernel).support * s.h_ratio, g).count))
    low = dataclasses.replace(g, max_neighbours=at_rest)
    with pytest.raises(RuntimeError, match="overflowing after 0 re-allocations"):
        run_spacings(fn, drs, 0.1, grid=low, max_regrow=0)
    a = run_spacings(fn, drs, 0.1, grid=low)
    b = run_spacings(fn, drs, 0.1, grid=low, batched=False)
    ref = run_spacings(fn, drs, 0.1)
    capacities = lambda r: (r.grids[0].cell_capacity, r.grids[0].max_neighbours, r.grids[0].surface_share)  # noqa: E731
    assert a.grids[0].max_neighbours > at_rest and capacities(a) == capacities(b)
    np.testing.assert_allclose(a.front, b.front, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.front, ref.front, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.height_left, ref.height_left, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_batch_member_equals_a_plain_simulate_run():
    """The finest member of a batched spacing sweep (``run_spacings``: one vmapped rollout with a common
    capacity, grid and time step) follows ``simulate`` of the same scene with the same step and no wall
    guard, frame by frame (measured: identical to 1e-12 m). Catches a batched step that mixes members
    or a member that does not get its own spacing's parameters."""
    from jaxsph import simulate

    fn = partial(dam_break, column=SMALL["column"], tank=SMALL["tank"], nu=0.0)
    a = run_spacings(fn, [0.01, 0.015], 0.05, batched=True)
    r = simulate(fn(dr=0.01), t_end=0.05, progress=False, walls=None, wall="source")
    assert r.dt == pytest.approx(a.dt[0], rel=1e-12)
    np.testing.assert_allclose(a.front[0], r.front, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.height_left[0], r.height_left, rtol=0, atol=1e-9)
    assert a.front[0, -1] > 1.2 * a.front[0, 0]


def test_batches_pair_neighbouring_spacings():
    """``batch_groups`` puts every spacing in exactly one batch of at least two (but for a single spacing), with its
    neighbours in spacing. Catches a batch of one, a member run twice or left out, or far spacings padded together."""
    from jaxsph.batch import batch_groups

    assert batch_groups([0.003, 0.004, 0.006, 0.008]) == [[0, 1], [2, 3]]
    assert batch_groups([0.008, 0.003, 0.006, 0.004, 0.005]) == [[1, 3], [4, 2, 0]]
    assert batch_groups([0.01]) == [[0]]
    for n in range(2, 9):
        groups = batch_groups(list(np.linspace(0.01, 0.002, n)))
        assert min(len(g) for g in groups) >= 2 and sorted(sum(groups, [])) == list(range(n))
