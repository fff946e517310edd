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
