"""`jaxsoft simulate` with an `[experiment]` table (`jaxsoft.planning`, issue 12 item 5).

Protects: the experiment log a job writes reads back with `load_experiment` as the markers,
pose and inputs `observe_rollout` gives for the same arm, actuators, channels, rates, noise
and seed (units converted, channels kept out of the sidecar and in the truth file), from
the same rollout as trajectory.csv; raw inputs from a CSV; an NPZ log (`format = "npz"`)
reads back as the CSV log does; simulated occlusions hide the asked fraction of marker and
pose samples (a point's coordinates together, in gaps of the asked length, from the seed,
the samples seen unchanged), read back as a mask, and `jaxsoft kinematics` reports the
frames they leave undetermined; outputs never overwritten without --force; every bad
table a `ConfigError` naming the file and the key; the example job is the bundled tendon
experiment (its inputs, sidecar and truth).
"""

import json
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft import PCC, Params, cli
from jaxsoft.actuation import Chamber, Channels, Tendon
from jaxsoft.commands.simulate import load_config
from jaxsoft.experiment import load_experiment
from jaxsoft.observe import Markers, Pose
from jaxsoft.planning import simulate_plan, true_params, write_plan
from jaxsoft.schema import ConfigError
from jaxsoft.synthetic import Occlusion, observe_rollout

ROOT = Path(__file__).resolve().parents[1]
ARM = """
[model]
n_sections = 2

[params]
mass = [1.0, 0.8]
kb = [0.5, 0.3]
ke = [500.0, 400.0]
rest_length = [0.3, 0.25]
damping = [1.0, 1.0, 0.005, 0.005]

[run]
dt = 2e-3
t1 = 0.3
save_every = 5
"""
EXPERIMENT = """
[experiment]
name = "arm"
observation_rate_hz = 60.0
marker_noise_m = 1e-3
angle_noise_rad = 2e-3
seed = 7
input_rate_hz = 250.0

[[experiment.markers]]
arc_length_m = 0.2
offset_m = [0.0, 0.01]

[[experiment.markers]]
section = 2
fraction = 1.0

[experiment.pose]
section = 2
"""
INPUTS = """
[[experiment.inputs]]
unit = "N"
actuator = { kind = "tendon", offset_m = 0.02, last_section = 2 }
gain = 0.9
lag_s = 0.02
min = 0.0
signals = [{ type = "step", amplitude = 5.0, t_step = 0.05 }, { type = "sinusoid", amplitude = 6.0, period = 0.2 }]

[[experiment.inputs]]
unit = "kPa"
actuator = { kind = "chamber", offset_m = -0.015, area_m2 = 2e-4, sections = [1, 1] }
offset = 5.0
signals = [{ type = "multisine", amplitudes = [20.0, 10.0], frequencies = [2.0, 5.0], phases = [0.0, 1.0] }]
"""


