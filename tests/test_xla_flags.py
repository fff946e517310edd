"""`JAXSOFT_XLA_FLAGS=1` turns on XLA's small-loop kernels; by default XLA_FLAGS is untouched."""

import os
import subprocess
import sys

from jaxsoft.xla_flags import OPTION

SCRIPT = "import os, jaxsoft; print(os.environ.get('XLA_FLAGS', ''))"


def _flags_after_import(**env):
    environment = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXSOFT_XLA_FLAGS")}
    environment.update(env)
    result = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=environment, capture_output=True, text=True, check=True
    )
    return result.stdout.strip()


def test_default_leaves_xla_flags_alone():
    assert _flags_after_import(XLA_FLAGS="--xla_force_host_platform_device_count=2") == (
        "--xla_force_host_platform_device_count=2"
    )


def test_opt_in_adds_the_small_loop_threshold_and_keeps_other_flags():
    flags = _flags_after_import(JAXSOFT_XLA_FLAGS="1", XLA_FLAGS="--xla_force_host_platform_device_count=2")
    assert "--xla_force_host_platform_device_count=2" in flags and OPTION in flags


def test_import_leaves_scipy_signal_until_a_log_is_smoothed():
    """`import jaxsoft` does not import `scipy.signal` (1.6 s of 4.8 s, `python -X importtime -c
    "import jaxsoft"`, 2026-12-21): only the Savitzky-Golay smoothing needs it."""
    script = (
        "import sys, numpy as np, jaxsoft; before = 'scipy.signal' in sys.modules; "
        "from jaxsoft.identify.smoothing import savgol; savgol(np.zeros((9, 1)), 7, 2); "
        "print(before, 'scipy.signal' in sys.modules)"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert result.stdout.split() == ["False", "True"]


DEVICES = (
    "import os, jax; from jaxsoft.xla_flags import use_one_cpu_device_per_core as split; "
    "first = split(); import jax.numpy as jnp; jnp.zeros(1).block_until_ready(); "
    "print(first, split(), len(jax.devices()), os.cpu_count())"
)


def _devices(**env):
    environment = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXSOFT_XLA_FLAGS")}
    environment.update(env, JAX_PLATFORMS="cpu")
    result = subprocess.run(
        [sys.executable, "-c", DEVICES], env=environment, capture_output=True, text=True, check=True
    )
    return result.stdout.split()


def test_one_cpu_device_per_core_before_the_backend_starts_only():
    """One device per core on a fresh backend; a second call (backend started) changes nothing."""
    first, second, n_devices, n_cores = _devices()
    assert (first, second, n_devices) == (n_cores, "None", n_cores)


def test_one_cpu_device_per_core_keeps_a_users_device_count():
    first, _, n_devices, _ = _devices(XLA_FLAGS="--xla_force_host_platform_device_count=3")
    assert (first, n_devices) == ("None", "3")


CACHE = (
    "import jax; from jaxsoft.cli import use_compilation_cache; use_compilation_cache(); "
    "print(jax.config.jax_compilation_cache_dir)"
)


def test_cli_compilation_cache_folder_and_opt_out(tmp_path):
    """`JAXSOFT_CACHE_DIR` names the persistent cache folder; `off` leaves JAX's default."""
    environment = {k: v for k, v in os.environ.items() if k != "JAXSOFT_CACHE_DIR"}

    def folder(value):
        env = dict(environment, JAXSOFT_CACHE_DIR=value, JAX_PLATFORMS="cpu")
        return subprocess.run(
            [sys.executable, "-c", CACHE], env=env, capture_output=True, text=True, check=True
        ).stdout.strip()

    assert folder(str(tmp_path / "xla")) == str(tmp_path / "xla")
    assert folder("off") in ("None", "")


POOL = (
    "import os, jaxsoft, jax; jax.numpy.zeros(1).block_until_ready(); "
    "names = [open(f'/proc/self/task/{t}/comm').read() for t in os.listdir('/proc/self/task')]; "
    "print(os.environ.get('PJRT_NPROC'), sum(n.startswith('tf_XLAEigen') for n in names))"
)


def _pool(script=POOL, **env):
    environment = {
        k: v
        for k, v in os.environ.items()
        if k not in ("XLA_FLAGS", "JAXSOFT_XLA_FLAGS", "PJRT_NPROC", "NPROC")
    }
    environment = {k: v for k, v in environment.items() if not k.startswith("_JAXSOFT")}
    environment.update(env, JAX_PLATFORMS="cpu")
    result = subprocess.run(
        [sys.executable, "-c", script], env=environment, capture_output=True, text=True, check=True
    )
    return result.stdout.split()


def test_import_gives_xla_one_pool_thread_unless_the_user_chose():
    """One thread in XLA's CPU pool by default (issue 14); a user's PJRT_NPROC or XLA_FLAGS is kept."""
    assert _pool() == ["1", "1"]
    assert _pool(PJRT_NPROC="2") == ["2", "2"]
    assert _pool(XLA_FLAGS="--xla_cpu_multi_thread_eigen=true")[0] == "None"


def test_one_device_per_core_keeps_the_default_pool():
    script = POOL.replace(
        "import os, jaxsoft, jax;",
        "import os, jaxsoft, jax; jaxsoft.xla_flags.use_one_cpu_device_per_core();",
    )
    assert _pool(script)[0] == "None"
    assert int(_pool(script)[1]) == os.cpu_count()
