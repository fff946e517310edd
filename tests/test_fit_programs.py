"""The fit's compiled programs: the segment rollout against `simulate`, one program for
any sub-step count, background compiles that later calls reuse, and segments spread over
several devices giving the blocks of one device."""

import dataclasses
import json
import math
import os
import subprocess
import sys
import threading
import time

import jax
import jax.monitoring
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft import PCC, InputTable, Params, simulate
from jaxsoft.identify import gauss_newton, output_error, predict, shared_programs
from jaxsoft.identify.compile_ahead import CompileAhead, submit_fit_programs
from jaxsoft.identify.parameterization import FreeSet
from jaxsoft.identify.problem import Problem
from jaxsoft.identify.segments import make_segments
from jaxsoft.io import Log
from jaxsoft.models.analysis import fastest_mode_and_rate

MODEL = PCC(2)
PARAMS = Params(mass=[0.3, 0.2], kb=[0.5, 0.3], ke=[400.0, 300.0], rest_length=[0.3, 0.25], damping=0.001)
DT = 0.01


def simulated_log(T, seed=0):
    """A simulated log of `T` samples (inputs sampled at the log's rate, 1 % noise on q)."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * DT
    tau = np.stack([5.0 + np.sin(7 * t + rng.uniform(0, 6)), 3.0 + np.sin(5 * t),
                    0.2 * np.sin(9 * t), 0.1 * np.cos(4 * t)], 1)  # fmt: skip
    q0 = jnp.concatenate([PARAMS.rest_length, jnp.array([0.5, 0.3])])
    table = InputTable(jnp.asarray(t), jnp.asarray(tau))
    traj = simulate(MODEL, PARAMS, q0, jnp.zeros(4), table, dt=DT / 10, t1=t[-1], save_every=10)
    assert bool(traj.ok), traj.message()
    q = np.asarray(traj.q) * (1.0 + 0.01 * rng.normal(size=(T, 4)))
    return Log(t, q, tau, None, {}, "simulated")


def segments(n_segments=3, length=6, seed=0):
    """Segments of a simulated log."""
    return make_segments(
        [simulated_log(n_segments * length, seed)], length, [np.full(4, 0.01)], window_s=0.07
    )


def problem_of(seg, free):
    """The `Problem` of `seg` with `free` fields, no priors or bounds."""
    nan = jnp.full(free.size, jnp.nan)
    inf = jnp.full(free.size, jnp.inf)
    return Problem(seg, PARAMS, nan, nan, -inf, inf, model=MODEL, free=free)


@pytest.mark.parametrize("batched", [True, False])
def test_rollout_with_substeps_matches_simulate(batched):
    seg = segments()
    y0, tau, n_sub = seg.y0[0], seg.tau[0], 3
    t = np.arange(tau.shape[0]) * DT
    rollout = jax.jit(output_error.simulated_joints, static_argnums=(0, 6))
    ours, status = rollout(MODEL, PARAMS, y0, tau, seg.dt, n_sub, batched)
    assert int(status.code) == 0
    table = InputTable(jnp.asarray(t), tau, interpolation="linear")
    ref = simulate(MODEL, PARAMS, y0[:4], y0[4:], table, dt=DT / n_sub, t1=t[-1], save_every=n_sub)
    assert ref.q.shape == ours.shape and bool(ref.ok)
    np.testing.assert_allclose(ours, ref.q, rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(ref.q))))


def backend_compiles(name):
    """A list that grows by one entry per XLA compile of a function called `name`."""
    seen = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, _secs, fun_name="", **_: (
            seen.append(fun_name)
            if event == "/jax/core/compile/backend_compile_duration" and name in fun_name
            else None
        )
    )
    return seen


def test_background_compile_serves_every_substep_count():
    seg = segments(seed=1)
    free = FreeSet(("kb", "ke"), 2)
    theta = jnp.log(jnp.concatenate([PARAMS.kb, PARAMS.ke]))
    problem = problem_of(seg, free)
    compiles, cost_compiles = backend_compiles("normal_equations"), backend_compiles("data_cost")
    with CompileAhead() as ahead:
        submit_fit_programs(ahead, problem, "fd", theta, seg.y0, [])
        ahead.wait("blocks")
        ahead.wait("cost")
    assert (len(compiles), len(cost_compiles)) == (1, 1)
    results = [
        gauss_newton.evaluator(problem.with_substeps(n), problem, jnp.asarray, "fd")(theta, seg.y0)
        for n in (1, 2, 4)
    ]
    costs = [gauss_newton.cost_evaluator(problem.with_substeps(n), problem, jnp.asarray)(theta, seg.y0)
             for n in (1, 2, 4)]  # fmt: skip
    # A count that follows the point (`fit.substep_counter`): each point gets its own, same program.
    shifted = theta + 0.1
    follow = lambda log_params: 4 if log_params[0] > theta[0] else 2
    following = gauss_newton.evaluator(problem, problem, jnp.asarray, "fd", follow)
    following_cost = gauss_newton.cost_evaluator(problem, problem, jnp.asarray, follow)
    at_theta, at_shifted = following(theta, seg.y0), following(shifted, seg.y0)
    fixed4 = gauss_newton.evaluator(problem.with_substeps(4), problem, jnp.asarray, "fd")(shifted, seg.y0)
    np.testing.assert_array_equal(np.asarray(at_theta.r), np.asarray(results[1].r))
    np.testing.assert_array_equal(np.asarray(at_shifted.r), np.asarray(fixed4.r))
    assert following_cost(theta, seg.y0) == costs[1]
    assert (len(compiles), len(cost_compiles)) == (1, 1), "a later call, or another n_sub, compiled again"
    # More sub-steps converge: the rollouts differ, but less and less.
    r1, r2, r4 = (np.asarray(r.r) for r in results)
    assert 0 < np.max(np.abs(r4 - r2)) < np.max(np.abs(r2 - r1))
    # The trial cost (forward rollouts only) is the blocks' cost, for every sub-step count.
    np.testing.assert_allclose(costs, [float(r.cost) for r in results], rtol=1e-12)


class StandIn:
    """A stand-in for a jitted function (`lower(*args).compile()`): its compile records its
    name, sets `started`, waits up to 10 s for `release` and raises `error` (each if given)."""

    def __init__(self, name, seen, started=None, release=None, error=None):
        self.name, self.seen, self.started, self.release, self.error = name, seen, started, release, error

    def lower(self, *args):
        return self

    def compile(self):
        self.seen.append(self.name)
        for event, act in ((self.started, "set"), (self.release, "wait")):
            if event is not None:
                getattr(event, act)(*([10.0] if act == "wait" else []))
        if self.error is not None:
            raise self.error


def test_compile_ahead_compiles_each_name_once_two_at_a_time_and_drops_the_rest_on_exit():
    seen, c_started, release = [], threading.Event(), threading.Event()
    with CompileAhead() as ahead:
        ahead.submit("a", StandIn("a", seen, release=release), 1)
        ahead.submit("a", StandIn("a again", seen), 1)  # the name is taken: not compiled
        ahead.submit("b", StandIn("b", seen, error=ValueError("no")), 1)
        ahead.wait("b")  # a failed compile is not raised by wait
        ahead.wait("never submitted")
        assert seen == ["a", "b"]
        ahead.submit("c", StandIn("c", seen, started=c_started, release=release), 1)
        assert c_started.wait(10.0), "c did not run beside a: not two workers"
        ahead.submit("d", StandIn("d", seen), 1)  # no free worker: dropped on exit
        ahead.submit("e", StandIn("e", seen), 1)
        leaving = time.perf_counter()
    assert time.perf_counter() - leaving < 5.0, "the exit waited for the running compiles"
    release.set()
    ahead.wait("a")
    ahead.wait("c")
    time.sleep(0.2)  # a compile not dropped would start now
    assert seen == ["a", "b", "c"]


def signature(args):
    """What JAX's cache keys a call on: each argument's shape, dtype and weak type (a model
    as itself)."""
    return [
        arg
        if isinstance(arg, PCC)
        else jax.tree.map(lambda a: (a.shape, a.dtype, a.weak_type), jax.eval_shape(lambda x: x, arg))
        for arg in args
    ]


def test_the_programs_compiled_ahead_are_those_the_fit_calls_later():
    """`submit_fit_programs` compiles the probe, the open loop (one program for logs of every
    length) and the fit of a log's start for arguments of the shapes and dtypes the later
    calls give them (here with 3 sub-steps and another smoothing window), so these calls
    find them in JAX's cache."""
    log = simulated_log(18, seed=1)  # the log of segments(seed=1): one compile of simulate
    seg, short = segments(seed=1), dataclasses.replace(log, t=log.t[:12], q=log.q[:12], tau=log.tau[:12])
    problem = problem_of(seg, FreeSet(("kb", "ke"), 2))
    theta = jnp.log(jnp.concatenate([PARAMS.kb, PARAMS.ke]))
    submitted = {}
    recorder = type("Recorder", (), {"submit": lambda self, name, *job: submitted.setdefault(name, job)})()
    submit_fit_programs(recorder, problem, "fd", theta, seg.y0, [log, short])
    assert list(submitted) == ["probe", "blocks", "cost", "open_loop", "fit_state"]
    called = {}

    def spy(name):
        def record(*args):
            called[name] = args
            raise StopIteration  # the arguments are all this test needs

        return record

    params, calls = problem.params(theta), {"probe": (output_error, "_probe"),
        "open_loop": (output_error, "open_loop_chunk"), "fit_state": (predict, "fit_state")}  # fmt: skip
    # (a log shorter than the window fits a shorter start: `short`'s fit_state has its own program)
    cases = [("probe", log), ("open_loop", log), ("fit_state", log), ("open_loop", short)]
    for name, which in cases:
        module, attribute = calls[name]
        assert submitted[name][0] is getattr(module, attribute)
        with pytest.MonkeyPatch.context() as patch, pytest.raises(StopIteration):
            patch.setattr(module, attribute, spy(name))
            if name == "probe":
                output_error.substeps_at(MODEL, params, [log.q[3]], DT)
            else:
                initial = "rest" if name == "open_loop" else "fit"
                predict.predict_one(MODEL, params, which, np.full(4, 0.01), 3, initial, window_s=0.07)
        assert signature(submitted[name][1:]) == signature(called[name]), name


