"""JAX configuration shared by the package: float64 everywhere (ARCHITECTURE.md)."""

import jax

jax.config.update("jax_enable_x64", True)
