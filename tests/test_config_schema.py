"""Config schemas (`jaxsoft.schema`): every bad value in a simulate, Monte-Carlo or identify
config is a `ConfigError` naming the file and the key, never a traceback; values that relate
are checked together; `--help-config` prints the schema."""

import copy
import math
import re

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxsoft.cli import main
from jaxsoft.commands.identify import check_job_shapes, load_job
from jaxsoft.commands.simulate import load_config
from jaxsoft.io import Log
from jaxsoft.mc import config as mc_config
from jaxsoft.schema import ConfigError


def toml(value):
    """A TOML literal for a Python value (tests only: numbers, strings, booleans, lists, tables)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return (
            "nan"
            if math.isnan(value)
            else ("inf" if value > 0 else "-inf")
            if math.isinf(value)
            else repr(value)
        )
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(toml(v) for v in value) + "]"
    return "{ " + ", ".join(f"{k} = {toml(v)}" for k, v in value.items()) + " }"


def dump(config):
    """TOML text of a dict: top-level scalars, then one [table] per dict (nested dicts inline,
    lists of dicts as [[table.key]] arrays)."""
    lines = [f"{k} = {toml(v)}" for k, v in config.items() if not isinstance(v, dict)]
    for name, table in config.items():
        if isinstance(table, dict):
            lines.append(f"[{name}]")
            arrays = {
                k: v
                for k, v in table.items()
                if isinstance(v, list) and v and all(isinstance(e, dict) for e in v)
            }
            lines += [f"{k} = {toml(v)}" for k, v in table.items() if k not in arrays]
            for key, entries in arrays.items():
                for entry in entries:
                    lines += [f"[[{name}.{key}]]"] + [f"{k} = {toml(v)}" for k, v in entry.items()]
    return "\n".join(lines) + "\n"


SIMULATE = {
    "model": {"kind": "pcc", "n_sections": 1},
    "params": {"mass": 1.0, "kb": 0.2, "ke": 500.0, "rest_length": 0.5, "damping": [1.0, 0.01]},
    "initial": {"q0": [0.5, 0.3], "qd0": 0.0},
    "inputs": {
        "kind": "signals",
        "signals": [
            {"type": "sinusoid", "joint": "kappa1", "amplitude": 0.02, "period": 0.5},
            {"type": "multisine", "joint": 1, "amplitudes": [1.0, 2.0], "frequencies": [1.0, 3.0]},
        ],
    },
    "run": {"dt": 1e-3, "t1": 0.2, "save_every": 10, "solver": "rk4", "dtype": "float64"},
}
MONTECARLO = {
    "model": {"kind": "pcc", "n_sections": 1},
    "params": {"mass": [0.1], "kb": [0.05], "ke": [50.0], "rest_length": [0.3], "damping": 0.1},
    "distributions": {
        "kb": {"dist": "lognormal", "sigma": 0.2},
        "ke": {"dist": "uniform", "low": 40.0, "high": 60.0},
        "damping": {"dist": "normal", "std": [0.01, 0.001]},
    },
    "initial": {"q0": [0.3, 0.5], "q0_dist": {"dist": "normal", "std": [0.0, 0.2]}},
    "inputs": {"kind": "sinusoid", "joint": 2, "period": 0.02, "amplitude": 0.01},
    "run": {"n_samples": 24, "dt": 1e-3, "t1": 0.02, "save_every": 2, "batch_size": 8, "chunk_size": 8,
            "quantiles": [0.1, 0.5, 0.9], "seed": 0, "n_bins": 64, "store_trajectories": False},
    "plots": {"histograms": ["kappa1", "tip_z"]},
}  # fmt: skip
IDENTIFY = {
    "description": "a job",
    "model": "PCC",
    "free": ["kb", "ke"],
    "fixed": {"rest_length": 0.35},
    "init": {"damping": [1.0, 0.05]},
    "bounds": {"kb": [1e-3, 1e3], "ke": [1.0, [1e7]]},
    "priors": {"kb": [2.0, 1.0]},
    "fit": {"segment_s": 0.5, "free_states": True, "holdout": 0.2, "max_iter": 5, "ftol": 1e-6,
            "jacobian": "fd", "omega_dt": 0.5, "window_s": 0.05, "open_loop": True},
}  # fmt: skip


@pytest.fixture(autouse=True)
def keep_x64():
    """`dtype = "float32"` in a simulate config turns x64 off process-wide: restore it."""
    yield
    jax.config.update("jax_enable_x64", True)


def leaves(config, prefix=()):
    """Paths to every value of a config (through tables and lists of tables)."""
    for key, value in config.items():
        if isinstance(value, dict):
            yield from leaves(value, prefix + (key,))
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            for i, entry in enumerate(value):
                yield from leaves(entry, prefix + (key, i))
        else:
            yield prefix + (key,)


def replaced(config, path, value):
    config = copy.deepcopy(config)
    target = config
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return config


toml_values = st.recursive(
    st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from([0, 1, -1, 0.0, 2.5, 1e-9, 1e9, "", "pcc", "kb", "0.5", "float32", "normal"])
    | st.text("abcdkpz01._", max_size=6),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.sampled_from(["dist", "std", "a"]), children)
    ),
    max_leaves=8,
)


def load_identify(path):
    job = load_job(path)
    t = np.arange(50) * 0.02
    log = Log(t=t, q=np.ones((50, 2)), tau=np.zeros((50, 2)), qd=None, meta={}, source="log.csv")
    return check_job_shapes(job, [log], path)


# A simulate job with an [experiment] (jaxsoft.planning): markers, a pose, a tendon and a chamber.
EXPERIMENT = {key: value for key, value in SIMULATE.items() if key != "inputs"} | {
    "model": {"kind": "pcc", "n_sections": 2},
    "params": {"mass": 1.0, "kb": 0.2, "ke": 500.0, "rest_length": 0.5, "damping": 1.0},
    "initial": {"qd0": 0.0},
    "experiment": {
        "name": "arm",
        "description": "a plan",
        "section_lengths_m": [0.5, 0.5],
        "observation_rate_hz": 50.0,
        "marker_noise_m": 1e-3,
        "angle_noise_rad": 1e-3,
        "seed": 1,
        "input_rate_hz": 100.0,
        "channels_in_sidecar": False,
        "calibration": {"base_m": [0.0, 0.1], "angle_rad": 0.1, "delay_s": 0.01},
        "markers": [{"arc_length_m": 0.4, "offset_m": [0.0, 0.01]}, {"section": 2, "fraction": 1.0}],
        "pose": {"section": 2, "fraction": 0.5, "name": "mid"},
        "inputs": [
            {
                "unit": "N",
                "actuator": {"kind": "tendon", "offset_m": 0.02, "last_section": 2},
                "gain": 0.9,
                "offset": 0.0,
                "lag_s": 0.02,
                "min": 0.0,
                "max": 50.0,
                "signals": [{"type": "sinusoid", "amplitude": 2.0, "period": 0.1, "offset": 5.0}],
            },
            {
                "unit": "kPa",
                "actuator": {"kind": "chamber", "offset_m": -0.01, "area_m2": 1e-4, "sections": [1, 2]},
                "signals": [{"type": "multisine", "amplitudes": [1.0, 2.0], "frequencies": [1.0, 3.0]}],
            },
        ],
    },
}
LOADERS = {"simulate": (SIMULATE, load_config), "montecarlo": (MONTECARLO, mc_config.load),
           "identify": (IDENTIFY, load_identify), "simulate_experiment": (EXPERIMENT, load_config)}  # fmt: skip


@pytest.mark.parametrize("command", sorted(LOADERS))
def test_the_valid_configs_load(tmp_path, command):
    config, load = LOADERS[command]
    path = tmp_path / "c.toml"
    path.write_text(dump(config))
    load(path)


@pytest.mark.parametrize("command", sorted(LOADERS))
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_value_is_accepted_or_a_clear_error_naming_the_key(tmp_path, command, data):
    """Replace one value of a valid config by any TOML value: it loads, or the error is a
    ConfigError naming the file and the key (no other exception, no traceback)."""
    config, load = LOADERS[command]
    # n_sections changes the shape of every vector: tested on its own below.
    path = data.draw(st.sampled_from(sorted((p for p in leaves(config) if p[-1] != "n_sections"), key=str)))
    value = data.draw(toml_values)
    file = tmp_path / "c.toml"
    file.write_text(dump(replaced(config, path, value)))
    try:
        load(file)
    except ConfigError as error:
        message = str(error)
        assert message.startswith(f"{file}: "), message
        # The key itself, or (a tag such as kind = ... changed the table's layout) its table's keys.
        table = [key for key in path[:-1] if isinstance(key, str)][-1:]
        table_keys = re.search(r"unknown keys|missing", message) and table and table[0] in message
        assert re.search(rf"\b{path[-1]}\b", message) or table_keys, (path, value, message)


@pytest.mark.parametrize("command", sorted(LOADERS))
def test_unknown_keys_stay_errors(tmp_path, command):
    config, load = LOADERS[command]
    for path in sorted(leaves(config), key=str)[::3]:
        file = tmp_path / "c.toml"
        file.write_text(dump(replaced(config, path[:-1] + ("colour",), 1.0)))
        with pytest.raises(ConfigError, match=r"unknown keys \['colour'\]"):
            load(file)


def write_and_load(tmp_path, config, load):
    path = tmp_path / "c.toml"
    path.write_text(dump(config))
    return load(path)


@pytest.mark.parametrize(
    "command, path, value, message",
    [
        # The examples: wrong types and silently accepted values.
        (
            "identify",
            ("fit", "segment_s"),
            "0.5",
            r"\[fit\] segment_s must be a positive number \(s\), got a string",
        ),
        ("identify", ("fit", "max_iter"), 2.5, r"\[fit\] max_iter must be a positive integer, got 2.5"),
        ("identify", ("fit", "segment_s"), -0.5, r"segment_s must be a positive number"),
        (
            "identify",
            ("fit", "segment_s"),
            0.01,
            r"segment_s = 0.01 s must be longer than a log sample \(0.02 s\)",
        ),
        ("identify", ("fit", "holdout"), 1.5, r"\[fit\] holdout must be a number 0 <= x < 1, got 1.5"),
        ("identify", ("fit", "holdout"), 1.0, r"holdout must be a number 0 <= x < 1"),
        (
            "identify",
            ("fit", "holdout"),
            0.95,
            r"holdout = 0.95 leaves 3 of the shortest log's 50 samples to fit",
        ),
        ("identify", ("bounds", "kb"), [1e3, 1e-3], r"\[bounds\] kb: low must be below high"),
        ("identify", ("bounds", "kb"), "1e-3, 1e3", r"\[bounds\] kb: expected \[low, high\], got a string"),
        ("identify", ("bounds", "ke"), [[1.0, 2.0], 1e7], r"\[bounds\] ke low: expected 1 values"),
        ("identify", ("bounds", "damping"), [0.0, 1.0], r"\[bounds\]: \['damping'\] not free"),
        ("identify", ("priors", "kb"), [2.0, -1.0], r"\[priors\] kb std must be a positive number"),
        ("identify", ("free",), "kb", r'free must be a list of Params fields, e.g. \["kb"\], got a string'),
        ("identify", ("free",), ["kb", "k"], r"free: unknown Params fields \['k'\]"),
        ("identify", ("logs",), "arm.csv", r"logs must be a list of file paths, e.g. \[\"arm.csv\"\]"),
        (
            "identify",
            ("fixed", "damping"),
            [1.0, 2.0, 3.0],
            r"\[fixed\] damping: expected 2 values \(2N with N = 1\)",
        ),
        ("identify", ("init", "kb"), 0.0, r"\[init\] kb must be a positive number"),
        (
            "identify",
            ("fit", "damping"),
            ["viscous", " "],
            r"\[fit\] damping: an empty name among the damping",
        ),
        (
            "identify",
            ("fit", "damping"),
            ["rayleigh+material", "material + rayleigh"],
            r"damping models must be distinct, got \['rayleigh\+material', 'rayleigh\+material'\]",
        ),
        (
            "montecarlo",
            ("distributions", "ke", "low"),
            70.0,
            r"\[distributions\] ke: uniform needs low < high",
        ),
        (
            "montecarlo",
            ("distributions", "kb", "sigma"),
            -0.2,
            r"\[distributions\] kb.sigma must be a positive",
        ),
        (
            "montecarlo",
            ("distributions", "damping", "std"),
            [0.1, -0.1],
            r"damping.std\[2\] must be a non-negative",
        ),
        (
            "montecarlo",
            ("initial", "q0_dist", "std"),
            [0.0, 0.2, 0.1],
            r"\[initial\] q0_dist.std: expected 2 values",
        ),
        ("montecarlo", ("initial", "q0"), [-0.3, 0.5], r"\[initial\] q0: section lengths must be positive"),
        (
            "montecarlo",
            ("run", "chunk_size"),
            12,
            r"\[run\]: chunk_size \(12\) must be a multiple of batch_size",
        ),
        (
            "montecarlo",
            ("run", "quantiles"),
            [0.5, 1.5],
            r"\[run\] quantiles\[2\] must be a number 0 <= x <= 1",
        ),
        ("montecarlo", ("run", "n_samples"), 0, r"\[run\] n_samples must be a positive integer"),
        (
            "montecarlo",
            ("inputs", "amplitude_dist"),
            {"dist": "fixed"},
            r"\[inputs\]: sinusoid needs amplitude or",
        ),
        ("montecarlo", ("params", "total_mass"), 1.0, r"total_mass needs preset = 'paper2007'"),
        ("simulate", ("run", "dt"), 1.0, r"\[run\]: dt \(1.0 s\) must not exceed t1"),
        (
            "simulate",
            ("run", "dt"),
            3e-3,
            r"\[run\]: t1 = 0.2 s, dt = 0.003 s, save_every = 10: t1 = 0.2 is not a whole number",
        ),
        (
            "montecarlo",
            ("run", "save_every"),
            3,
            r"save_every = 3: the 20 steps are not a whole number of save",
        ),
        (
            "simulate",
            ("run", "dt"),
            "1e-3",
            r"\[run\] dt must be a positive number \(s\), got a string '1e-3'",
        ),
        (
            "simulate",
            ("inputs", "signals", 1, "frequencies"),
            [1.0],
            r"signals #2: amplitudes, frequencies need one",
        ),
        ("simulate", ("inputs", "signals", 0, "joint"), "kappa2", r"signals #1 joint must be 1..2 or one of"),
        ("simulate", ("inputs", "signals", 0, "period"), 0, r"signals #1.period must be a positive number"),
        (
            "simulate",
            ("model", "n_sections"),
            2.0,
            r"\[model\] n_sections must be a positive integer, got 2.0",
        ),
        (
            "simulate",
            ("params", "damping"),
            [1.0, -0.01],
            r"\[params\] damping\[2\] must be a non-negative number",
        ),
        ("simulate", ("initial", "qd0"), [0.0, "0"], r"\[initial\] qd0\[2\]: expected a number"),
    ],
)
def test_bad_values_are_named(tmp_path, command, path, value, message):
    config, load = LOADERS[command]
    with pytest.raises(ConfigError, match=message):
        write_and_load(tmp_path, replaced(config, path, value), load)


def test_computed_torque_needs_exactly_one_reference(tmp_path):
    inputs = {"kind": "computed_torque", "target": [0.5, 0.0], "desired": {"offset": 0.5, "period": 1.0}}
    with pytest.raises(ConfigError, match="target = \\[...\\] or desired"):
        write_and_load(tmp_path, replaced(SIMULATE, ("inputs",), inputs), load_config)
    del inputs["target"]
    spec = write_and_load(tmp_path, replaced(SIMULATE, ("inputs",), inputs), load_config)
    np.testing.assert_allclose(spec["desired"](0.25), [0.5, 0.5])


def test_defaults_are_filled_in_and_shapes_broadcast(tmp_path):
    spec = write_and_load(tmp_path, replaced(SIMULATE, ("run",), {"dt": 1e-3, "t1": 0.1}), load_config)
    assert (
        spec["run"] == {"dt": 1e-3, "t1": 0.1, "save_every": 1, "solver": "rk4"}
        and spec["dtype"] == "float64"
    )
    np.testing.assert_array_equal(spec["qd0"], [0.0, 0.0])
    job = write_and_load(tmp_path, IDENTIFY, load_identify)
    np.testing.assert_array_equal(job["bounds"]["ke"][1], [1e7])
    assert job["fit"]["max_iter"] == 5 and job["free"] == ["kb", "ke"]


def test_a_damping_sum_may_be_written_in_any_order(tmp_path):
    job = write_and_load(tmp_path, replaced(IDENTIFY, ("fit", "damping"), ["material + rayleigh", "auto"]),
                         load_identify)  # fmt: skip
    assert job["fit"]["damping"] == ["rayleigh+material", "auto"]


@pytest.mark.parametrize("command", ["simulate", "identify", "montecarlo"])
def test_help_config_prints_the_schema(capsys, command):
    with pytest.raises(SystemExit) as stop:
        main([command, "--help-config"])
    assert stop.value.code == 0
    text = capsys.readouterr().out
    expected = {"simulate": "dt          positive number; s; required", "identify": "holdout      number 0 <= x < 1",
                "montecarlo": "sigma   (N,) numbers or one number, each positive; required"}[command]  # fmt: skip
    assert " ".join(expected.split()) in " ".join(text.split()), text  # columns widen with the keys


def test_montecarlo_run_file_becomes_the_arguments_of_montecarlo(tmp_path):
    """`mc.config.load`: the run table as keyword arguments (quantiles as a list), the
    distributions built from the file, the nominal initial state, a sinusoid on the joint
    asked for, with a per-sample amplitude when it has a distribution, and the controller
    built from each sample's params or the nominal ones."""
    import jax.numpy as jnp

    from jaxsoft.mc.sampling import Normal, PerSample, Uniform

    model, base, kwargs, plots = write_and_load(tmp_path, MONTECARLO, mc_config.load)
    assert model.n_sections == 1 and plots == {"histograms": ["kappa1", "tip_z"]}
    np.testing.assert_array_equal(base.ke, [50.0])
    assert kwargs["quantiles"] == [0.1, 0.5, 0.9] and isinstance(kwargs["quantiles"], list)
    assert kwargs["n_samples"] == 24 and kwargs["chunk_size"] == 8 and kwargs["dtype"] == "float32"
    (dists,) = kwargs["param_dists"]
    assert sorted(dists) == ["damping", "kb", "ke"] and isinstance(dists["ke"], Uniform)
    np.testing.assert_array_equal(kwargs["q0"], [0.3, 0.5])
    assert "qd0" not in kwargs and isinstance(kwargs["q0_dist"], Normal)
    quarter = kwargs["inputs"](0.005)  # a quarter period: the amplitude, on joint 2 of 2
    np.testing.assert_allclose(quarter, [0.0, 0.01], atol=1e-12)

    initial = {"qd0": [0.1, 0.2], "qd0_dist": {"dist": "normal", "std": [0.0, 0.1]}}
    inputs = {"kind": "sinusoid", "joint": 1, "period": 0.02, "phase": 1.0,
              "amplitude_dist": {"dist": "uniform", "low": 1.0, "high": 2.0}}  # fmt: skip
    config = replaced(replaced(MONTECARLO, ("initial",), initial), ("inputs",), inputs)
    _, _, kwargs = write_and_load(tmp_path, config, mc_config.load)[:3]
    np.testing.assert_array_equal(kwargs["qd0"], [0.1, 0.2])
    assert "q0" not in kwargs and isinstance(kwargs["qd0_dist"], Normal)
    assert isinstance(kwargs["inputs"], PerSample)
    tau = kwargs["inputs"].fn(jax.random.key(0), base)(0.0)
    assert tau[1] == 0.0 and 1.0 * np.sin(1.0) <= tau[0] <= 2.0 * np.sin(1.0)

    target = {"kind": "computed_torque", "target": [0.3, 0.4], "kp": 50.0, "kv": 2.0}
    for source in ("sample", "nominal"):
        config = replaced(MONTECARLO, ("inputs",), target | {"model_params": source})
        _, base, kwargs = write_and_load(tmp_path, config, mc_config.load)[:3]
        other = base.replace(kb=jnp.asarray([1.0]))
        controller = kwargs["inputs"].fn(jax.random.key(0), other)
        np.testing.assert_array_equal(controller.desired(0.0), [0.3, 0.4])
        assert float(controller.Kp) == 50.0 and float(controller.Kv) == 2.0
        expected = [1.0] if source == "sample" else base.kb
        np.testing.assert_array_equal(controller.params.kb, expected)


