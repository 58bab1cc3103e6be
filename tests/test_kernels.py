"""Kernels: unit integral over the plane, compact support, analytic gradient = autodiff."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import KERNELS, Kernel


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("h", [0.5, 1.3e-2])
def test_normalised(name, h):
    """The integral of W over the plane is 1 (to 1e-6 by quadrature): catches a wrong normalisation
    constant (5 % off fails by 5e-2). The masses of eq. (9) would hide it in a run, so only this sees it."""
    k = Kernel(name)
    r = np.linspace(0, k.support * h, 20001)
    integrand = 2 * np.pi * r * np.asarray(k.w(jnp.asarray(r), h))
    assert abs(np.trapezoid(integrand, r) - 1.0) < 1e-6


@pytest.mark.parametrize("name", KERNELS)
def test_zero_outside_support(name):
    """W and W' vanish beyond the support and W does not vanish inside: catches a support radius that
    disagrees with the neighbour search's."""
    k, h = Kernel(name), 0.01
    r = jnp.linspace(k.support * h, 3 * k.support * h, 50)
    assert float(jnp.max(jnp.abs(k.w(r, h)))) == 0.0
    assert float(jnp.max(jnp.abs(k.dw(r, h)))) == 0.0
    assert float(k.w(0.999 * k.support * h, h)) > 0.0


@pytest.mark.parametrize("name", KERNELS)
def test_gradient_is_autodiff(name):
    """The analytic ``dW/dr`` equals autodiff of ``W`` in r, and autodiff of ``W`` in the traced ``h``
    equals the scaling identity ``dW/dh = -(2 W + r dW/dr) / h`` of ``W = alpha / h^2 f(r / h)``.
    Catches a wrong derivative branch or an ``h`` that enters ``W`` other than through ``r / h`` and
    ``1 / h^2`` (both would break the gradients through the rollout)."""
    k, h = Kernel(name), 0.012
    r = jnp.linspace(1e-4, k.support * h * 0.999, 401)
    auto = jax.vmap(jax.grad(lambda x: k.w(x, h)))(r)
    np.testing.assert_allclose(k.dw(r, h), auto, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(auto))))
    dwdh = jax.vmap(jax.grad(lambda hh, x: k.w(x, hh)), in_axes=(None, 0))(h, r)
    exact = -(2 * k.w(r, h) + r * k.dw(r, h)) / h
    np.testing.assert_allclose(dwdh, exact, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(exact))))


def test_beta_spline_as_printed_in_eq_18():
    """Eq. (18) of the paper written out here, ``W = 5 / (14 pi h^2) {4 - 6 q^2 + 3 q^3 (q < 1);
    (2 - q)^3 (1 <= q < 2)}``, against ``Kernel("beta")``. Catches a wrong constant or branch of
    the paper's kernel (it equals the cubic spline of eq. 3; the reproduction relies on that)."""
    h = 0.012
    q = np.linspace(0, 2.2, 441)
    printed = 5 / (14 * np.pi * h**2) * np.where(q < 1, 4 - 6 * q**2 + 3 * q**3, np.clip(2 - q, 0, None) ** 3)
    np.testing.assert_allclose(np.asarray(Kernel("beta").w(jnp.asarray(q * h), h)), printed, rtol=1e-12,
                               atol=1e-12 * printed.max())


def test_unknown_kernel():
    """An unknown kernel name is a ValueError naming the parameter."""
    with pytest.raises(ValueError, match="kernel"):
        Kernel("gaussian")
