"""Accuracy tests run in float64 with strict rank promotion (as diffrax and equinox do).

The suite shares XLA's persistent compilation cache with the command line
(`jaxsoft.cli.use_compilation_cache`: `$JAXSOFT_CACHE_DIR`, else `~/.cache/jaxsoft/xla`):
the same program compiled by another test, another xdist worker or a `jaxsoft` subprocess
is read back instead of compiled again. `JAXSOFT_CACHE_DIR=off` compiles everything.
"""

import jax

from jaxsoft.cli import use_compilation_cache

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")
use_compilation_cache()
