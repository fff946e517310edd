"""Ask XLA's CPU compiler to emit small loops as single kernels.

XLA's CPU thunk runtime dispatches every fused kernel of a loop body separately,
which costs more than the arithmetic of a 3-section arm. Its small-while-loop pass
compiles a whole `lax.scan` into one function instead, but only below a 1 kB
threshold by default. jaxsoft raises the threshold (about 3x faster rollouts on
CPU) when it is imported before JAX starts its backend and `XLA_FLAGS` does not
already set `xla_backend_extra_options`. Set `JAXSOFT_XLA_FLAGS=0` to leave
`XLA_FLAGS` alone. Results are identical either way; only speed changes.
"""

import os
import warnings

OPTION = "xla_cpu_small_while_loop_byte_threshold"
THRESHOLD = 10**9


def enable_small_loop_kernels():
    """Add the option to `XLA_FLAGS` if that can still take effect; returns whether it is set."""
    flags = os.environ.get("XLA_FLAGS", "")
    if OPTION in flags:
        return True
    if os.environ.get("JAXSOFT_XLA_FLAGS", "1") == "0" or "xla_backend_extra_options" in flags:
        return False
    if _backend_started():
        warnings.warn(
            "jaxsoft: JAX's backend started before jaxsoft was imported, so XLA's small-loop "
            f"kernels stay off (rollouts about 3x slower on CPU). Import jaxsoft first, or set "
            f"XLA_FLAGS=--xla_backend_extra_options={OPTION}={THRESHOLD}",
            stacklevel=3,
        )
        return False
    os.environ["XLA_FLAGS"] = f"{flags} --xla_backend_extra_options={OPTION}={THRESHOLD}".strip()
    return True


def _backend_started():
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge._backends)
    except (ImportError, AttributeError):
        return False
