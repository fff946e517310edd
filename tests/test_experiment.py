"""Experiment logs (`jaxsoft.experiment`) and `jaxsoft kinematics`.

Protects: a written marker log (inputs at their own rate) reads back as written, in SI;
occluded samples (NaN, empty cells) are masked, not refused; each bad input is refused
with a `LogError` naming the file, column and sample (a marker beyond the arm, a marker
or pose on a section the arm lacks, a unit not understood, times not increasing, inputs
not uniform or not finite); `jaxsoft kinematics` recovers the joints and writes the RMSE
per marker without modifying its input.
"""

import hashlib
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsoft
from jaxsoft.cli import main
from jaxsoft.experiment import actuators_from_meta, load_experiment, sensors_from_meta, write_experiment
from jaxsoft.io import LogError
from jaxsoft.observe import observe

LENGTHS = [0.35, 0.35, 0.4]
META = {
    "n_sections": 3,
    "section_mass_kg": [0.2, 0.2, 0.2],
    "section_lengths_m": LENGTHS,
    "markers": [
        {"arc_length_m": 0.2},
        {"arc_length_m": 0.35, "offset_m": [0.0, 0.01]},
        {"section": 3, "fraction": 0.5},
        {"section": 3, "fraction": 1.0},
    ],
    "marker_noise_m": 0.001,
    "inputs": [
        {"unit": "N", "lag_s": 0.03, "actuator": {"kind": "tendon", "offset_m": 0.02, "last_section": 3}},
        {
            "unit": "kPa",
            "actuator": {"kind": "chamber", "offset_m": -0.01, "area_m2": 1e-4, "sections": [1, 2]},
        },
    ],
}
FRAMES = 64


def motion(t):
    return np.stack(
        [0.35 + 0.01 * np.sin(t), 0.35 + 0 * t, 0.4 + 0 * t, np.sin(t), 2 * np.cos(t), -np.sin(2 * t)], 1
    )


def write(tmp_path, meta=META, y=None, t_u=None, u=None):
    t = np.arange(FRAMES) / 120.0
    if y is None:
        sensors = sensors_from_meta(meta, 3, "test")
        y = np.asarray(jax.vmap(lambda q: observe(jaxsoft.PCC(3), q, sensors))(jnp.asarray(motion(t))))
    t_u = np.arange(270) / 500.0 if t_u is None else t_u
    u = np.stack([np.linspace(0, 5, t_u.shape[0]), np.full(t_u.shape[0], 20.0)], 1) if u is None else u
    path = tmp_path / "arm.csv"
    write_experiment(path, t, y, meta, t_u=t_u, u=u, force=True)
    return path, t, y


def test_round_trip_two_rates_in_si(tmp_path):
    path, t, y = write(tmp_path)
    log = load_experiment(path)
    assert log.names[:4] == ["m1_x", "m1_z", "m2_x", "m2_z"]
    np.testing.assert_array_equal(log.t, t)
    np.testing.assert_array_equal(log.y, y)
    assert log.t_u.shape == (270,) and log.u.shape == (270, 2)
    np.testing.assert_allclose(log.u[:, 1], 20e3)  # kPa -> Pa
    assert log.sensors[0].section == (0, 0, 2, 2)
    actuators, channels = actuators_from_meta(log.meta, 3, "test")
    assert actuators[0].last_section == 2 and (actuators[1].first_section, actuators[1].last_section) == (
        0,
        1,
    )
    np.testing.assert_array_equal(np.asarray(channels.lag), [0.03, 0.0])


def test_occluded_samples_are_masked_not_refused(tmp_path):
    _, _, y = write(tmp_path)
    y = y.copy()
    y[3, 0:2] = np.nan
    path, _, _ = write(tmp_path, y=y)
    text = path.read_text().replace("nan", "", 1)  # an empty cell, as trackers write it
    path.write_text(text)
    log = load_experiment(path)
    assert np.isnan(log.y[3, 0]) and np.isnan(log.y[3, 1]) and np.isfinite(log.y[4]).all()


def edit(meta, **changes):
    out = json.loads(json.dumps(meta))
    out.update(changes)
    return out


