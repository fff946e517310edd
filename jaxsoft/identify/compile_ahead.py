"""Compile jitted functions in background threads while the caller works on.

XLA compiles without holding the GIL, so on a multi-core CPU a fit's programs (the
Jacobian, the fastest-mode probe, the open-loop predictions) compile while the
equation-error initializer runs. A later call with arguments of the same shapes and
dtypes finds the executable in JAX's cache.
"""

from __future__ import annotations

import dataclasses
import functools
from concurrent.futures import ThreadPoolExecutor

import jax
import numpy as np

from jaxsoft.identify import gauss_newton, output_error, predict


class CompileAhead:
    """Named background compilations: `submit`, then `wait` before the first real call
    (a call while the compile runs would compile the function a second time). As a
    context manager it drops, on exit, the compilations not started yet."""

    def __init__(self, workers=2):
        self._pool = ThreadPoolExecutor(workers, thread_name_prefix="jaxsoft-compile")
        self._jobs = {}

    def submit(self, name, jitted, *args):
        """Compile `jitted` for `args` (static ones included, as for a call)."""
        if name not in self._jobs:
            self._jobs[name] = self._pool.submit(lambda: jitted.lower(*args).compile())

    def wait(self, name):
        """Block until `name` has compiled. A failed compile is not raised here: the real
        call compiles again and raises the error where it belongs."""
        job = self._jobs.pop(name, None)
        if job is not None:
            job.exception()  # waits for the result, which is JAX's cache entry

    def close(self):
        """Drop the compilations not started yet (running ones finish in the background)."""
        self._pool.shutdown(wait=False, cancel_futures=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def submit_fit_programs(ahead, spread, method, log_params, states, logs, window_s=0.05, initial="fit"):
    """Start compiling, on `ahead`, what a Levenberg-Marquardt fit calls: the Gauss-Newton
    blocks of `spread` (the problem as `gauss_newton.evaluator` calls it; job `"blocks"`)
    and their trial cost (`"cost"`), the probe of `output_error.substeps` (`"probe"`), the
    open loop of `logs` (`"open_loop"`: one program serves logs of every length) and, for
    `initial="fit"`, the fit of their initial states (`"fit_state"`, one program too).
    `log_params` `(P,)` (only its shape and dtype matter) and `states` `(S, 4N)` as placed
    for the later calls."""
    # Host values become shapes only, like the host arrays of the later calls; the problem and
    # the states go as they are, since their arrays' placement is part of the cache key.
    abstract = functools.partial(jax.eval_shape, lambda *x: x)
    on_devices, (log_params,) = dataclasses.replace(spread, n_sub=1), abstract(log_params)
    # In the order the fit needs them: the probe (short) right after the initializer, then the
    # blocks (the longest), then the trial cost; the sub-step count is a runtime value.
    (params,) = abstract(spread.free.unpack(np.zeros(log_params.shape, log_params.dtype), spread.base))
    ahead.submit(
        "probe", output_error._probe, spread.model, params, *abstract(np.zeros(states.shape[-1] // 2))
    )
    ahead.submit("blocks", gauss_newton.normal_equations, on_devices, method, log_params, states, np.int32(1))
    ahead.submit("cost", gauss_newton.data_cost, on_devices, log_params, states, np.int32(1))
    if not logs:
        return
    y0, tau, dt, n_sub = output_error.open_loop_arguments(logs[0], 1, window_s)
    arguments = abstract(y0, *output_error.open_loop_pieces(tau, dt, n_sub)[0])
    ahead.submit("open_loop", output_error.open_loop_chunk, spread.model, params, *arguments)
    if initial == "fit":
        arguments = abstract(*predict.fit_state_arguments(logs[0], np.ones(logs[0].q.shape[1]), 1))
        ahead.submit("fit_state", predict.fit_state, spread.model, params, *arguments)
