"""Kernels: unit integral over the plane, compact support, analytic gradient = autodiff."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import KERNELS, Kernel


@pytest.mark.parametrize("name", KERNELS)
@pytest.mark.parametrize("h", [0.5, 1.3e-2])
def test_normalised(name, h):
    k = Kernel(name)
    r = np.linspace(0, k.support * h, 20001)
    integrand = 2 * np.pi * r * np.asarray(k.w(jnp.asarray(r), h))
    assert abs(np.trapezoid(integrand, r) - 1.0) < 1e-6


@pytest.mark.parametrize("name", KERNELS)
def test_zero_outside_support(name):
    k, h = Kernel(name), 0.01
    r = jnp.linspace(k.support * h, 3 * k.support * h, 50)
    assert float(jnp.max(jnp.abs(k.w(r, h)))) == 0.0
    assert float(jnp.max(jnp.abs(k.dw(r, h)))) == 0.0
    assert float(k.w(0.999 * k.support * h, h)) > 0.0


@pytest.mark.parametrize("name", KERNELS)
def test_gradient_is_autodiff(name):
    k, h = Kernel(name), 0.012
    r = jnp.linspace(1e-4, k.support * h * 0.999, 401)
    auto = jax.vmap(jax.grad(lambda x: k.w(x, h)))(r)
    np.testing.assert_allclose(k.dw(r, h), auto, rtol=1e-10, atol=1e-10 * float(jnp.max(jnp.abs(auto))))
    # and with respect to h (h is traced): dW/dh by autodiff is finite and matches central differences
    f = lambda hh: k.w(0.7 * k.support * 0.012, hh)
    fd = (f(h * (1 + 1e-6)) - f(h * (1 - 1e-6))) / (2e-6 * h)
    np.testing.assert_allclose(jax.grad(f)(h), fd, rtol=1e-5)


def test_beta_spline_as_printed_is_cubic():
    r = jnp.linspace(0, 0.03, 301)
    np.testing.assert_allclose(Kernel("beta").w(r, 0.012), Kernel("cubic").w(r, 0.012), rtol=1e-13)


def test_unknown_kernel():
    with pytest.raises(ValueError, match="kernel"):
        Kernel("gaussian")
