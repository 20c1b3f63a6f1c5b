"""Float64 enforcement.

The closed loop of the paper needs float64: margins to the velocity bounds reach 1e-12
and below (docs/paper-notes.md). Importing :mod:`lbcs_jax` switches JAX to 64-bit mode;
the helpers here make every public entry point fail loudly if that was undone or if a
caller hands in float32 arrays, instead of computing silently in single precision.
"""

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)


def require_x64() -> None:
    """Raise if JAX's 64-bit mode has been switched off after import."""
    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            "lbcs_jax needs float64 but jax_enable_x64 is False; do not disable it "
            "(lbcs_jax turns it on at import: jax.config.update('jax_enable_x64', True))."
        )


def as_f64(a, name: str = "array"):
    """Return ``a`` as a float64 JAX array; refuse lower-precision floating input.

    Args:
        a: array-like. Python floats/ints and float64 arrays are accepted; float32,
            float16 and bfloat16 arrays are refused (a silent upcast would hide that the
            caller's data already lost its digits).
        name: what to call the array in the error message.
    """
    require_x64()
    dtype = getattr(a, "dtype", None)
    if dtype is not None and jnp.issubdtype(dtype, jnp.floating) and jnp.dtype(dtype).itemsize < 8:
        raise TypeError(f"{name} has dtype {dtype}; lbcs_jax computes in float64 only")
    return jnp.asarray(a, dtype=jnp.float64)