@pytest.mark.parametrize(
    "meta, message",
    [
        (edit(META, markers=[{"arc_length_m": 1.3}]), r"marker m1 at arc length 1.3 m is beyond the arm"),
        (
            edit(META, markers=[{"section": 4, "fraction": 1.0}]),
            r"marker m1 is on section 4, but the arm has 3",
        ),
        (edit(META, pose={"section": 5}), r"pose is on section 5, but the arm has 3 sections"),
        (edit(META, inputs=[META["inputs"][0], {"unit": "psi"}]), r"input u2: unit 'psi' not understood"),
        (
            edit(
                META,
                inputs=[
                    {"unit": "N", "actuator": {"kind": "tendon", "offset_m": 0.02, "last_section": 4}},
                    META["inputs"][1],
                ],
            ),
            r"input u1 \(Tendon\) is routed through section 4, but the arm has 3 sections",
        ),
        (
            edit(META, inputs=[META["inputs"][0], {"unit": "N", "actuator": {"kind": "motor"}}]),
            r"input u2: actuator kind 'motor' not understood",
        ),
        (
            edit(
                META,
                inputs=[META["inputs"][0], {"unit": "N", "actuator": {"kind": "tendon", "offset_m": 0.1}}],
            ),
            r"input u2: the tendon actuator needs 'last_section'",
        ),
        (
            edit(META, inputs=[META["inputs"][0], {"unit": "N m", "actuator": {"kind": "couple"}}]),
            r"input u2: the couple actuator needs 'sections'",
        ),
        (
            edit(
                META,
                inputs=[META["inputs"][0], {"unit": "N", "actuator": {"kind": "axial", "sections": [2, 4]}}],
            ),
            r"input u2 \(AxialForce\) is routed through section 4, but the arm has 3 sections",
        ),
    ],
)
def test_bad_sidecars_are_refused(tmp_path, meta, message):
    path, _, _ = write(tmp_path)
    written = json.loads((tmp_path / "arm.json").read_text())
    (tmp_path / "arm.json").write_text(json.dumps({**written, **meta, "inputs_file": written["inputs_file"]}))
    with pytest.raises(LogError, match=message) as error:
        load_experiment(path)
    assert "arm.json" in str(error.value)


def test_couples_and_axial_tensions_read_in_newton_metres_and_newtons(tmp_path):
    """A Cosserat-style actuation: a couple (N m) over sections 1-3 and a tension over 2."""
    inputs = [
        {"unit": "N m", "actuator": {"kind": "couple", "sections": [1, 3]}},
        {"unit": "N", "actuator": {"kind": "axial", "sections": [2, 2]}},
    ]
    path, _, _ = write(tmp_path, meta=edit(META, inputs=inputs))
    log = load_experiment(path)
    actuators, _ = actuators_from_meta(log.meta, 3, "test")
    assert actuators == (jaxsoft.Couple(0, 2), jaxsoft.AxialForce(1, 1))
    np.testing.assert_array_equal(log.u[:, 1], 20.0)  # SI as written: no unit factor


def test_a_marker_at_the_tip_is_on_the_arm_whatever_the_rounding_of_its_length():
    lengths = [0.175, 0.175, 0.175, 0.175, 0.2, 0.2]  # sums to 1.0999999999999999
    meta = {"n_sections": 6, "section_lengths_m": lengths, "markers": [{"arc_length_m": 1.1}]}
    (markers,) = sensors_from_meta(meta, 6, "test")
    assert markers.section == (5,) and float(markers.fraction[0]) == 1.0
    with pytest.raises(LogError, match=r"marker m1 at arc length 1.1 m is beyond the arm"):
        sensors_from_meta(meta | {"markers": [{"arc_length_m": 1.1 + 1e-9}]}, 6, "test")


def test_bad_samples_are_refused_naming_file_column_and_sample(tmp_path):
    path, _, _ = write(tmp_path)
    inputs = tmp_path / "arm_inputs.csv"
    lines = inputs.read_text().splitlines()
    cells = lines[11].split(",")
    lines[11] = ",".join([cells[0], "nan", cells[2]])
    inputs.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogError, match=r"arm_inputs.csv: line 12, column 'u1': 'nan' is not finite"):
        load_experiment(path)
    t_u = np.arange(270) / 500.0
    t_u[100:] += 0.001
    path, _, _ = write(tmp_path, t_u=t_u)
    with pytest.raises(LogError, match=r"arm_inputs.csv: column 't', sample 100: input step .* uniformly"):
        load_experiment(path)
    path, _, _ = write(tmp_path)
    lines = path.read_text().splitlines()
    lines[6] = lines[5]  # sample 5 repeated: time does not increase
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogError, match=r"arm.csv: column 't', sample 5: time .* does not increase"):
        load_experiment(path)


def test_kinematics_command_recovers_joints(tmp_path, capsys):
    path, t, _ = write(tmp_path)
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    assert main(["kinematics", str(path), "--out", str(tmp_path / "out")]) == 0
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before
    table = np.genfromtxt(tmp_path / "out" / "joints.csv", delimiter=",", names=True)
    q = np.stack([table[name] for name in ("d1", "d2", "d3", "kappa1", "kappa2", "kappa3")], 1)
    np.testing.assert_allclose(q, motion(t), rtol=0, atol=1e-9)
    summary = json.loads((tmp_path / "out" / "kinematics.json").read_text())
    assert set(summary["reprojection_rmse"]) == {"m1", "m2", "m3", "m4"}
    assert max(summary["reprojection_rmse"].values()) < 1e-9 and summary["undetermined_frames"] == []
    assert main(["kinematics", str(path), "--out", str(tmp_path / "out")]) == 2  # exists, no --force


def test_kinematics_command_refuses_too_few_markers(tmp_path, capsys):
    meta = edit(META, markers=[{"section": 3, "fraction": 1.0}])
    path, _, _ = write(tmp_path, meta=meta)
    assert main(["kinematics", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "each section needs one marker" in capsys.readouterr().err