def write(tmp_path, text, name="job.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def reference_inputs():
    """`(t, u)` the job's raw inputs, computed here: N and kPa."""
    t = np.arange(76) * 0.004
    tension = np.maximum(np.where(t >= 0.05, 5.0, 0.0) + 6.0 * np.sin(2 * np.pi * t / 0.2), 0.0)
    pressure = 20.0 * np.sin(2 * np.pi * 2.0 * t) + 10.0 * np.sin(2 * np.pi * 5.0 * t + 1.0)
    return t, np.stack([tension, pressure], axis=1)


def test_job_writes_the_log_observe_rollout_records(tmp_path):
    """Markers, pose and inputs read back by load_experiment are observe_rollout's (same
    noise draw), the sidecar holds what a set-up knows and the truth file the channels.
    (The library path the command takes, without its plots: the command is run below.)"""
    spec = load_config(write(tmp_path, ARM + EXPERIMENT + INPUTS))
    run = spec["run"]
    traj, t_obs, y_obs = simulate_plan(spec["model"], spec["params"], spec["experiment"], spec["q0"], spec["qd0"],
                                       **run, inputs=spec["inputs"])  # fmt: skip
    out = tmp_path / "out"
    write_plan(out, spec["experiment"], t_obs, y_obs, spec["params"])
    log = load_experiment(out / "arm.csv")
    assert log.names == ["m1_x", "m1_z", "m2_x", "m2_z", "tip_x", "tip_z", "tip_theta"]
    t_u, u = reference_inputs()
    np.testing.assert_allclose(log.t_u, t_u, rtol=0, atol=1e-15)
    np.testing.assert_allclose(log.u, u * [1.0, 1e3], rtol=1e-12)  # kPa in the file, Pa once loaded
    params = Params(mass=[1.0, 0.8], kb=[0.5, 0.3], ke=[500.0, 400.0], rest_length=[0.3, 0.25],
                    damping=[1.0, 1.0, 0.005, 0.005])  # fmt: skip
    sensors = (Markers.create([0, 1], [0.2 / 0.3, 1.0], [[0.0, 0.01], [0.0, 0.0]]), Pose(1.0, section=1))
    actuators = (Tendon(jnp.asarray(0.02), 1), Chamber(jnp.asarray(-0.015), jnp.asarray(2e-4), 0, 0))
    channels = Channels(jnp.array([0.9, 1.0]), jnp.array([0.0, 5.0]), jnp.array([0.02, 0.0]))
    noise = np.array([1e-3] * 6 + [2e-3])
    t, y, q = observe_rollout(PCC(2), params, actuators, u * [1.0, 1e3], 0.004, sensors, obs_dt=1 / 60, t1=0.3,
                              noise_std=noise, seed=7, channels=channels, n_sub=2)  # fmt: skip
    np.testing.assert_allclose(log.t, t, rtol=0, atol=1e-15)
    np.testing.assert_allclose(log.y, y, rtol=0, atol=1e-10)
    np.testing.assert_allclose(log.noise_std, noise)
    _, clean, _ = observe_rollout(PCC(2), params, actuators, u * [1.0, 1e3], 0.004, sensors, obs_dt=1 / 60,
                                  t1=0.3, channels=channels, n_sub=2)  # fmt: skip
    draw = np.random.default_rng(7).normal(size=clean.shape) * noise
    np.testing.assert_allclose(log.y - clean, draw, rtol=0, atol=1e-10)
    # trajectory.csv's rollout: its samples every 0.01 s meet the frames every 0.05 s.
    np.testing.assert_allclose(np.asarray(traj.t), np.arange(31) * 0.01, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(traj.q)[::5], q[::3], rtol=0, atol=1e-9)
    meta = json.loads((out / "arm.json").read_text())
    assert meta["inputs"][1] == {
        "unit": "kPa", "actuator": {"kind": "chamber", "offset_m": -0.015, "area_m2": 2e-4, "sections": [1, 1]}
    }  # fmt: skip
    assert meta["inputs_file"] == "arm_inputs.csv" and meta["true_params"] == "arm_true_params.json"
    truth = json.loads((out / "arm_true_params.json").read_text())
    assert truth["kb"] == [0.5, 0.3] and truth["gravity"] == 9.81
    assert truth["gain"] == [0.9, 1.0] and truth["offset"] == [0.0, 5.0] and truth["lag_s"] == [0.02, 0.0]


FREE = """
[model]
n_sections = 1

[params]
mass = 1.0
kb = 0.5
ke = 500.0
rest_length = 0.3
damping = [1.0, 0.005]

[run]
dt = 2e-3
t1 = 0.1
save_every = 5

[inputs]
kind = "signals"
signals = [{ type = "step", joint = "kappa1", amplitude = 0.05 }]

[experiment]
name = "arm"
observation_rate_hz = 60.0
markers = [{ section = 1, fraction = 1.0 }]
"""


def test_outputs_are_not_overwritten_without_force(tmp_path, capsys):
    """A markers-only experiment of an arm driven by [inputs]: refused before any work while
    any of its outputs exists (one is enough), rewritten with --force."""
    job = write(tmp_path, FREE)
    out = tmp_path / "out"
    out.mkdir()
    (out / "arm_true_params.json").write_text("{}")
    assert cli.main(["simulate", str(job), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "already holds arm_true_params.json" in err and "--force" in err, err
    assert sorted(p.name for p in out.iterdir()) == ["arm_true_params.json"]
    assert (out / "arm_true_params.json").read_text() == "{}"
    assert cli.main(["simulate", str(job), "--out", str(out), "--quiet", "--force"]) == 0
    assert sorted(p.name for p in out.glob("arm*")) == ["arm.csv", "arm.json", "arm_true_params.json"]
    assert json.loads((out / "arm_true_params.json").read_text())["ke"] == [500.0]
    log = load_experiment(out / "arm.csv")
    assert log.u is None and log.y.shape == (7, 2) and "inputs" not in log.meta and log.noise_std is None
    assert json.loads((out / "trajectory.json").read_text())["experiment"] == "arm.csv"
    trajectory = np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)
    np.testing.assert_array_equal(trajectory["tau2"], 0.05)  # the arm is driven by [inputs]


def test_inputs_from_a_csv_and_channels_in_the_sidecar(tmp_path):
    """inputs_file gives the raw inputs (its own rate, its units; rows past t1 left out,
    clipped to min); a calibration goes to the truth file."""
    t, u = reference_inputs()
    t, u = np.arange(90) * 0.004, np.concatenate([u, u[:14]]) - [1.0, 0.0]  # u1 < 0 at times: clipped
    (tmp_path / "u.csv").write_text(
        "t,u1,u2\n" + "".join(f"{a!r},{b!r},{c!r}\n" for a, b, c in zip(t.tolist(), *u.T.tolist()))
    )
    text = ARM + EXPERIMENT.replace(
        "input_rate_hz = 250.0", 'inputs_file = "u.csv"\nchannels_in_sidecar = true'
    )
    text += INPUTS.replace("signals = ", "# signals = ")
    spec = load_config(write(tmp_path, text))
    plan = spec["experiment"]
    np.testing.assert_array_equal(plan.t_u, t[:76])
    np.testing.assert_array_equal(plan.u, np.maximum(u[:76], [0.0, -np.inf]))  # min = 0 on u1
    assert plan.dt_u == pytest.approx(0.004, rel=1e-12)
    assert plan.meta["inputs"][0] == {
        "unit": "N", "actuator": {"kind": "tendon", "offset_m": 0.02, "last_section": 2}, "gain": 0.9, "offset": 0.0,
        "lag_s": 0.02,
    }  # fmt: skip
    assert plan.calibration is not None and "calibration" not in true_params(spec["params"], plan)
    calibration = "\ncalibration = { base_m = [0.1, 0.2], angle_rad = 0.3, delay_s = 0.01 }\n"
    plan = load_config(write(tmp_path, text.replace("seed = 7", "seed = 7" + calibration)))["experiment"]
    truth = {"base_m": [0.1, 0.2], "angle_rad": 0.3, "delay_s": 0.01}
    assert true_params(spec["params"], plan)["calibration"] == truth and float(plan.calibration.delay) == 0.01
    (tmp_path / "u.csv").write_text("t,u1,u2\n0,1,2\n0.004,1,2\n")
    with pytest.raises(ConfigError, match=r"u.csv: column 't' runs from 0 to 0.004 s; it must cover 0 to t1"):
        load_config(tmp_path / "job.toml")


@pytest.mark.parametrize(
    "change, message",
    [
        (("seed = 7", "seed = 7\ncolour = 1"), r"\[experiment\]: unknown keys \['colour'\]"),
        (("arc_length_m = 0.2", "arc_length_m = 0.6"), r"markers #1 arc_length_m: 0.6 m is beyond the arm \(0 to 0.55"),
        (("section = 2\nfraction", "section = 3\nfraction"), r"markers #2 section: section 3, but the arm has 2"),
        (("last_section = 2", "last_section = 3"), r"inputs #1 actuator last_section: section 3, but the arm has 2"),
        (("sections = [1, 1]", "sections = [2, 1]"), r"inputs #2 actuator sections: first section 2 after the last 1"),
        (("marker_noise_m = 1e-3", "marker_noise_m = -1e-3"), r"\[experiment\] marker_noise_m must be a non-negative"),
        (("input_rate_hz = 250.0", "input_rate_hz = 300.0"), r"input_rate_hz = 300: the input step 0.00333333 s must"),
        (("input_rate_hz = 250.0", "input_rate_hz = 1000.0"), r"input_rate_hz = 1000: the input step 0.001 s must"),
        (("observation_rate_hz = 60.0", "observation_rate_hz = 2.0"), r"observation_rate_hz: a frame every 0.5 s gives fewer than 2"),
        (('unit = "kPa"', 'unit = "psi"'), r"inputs #2 unit must be one of \['N', 'N m', 'Pa', 'bar', 'kPa'\]"),
        (('kind = "tendon"', 'kind = "cable"'), r"inputs #1 actuator.kind must be one of \['chamber', 'tendon'\]"),
        (("min = 0.0", "min = 0.0\nmax = -1.0"), r"inputs #1: min \(0.0\) above max \(-1.0\)"),
        (('unit = "kPa"', 'unit = "N"'), r"inputs #2 unit: a chamber takes a pressure, Pa, kPa or bar, got 'N'"),
        (('unit = "N"', 'unit = "bar"'), r"inputs #1 unit: a tendon takes a tension, N, got 'bar'"),
        (("[experiment.pose]\nsection = 2", "[experiment.pose]\nsection = 4"), r"pose section: section 4, but"),
        (('name = "arm"', 'name = "trajectory"'), r"\[experiment\] name: a file stem"),
        (('name = "arm"', 'name = "../arm"'), r"\[experiment\] name: a file stem"),
        (("[experiment.pose]\nsection = 2", '[experiment.pose]\nsection = 2\nname = "m2"'), r"pose name: 'm2' is a marker's"),
        (("offset = 5.0\nsignals", "offset = 5.0\n# signals"), r"inputs #2: missing signals \(its program\)"),
        (("input_rate_hz = 250.0", ""), r"missing input_rate_hz"),
        (("seed = 7", 'seed = 7\ninputs_file = "u.csv"'), r"inputs #1 signals: the inputs come from inputs_file"),
        (("[model]", '[inputs]\nkind = "signals"\nsignals = [{ type = "step", joint = 1, amplitude = 1.0 }]\n[model]'),
         r"\[inputs\] kind = 'signals' and \[\[experiment.inputs\]\] both drive the arm"),
        (("n_sections = 2", 'n_sections = 2\nkind = "paper2007"'), r"\[experiment\]: markers and poses need .* 'pcc'"),
        (('name = "arm"', 'name = "arm"\nformat = "hdf5"'), r"\[experiment\] format must be one of \['csv', 'npz'\]"),
        (("seed = 7", "seed = 7\nocclusion = { fraction = 1.0 }"), r"occlusion.fraction must be a number 0 <= x < 1"),
        (("seed = 7", "seed = 7\nocclusion = { fraction = -0.1 }"), r"occlusion.fraction must be a number 0 <= x < 1"),
        (("seed = 7", "seed = 7\nocclusion = { mean_gap_s = 0.1 }"), r"\[experiment\] occlusion: missing fraction"),
        (("seed = 7", "seed = 7\nocclusion = { fraction = 0.1, mean_gap_s = -0.05 }"),
         r"occlusion.mean_gap_s must be a positive number \(s\), got -0.05"),
        (("seed = 7", "seed = 7\nocclusion = { fraction = 0.1, mean_gap_s = 0.01 }"),
         r"occlusion mean_gap_s: 0.01 s is 0.6 frames \(of 0.0166667 s\); gaps must last at least 1 frames"),
        (("seed = 7", "seed = 7\nocclusion = { fraction = 0.8, mean_gap_s = 0.05 }"),
         r"occlusion mean_gap_s: 0.05 s is 3 frames .* at least 4 frames \(0.0666667 s\) .* fraction of 0.8"),
    ],
)  # fmt: skip
def test_bad_tables_name_the_key(tmp_path, change, message):
    job = write(tmp_path, (ARM + EXPERIMENT + INPUTS).replace(*change))
    assert change[0] in ARM + EXPERIMENT + INPUTS
    with pytest.raises(ConfigError, match=message) as error:
        load_config(job)
    assert str(error.value).startswith(f"{job}: ")


def test_angle_noise_needs_a_pose(tmp_path):
    text = (ARM + EXPERIMENT + INPUTS).replace("[experiment.pose]\nsection = 2\n", "")
    with pytest.raises(ConfigError, match=r"angle_noise_rad: only a pose has an angle"):
        load_config(write(tmp_path, text))


def test_the_example_job_is_the_bundled_tendon_experiment():
    """examples/tendon_arm_experiment.toml gives data/tendon_arm's tensions, sidecar and
    truth (`python data/make_tendon_arm.py` runs it: the markers agree to 2e-15 m)."""
    spec = load_config(ROOT / "examples" / "tendon_arm_experiment.toml")
    plan = spec["experiment"]
    bundled = load_experiment(ROOT / "data" / "tendon_arm.csv")
    np.testing.assert_array_equal(plan.t_u, bundled.t_u)
    np.testing.assert_allclose(plan.u, bundled.u, rtol=0, atol=1e-12)
    meta = json.loads((ROOT / "data" / "tendon_arm.json").read_text())
    assert plan.meta | {"true_params": meta["true_params"], "inputs_file": meta["inputs_file"]} == meta
    truth = json.loads((ROOT / "data" / "tendon_arm_true_params.json").read_text())
    assert true_params(spec["params"], plan) == truth
    assert plan.outputs == [
        "tendon_arm.csv",
        "tendon_arm.json",
        "tendon_arm_true_params.json",
        "tendon_arm_inputs.csv",
    ]


def test_an_npz_log_reads_back_as_the_csv_log(tmp_path):
    """format = "npz": one <name>.npz holds both streams (occluded samples NaN) beside the
    sidecar and truth; load_experiment reads from it exactly what it reads from the CSV
    files of the same plan (the CSV writes every digit)."""
    text = (ARM + EXPERIMENT + INPUTS).replace("seed = 7", "seed = 7\nocclusion = { fraction = 0.3 }")
    spec = load_config(write(tmp_path, text))
    npz = load_config(write(tmp_path, text.replace('name = "arm"', 'name = "arm"\nformat = "npz"')))[
        "experiment"
    ]
    assert npz.format == "npz" and spec["experiment"].format == "csv"
    _, t, y = simulate_plan(spec["model"], spec["params"], spec["experiment"], spec["q0"], spec["qd0"],
                               **spec["run"], inputs=spec["inputs"])  # fmt: skip
    assert np.isnan(y).any()
    write_plan(tmp_path / "csv", spec["experiment"], t, y, spec["params"])
    write_plan(tmp_path / "npz", npz, t, y, spec["params"])
    assert sorted(p.name for p in (tmp_path / "npz").iterdir()) == sorted(npz.outputs)
    assert npz.outputs == ["arm.npz", "arm.json", "arm_true_params.json"]
    with np.load(tmp_path / "npz" / "arm.npz") as data:
        assert sorted(data.files) == ["obs", "t_obs", "t_u", "u"]
    a, b = load_experiment(tmp_path / "csv" / "arm.csv"), load_experiment(tmp_path / "npz" / "arm.npz")
    for name in ("t", "y", "t_u", "u"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name))
    np.testing.assert_array_equal(b.y, y)
    assert b.names == a.names
    jax.tree.map(np.testing.assert_array_equal, b.sensors, a.sensors)
    drop = ("_sidecar", "inputs_file")
    assert {k: v for k, v in b.meta.items() if k not in drop} == {
        k: v for k, v in a.meta.items() if k not in drop
    }
    assert "inputs_file" not in json.loads((tmp_path / "npz" / "arm.json").read_text())
    assert (tmp_path / "npz" / "arm_true_params.json").read_text() == (
        tmp_path / "csv" / "arm_true_params.json"
    ).read_text()


def hidden_runs(column):
    """Lengths of the runs of True in a bool column."""
    edges = np.diff(np.concatenate([[0], column.astype(int), [0]]))
    return np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)


