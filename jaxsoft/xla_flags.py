"""XLA CPU settings made before JAX starts its backend: the thread pool, small-loop kernels, devices.

By default (`use_one_pool_thread`, at `import jaxsoft`) XLA's CPU thread pool gets one
thread, unless the user sets `PJRT_NPROC`, `NPROC` or `XLA_FLAGS`: the kernels of one
rollout are too small to share across cores, and handing them between threads made a
single trajectory 1.5x slower on two cores than pinned to one (issue 14). Splitting the
CPU into one device per core (`use_one_cpu_device_per_core`, for batches) gives the
pool back its default size.

Opt-in: ask XLA's CPU compiler to emit small loops as single kernels.

XLA's CPU thunk runtime dispatches every fused kernel of a loop body separately,
which costs more than the arithmetic of a 3-section arm. Its small-while-loop pass
compiles a whole `lax.scan` into one function instead, but only below a 1 kB
threshold by default. With `JAXSOFT_XLA_FLAGS=1` in the environment, jaxsoft raises
the threshold when it is imported before JAX starts its backend (and `XLA_FLAGS`
does not already set `xla_backend_extra_options`). Measured on the 2-core CPU
(PCC, 3 sections, float64): forward RK4 about 3x faster, but compilation about 8x
slower (forward 26 s instead of 3.5 s, reverse mode 216 s instead of 25 s), so it
pays only for long runs of one compiled rollout. Results are identical either way.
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
    if os.environ.get("JAXSOFT_XLA_FLAGS", "0") != "1" or "xla_backend_extra_options" in flags:
        return False
    if _backend_started():
        warnings.warn(
            "jaxsoft: JAX's backend started before jaxsoft was imported, so JAXSOFT_XLA_FLAGS=1 "
            f"cannot take effect. Import jaxsoft first, or set "
            f"XLA_FLAGS=--xla_backend_extra_options={OPTION}={THRESHOLD}",
            stacklevel=3,
        )
        return False
    os.environ["XLA_FLAGS"] = f"{flags} --xla_backend_extra_options={OPTION}={THRESHOLD}".strip()
    return True


POOL_SIZE = "PJRT_NPROC"  # read by XLA's CPU client when the backend starts (also `NPROC`)
_POOL_SET_HERE = "_JAXSOFT_SET_PJRT_NPROC"  # marks a pool size jaxsoft chose, not the user


def use_one_pool_thread():
    """Give XLA's CPU thread pool one thread (`PJRT_NPROC=1`) where that can still take effect
    and the user chose nothing: `PJRT_NPROC`, `NPROC` and `XLA_FLAGS` unset, backend not
    started. Returns whether the pool has one thread by jaxsoft's choice."""
    if os.environ.get(_POOL_SET_HERE) == "1" and os.environ.get(POOL_SIZE) == "1":
        return True
    if any(os.environ.get(name) for name in (POOL_SIZE, "NPROC", "XLA_FLAGS")) or _backend_started():
        return False
    os.environ[POOL_SIZE] = "1"
    os.environ[_POOL_SET_HERE] = "1"
    return True


def _default_pool_size():
    """Undo `use_one_pool_thread` (batches over several devices keep XLA's default pool)."""
    if os.environ.pop(_POOL_SET_HERE, None) == "1" and os.environ.get(POOL_SIZE) == "1":
        del os.environ[POOL_SIZE]


DEVICE_COUNT = "xla_force_host_platform_device_count"


def use_one_cpu_device_per_core():
    """Split the host CPU into one JAX device per core (`XLA_FLAGS=--xla_force_host_platform_device_count=N`), so
    that sharded batches (`jaxsoft montecarlo`) run one shard per core: 1.5x the
    rollout-steps/s of a single CPU device on the 2-core machine (506k against 342k,
    `benchmarks/results/montecarlo_devices_{2,1}.json`; XLA runs the small kernels of
    one device mostly on one core). Only where it can still take effect: the
    backend not started and `XLA_FLAGS` naming no device count; the thread pool then keeps
    XLA's default size (see `use_one_pool_thread`). Returns the count in effect (None if unknown)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if DEVICE_COUNT in flags or _backend_started():
        return None
    _default_pool_size()
    count = os.cpu_count() or 1
    os.environ["XLA_FLAGS"] = f"{flags} --{DEVICE_COUNT}={count}".strip()
    return count


def _backend_started():
    try:
        from jax._src import xla_bridge

        return bool(xla_bridge._backends)
    except (ImportError, AttributeError):
        return False