def test_one_shared_program_gives_each_free_set_the_blocks_of_its_own_layout():
    """Laid out for three free sets (`shared_programs`), one compiled blocks program and one
    trial cost serve each of them, and give the blocks and cost its own layout gives, in its
    own order: the union's entries a set does not free stay at its fixed values, and the
    padded Jacobian columns are cut."""
    seg = segments(n_segments=2, length=5, seed=3)
    sets = (("kb", "damping"), ("rayleigh", "kb"), ("kb", "rayleigh", "loss_time"))
    programs = shared_programs.SharedPrograms(sets)
    assert programs.union(2).names == ("kb", "damping", "rayleigh", "loss_time")
    assert programs.n_columns(2) == 7  # the largest set's entries: kb 2, rayleigh 1, loss_time 4
    values = {"kb": np.array([0.6, 0.25]), "damping": np.array([0.02, 0.01, 1e-3, 2e-3]),
              "rayleigh": 0.8, "loss_time": np.array([1e-3, 2e-3, 3e-3, 4e-3])}  # fmt: skip
    held = PARAMS.replace(rayleigh=0.3, loss_time=5e-4)  # the values a set that does not free them holds
    y0 = np.asarray(seg.y0) + 1e-3
    problems = {}
    for names in sets:
        free = FreeSet(names, 2)
        problem = dataclasses.replace(problem_of(seg, free), base=held).with_substeps(2)
        problems[names] = problem, free.pack(held.replace(**{name: values[name] for name in names}))
    compiled = gauss_newton.normal_equations._cache_size(), gauss_newton.data_cost._cache_size()
    shared = {}
    for names, (problem, theta) in problems.items():
        spread = shared_programs.lay_out(problem, programs)
        shared[names] = (gauss_newton.evaluator(problem, spread, jnp.asarray, "fd")(theta, y0),
                         gauss_newton.cost_evaluator(problem, spread, jnp.asarray)(theta, y0))  # fmt: skip
    assert gauss_newton.normal_equations._cache_size() - compiled[0] == 1
    assert gauss_newton.data_cost._cache_size() - compiled[1] == 1
    for names, (problem, theta) in problems.items():
        blocks, cost = shared[names]
        size = problem.free.size
        assert blocks.Htt.shape == (size, size) and blocks.Hty.shape[1:] == (size, 8)
        own = gauss_newton.evaluator(problem, problem, jnp.asarray, "fd")(theta, y0)
        assert cost == pytest.approx(float(own.cost), rel=1e-13)
        for key in ("cost", "r", "Htt", "gt", "Hty", "Hyy", "gy"):
            a, b = np.asarray(getattr(blocks, key)), np.asarray(getattr(own, key))
            # residuals to rounding; the forward-difference blocks divide rounding by the 1e-6 step
            tolerance = 1e-12 if key in ("r", "cost") else 1e-9
            assert np.max(np.abs(a - b)) <= tolerance * max(np.max(np.abs(b)), 1.0), (names, key)
    with pytest.raises(ValueError, match="serve the free sets"):
        shared_programs.lay_out(problem_of(seg, FreeSet(("ke",), 2)), programs)