@pytest.mark.parametrize(
    "fraction, mean_gap_s, gap_frames", [(0.2, None, 1.25), (0.3, 0.1, 6.0), (0.6, 0.5, 30.0)]
)
def test_occlusions_hide_the_fraction_in_gaps_of_the_asked_length(fraction, mean_gap_s, gap_frames):
    """Over 40 000 frames of 3 markers and a pose (160 000 chances): the fraction hidden
    within 5 standard errors of a Markov chain of that gap (0.005 to 0.03), the mean gap
    within 10 % (default: independent frames, 1 / (1 - fraction)), a point's coordinates
    hidden together, the same mask from the same seed and another from another."""
    sensors = (Markers.create([0, 1, 1], [0.5, 0.5, 1.0]), Pose(1.0, section=1))
    occlusion = Occlusion(fraction, mean_gap_s)
    mask = occlusion.mask(40_000, sensors, 2, 1 / 60, seed=3)
    assert mask.shape == (40_000, 9)
    points = mask[:, [0, 2, 4, 6]]
    np.testing.assert_array_equal(mask, np.repeat(points, [2, 2, 2, 3], axis=1))
    rho = 1 - 1 / gap_frames - fraction / (gap_frames * (1 - fraction))  # the chain's lag-1 correlation
    stderr = np.sqrt(fraction * (1 - fraction) * (1 + rho) / (1 - rho) / points.size)
    assert abs(points.mean() - fraction) < 5 * stderr, (points.mean(), stderr)
    gaps = np.concatenate([hidden_runs(points[:, j]) for j in range(4)])
    assert abs(gaps.mean() / gap_frames - 1) < 0.1, gaps.mean()
    np.testing.assert_array_equal(occlusion.mask(40_000, sensors, 2, 1 / 60, seed=3), mask)
    assert not np.array_equal(occlusion.mask(40_000, sensors, 2, 1 / 60, seed=4), mask)


