"""jaxsph: differentiable incompressible SPH (ISPH) in JAX."""
