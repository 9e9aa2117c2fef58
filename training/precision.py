"""Floating-point precision switch: float32 by default, float64 for reference runs."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def enable_float64() -> None:
    """Allow float64 arrays. Call before any array is created (jax fixes x64 at first use)."""
    jax.config.update("jax_enable_x64", True)


def model_dtype(float64: bool) -> jnp.dtype:
    """The dtype for a run; asking for float64 without x64 enabled is an error, not a silent f32."""
    if float64:
        if not jax.config.jax_enable_x64:
            raise RuntimeError("float64 requested but jax x64 is off: call enable_float64() first")
        return jnp.dtype(jnp.float64)
    return jnp.dtype(jnp.float32)