def test_montecarlo_run_file_limits(tmp_path):
    """Bins are whole numbers, saving every step and chunks of one sample are allowed (chunks
    of none are not), a sinusoid needs its period and drives the last joint by default, the
    controller's gains default to 100 and 1, a normal distribution needs its std."""
    with pytest.raises(ConfigError, match=r"\[run\] n_bins must be a positive integer, got 2.5"):
        write_and_load(tmp_path, replaced(MONTECARLO, ("run", "n_bins"), 2.5), mc_config.load)
    every_step = write_and_load(tmp_path, replaced(MONTECARLO, ("run", "save_every"), 1), mc_config.load)
    assert every_step[2]["save_every"] == 1
    inputs = {k: v for k, v in MONTECARLO["inputs"].items() if k != "period"}
    with pytest.raises(ConfigError, match=r"\[inputs\].* period"):
        write_and_load(tmp_path, replaced(MONTECARLO, ("inputs",), inputs), mc_config.load)
    one = replaced(replaced(MONTECARLO, ("run", "chunk_size"), 1), ("run", "batch_size"), 1)
    assert write_and_load(tmp_path, one, mc_config.load)[2]["chunk_size"] == 1
    with pytest.raises(ConfigError, match=r"\[run\] chunk_size must be a positive integer, got 0"):
        write_and_load(tmp_path, replaced(MONTECARLO, ("run", "chunk_size"), 0), mc_config.load)
    controller = {"kind": "computed_torque", "target": [0.3, 0.4]}
    _, base, kwargs, _ = write_and_load(
        tmp_path, replaced(MONTECARLO, ("inputs",), controller), mc_config.load
    )
    built = kwargs["inputs"].fn(None, base)
    assert float(built.Kp) == 100.0 and float(built.Kv) == 1.0
    no_joint = {k: v for k, v in MONTECARLO["inputs"].items() if k != "joint"}
    kwargs = write_and_load(tmp_path, replaced(MONTECARLO, ("inputs",), no_joint), mc_config.load)[2]
    np.testing.assert_allclose(kwargs["inputs"](0.005), [0.0, 0.01], atol=1e-12)  # the last joint
    with pytest.raises(ConfigError, match=r"\[distributions\] damping.*std"):
        write_and_load(
            tmp_path, replaced(MONTECARLO, ("distributions", "damping"), {"dist": "normal"}), mc_config.load
        )