SPREAD_WORKER = """
import json, sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
sys.path.insert(0, {tests!r})
import dataclasses
from test_fit_programs import problem_of, segments
from jaxsoft.identify import gauss_newton
from jaxsoft.identify.parameterization import FreeSet
from jaxsoft.identify.segments import spread_over_devices
seg = segments(n_segments=4, length=5, seed=2)
problem = problem_of(seg, FreeSet(("kb", "ke"), 2)).with_substeps(2)
theta = jnp.log(jnp.concatenate([problem.base.kb, problem.base.ke]))
y0 = np.asarray(seg.y0) + 1e-3
one = gauss_newton.evaluator(problem, problem, jnp.asarray, "fd")(theta, y0)
spread, place = spread_over_devices(seg)
many = gauss_newton.evaluator(problem, dataclasses.replace(problem, segments=spread), place, "fd")(theta, y0)
keys = [f.name for f in dataclasses.fields(one)]
print(json.dumps({{"devices": len(jax.devices()), "padded": int(spread.q.shape[0]),
                   "shards": len(spread.q.sharding.device_set),
                   "diff": {{k: float(np.max(np.abs(np.asarray(getattr(many, k)) - np.asarray(getattr(one, k)))))
                            for k in keys}},
                   "shapes_equal": all(np.shape(getattr(many, k)) == np.shape(getattr(one, k)) for k in keys),
                   "scale": {{k: float(np.max(np.abs(np.asarray(getattr(one, k))))) for k in keys}}}}))
"""