def test_occlusions_only_hide_samples(tmp_path):
    """With an occlusion the log holds the same noisy samples where it sees them (the
    noise draw does not move) and NaN elsewhere, both coordinates of a marker and all three
    of the pose together; load_experiment reads it back with NaN as the mask."""
    spec = load_config(write(tmp_path, ARM + EXPERIMENT + INPUTS))
    text = (ARM + EXPERIMENT + INPUTS).replace("seed = 7", "seed = 7\nocclusion = { fraction = 0.25 }")
    plan = load_config(write(tmp_path, text, "occluded.toml"))["experiment"]
    assert plan.occlusion == Occlusion(0.25)
    args = spec["model"], spec["params"]
    _, t, y = simulate_plan(*args, spec["experiment"], spec["q0"], spec["qd0"], **spec["run"])
    _, t_hidden, y_hidden = simulate_plan(*args, plan, spec["q0"], spec["qd0"], **spec["run"])
    np.testing.assert_array_equal(t_hidden, t)
    hidden = np.isnan(y_hidden)
    assert 0 < hidden.mean() < 0.5
    np.testing.assert_array_equal(y_hidden[~hidden], y[~hidden])
    np.testing.assert_array_equal(hidden, np.repeat(hidden[:, [0, 2, 4]], [2, 2, 3], axis=1))
    write_plan(tmp_path / "out", plan, t_hidden, y_hidden, spec["params"])
    log = load_experiment(tmp_path / "out" / "arm.csv")
    np.testing.assert_array_equal(np.isnan(log.y), hidden)