def test_segments_spread_over_three_devices_give_the_same_blocks():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=3", JAX_PLATFORMS="cpu")
    code = SPREAD_WORKER.format(tests=os.path.dirname(__file__))
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert (out["devices"], out["padded"], out["shards"], out["shapes_equal"]) == (3, 6, 3, True)
    # Residuals to rounding; the forward-difference blocks divide rounding by the 1e-6 step.
    for key, diff in out["diff"].items():
        tolerance = 1e-12 if key in ("r", "cost") else 1e-9
        assert diff <= tolerance * max(out["scale"][key], 1.0), (key, diff)


def test_damped_rate_is_the_linearised_dynamics_eigenvalue():
    """`fastest_mode_and_rate` against the Jacobian of the full first-order dynamics at
    rest, held there by the static torque (so M^-1 K, M^-1 D are all that remain)."""
    heavy = PARAMS.replace(damping=[0.5, 0.3, 0.2, 0.05])
    q = jnp.concatenate([PARAMS.rest_length * 1.02, jnp.array([0.5, -0.3])])
    hold = sum(MODEL.potential_forces(heavy, q))
    mode_and_rate = jax.jit(fastest_mode_and_rate, static_argnums=0)
    jacobian = jax.jit(
        jax.jacfwd(lambda y, p: jnp.concatenate([y[4:], MODEL.acceleration(p, y[:4], y[4:], hold)]))
    )
    for params in (PARAMS.replace(damping=0.0), heavy):
        A = jacobian(jnp.concatenate([q, jnp.zeros(4)]), params)
        expected = np.max(np.abs(np.linalg.eigvals(np.asarray(A))))
        omega, rate = mode_and_rate(MODEL, params, q)
        np.testing.assert_allclose(float(rate), expected, rtol=1e-8)
    undamped = mode_and_rate(MODEL, PARAMS.replace(damping=0.0), q)
    np.testing.assert_allclose(float(undamped[1]), float(undamped[0]), rtol=1e-8)
    assert float(rate) > 10 * float(omega)  # the heavy damping dominates


def test_substeps_keep_heavily_damped_rollouts_stable():
    seg = segments(seed=3)
    heavy = PARAMS.replace(damping=[0.5, 0.3, 0.2, 0.05])
    log = type("Log", (), {"t": np.arange(18) * DT, "q": np.asarray(seg.q).reshape(-1, 4), "dt": DT})()
    n_sub, omega = output_error.substeps(MODEL, heavy, [log])
    assert n_sub > 5 * math.ceil(omega * DT / 0.5)  # set by the damping, not by omega
    go = jax.jit(output_error.simulated_joints, static_argnums=(0,))
    stable, status = go(MODEL, heavy, seg.y0[0], seg.tau[0], seg.dt, n_sub)
    assert bool(jnp.all(jnp.isfinite(stable))) and int(status.code) == 0
    unstable, status = go(MODEL, heavy, seg.y0[0], seg.tau[0], seg.dt, math.ceil(omega * DT / 0.5))
    assert not bool(jnp.all(jnp.isfinite(unstable))) and int(status.code) != 0