def test_kinematics_reports_the_frames_occlusions_leave_undetermined(tmp_path, capsys):
    """Two markers on two sections, no noise, 30 % of the samples hidden in gaps of 3
    frames: `jaxsoft kinematics` on the NPZ log exits 0, reports exactly the frames with a
    marker hidden as not determined (NaN joints) and inverts every other frame to the
    rollout's joints."""
    text = (ARM + EXPERIMENT + INPUTS).replace("[experiment.pose]\nsection = 2\n", "")
    text = text.replace("marker_noise_m = 1e-3\nangle_noise_rad = 2e-3", 'format = "npz"')
    text = text.replace("seed = 7", "seed = 7\nocclusion = { fraction = 0.3, mean_gap_s = 0.05 }")
    text = text.replace("observation_rate_hz = 60.0", "observation_rate_hz = 100.0").replace(
        "t1 = 0.3", "t1 = 1.0"
    )
    spec = load_config(write(tmp_path, text))
    plan = spec["experiment"]
    traj, t, y = simulate_plan(spec["model"], spec["params"], plan, spec["q0"], spec["qd0"], **spec["run"])
    write_plan(tmp_path / "log", plan, t, y, spec["params"])
    out = tmp_path / "kinematics"
    assert cli.main(["kinematics", str(tmp_path / "log" / "arm.npz"), "--out", str(out)]) == 0
    hidden = np.flatnonzero(np.isnan(y).any(axis=1))
    assert 0.2 * t.size < hidden.size < 0.8 * t.size
    summary = json.loads((out / "kinematics.json").read_text())
    assert summary["undetermined_frames"] == hidden.tolist()
    assert f"{hidden.size} frame(s) not determined" in capsys.readouterr().err
    table = np.genfromtxt(out / "joints.csv", delimiter=",", names=True)
    q = np.stack([table[name] for name in ("d1", "d2", "kappa1", "kappa2")], axis=1)
    assert np.isnan(q[hidden]).all()
    seen = np.setdiff1d(np.arange(t.size), hidden)
    np.testing.assert_allclose(q[seen], np.asarray(traj.q)[seen], rtol=0, atol=1e-8)
