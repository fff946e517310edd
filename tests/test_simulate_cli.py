"""`jaxsoft simulate`: outputs readable by identify, overwrite protection, config
validation with clear errors, failure messages, params files, tables and controllers."""

import json
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft import PCC, Params, cli, io, simulate
from jaxsoft.commands.simulate import load_config

BASE = """
[model]
kind = "pcc"
n_sections = 1

[params]
mass = 1.0
kb = 0.2
ke = 500.0
rest_length = 0.5
damping = [1.0, 0.01]
gravity = 9.81

[initial]
q0 = [0.5, 0.3]
"""
SIGNALS = """
[inputs]
kind = "signals"

[[inputs.signals]]
type = "sinusoid"
joint = "kappa1"
amplitude = 0.02
period = 0.5

[[inputs.signals]]
type = "step"
joint = 1
amplitude = 3.0
t_step = 0.05
"""
RUN = """
[run]
dt = 1e-3
t1 = 0.2
save_every = 10
"""


def write(tmp_path, text, name="run.toml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def params_1():
    return Params(mass=1.0, kb=0.2, ke=500.0, rest_length=[0.5], damping=[1.0, 0.01], gravity=9.81)


def test_writes_log_sidecar_and_plots_that_identify_reads(tmp_path, capsys):
    """The CSV has the identify columns (+ rates), matches simulate(), and the sidecar
    records the model, masses, gravity, dt and status; a second run needs --force."""
    config = write(tmp_path, BASE + SIGNALS + RUN)
    out = tmp_path / "out"
    assert cli.main(["simulate", str(config), "--out", str(out)]) == 0
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header == ["t", "d1", "kappa1", "tau1", "tau2", "dd1", "dkappa1"]
    meta = json.loads((out / "trajectory.json").read_text())
    assert meta["model"] == "pcc" and meta["n_sections"] == 1 and meta["dt"] == 1e-3
    assert meta["section_mass_kg"] == [1.0] and meta["gravity_m_s2"] == 9.81
    assert meta["status"]["code"] == 0 and meta["params"]["ke"] == [500.0]
    for name in ("lengths", "curvatures", "inputs_lengths", "inputs_curvatures", "shapes"):
        assert (out / f"{name}.png").stat().st_size > 1000
    log = io.load_log(out / "trajectory.csv")
    tau = lambda t, q, qd: jnp.stack([jnp.where(t >= 0.05, 3.0, 0.0), 0.02 * jnp.sin(2 * jnp.pi * t / 0.5)])
    ref = simulate(
        PCC(1), params_1(), jnp.array([0.5, 0.3]), jnp.zeros(2), tau, dt=1e-3, t1=0.2, save_every=10
    )
    np.testing.assert_allclose(np.asarray(log.q), np.asarray(ref.q), atol=1e-12)
    np.testing.assert_allclose(np.asarray(log.tau), np.asarray(ref.tau), atol=1e-12)

    assert cli.main(["simulate", str(config), "--out", str(out), "--quiet"]) == 2
    capsys.readouterr()
    assert cli.main(["simulate", str(config), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "trajectory.csv" in err and "--force" in err
    assert cli.main(["simulate", str(config), "--out", str(out), "--force", "--quiet"]) == 0


@pytest.mark.parametrize(
    "change, message",
    [
        (("[run]", "[run]\nspeed = 2"), "unknown keys ['speed']"),
        (("q0 = [0.5, 0.3]", "q0 = [0.5, 0.3, 1.0]"), "[initial] q0: expected 2 values"),
        (("q0 = [0.5, 0.3]", "q0 = [-0.5, 0.3]"), "section lengths must be positive"),
        (("dt = 1e-3", "dt = -1e-3"), "dt must be a positive number"),
        (("ke = 500.0", "ke = -500.0"), "ke"),
        (("joint = 1", "joint = 3"), "joint must be 1..2"),
        (('type = "step"', 'type = "ramp"'), "type must be one of"),
        (("period = 0.5", "period = 0.5\nfrequency = 2"), "unknown keys ['frequency']"),
        (('kind = "pcc"', 'kind = "cosserat"'), "kind must be one of"),
        (("save_every = 10", "save_every = 0"), "save_every must be a positive integer"),
        (("t1 = 0.2", "t1 = 0.2\n[extra]"), "unknown keys ['extra']"),
    ],
)
def test_config_errors_are_clear(tmp_path, capsys, change, message):
    config = write(tmp_path, (BASE + SIGNALS + RUN).replace(*change))
    assert cli.main(["simulate", str(config), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxsoft simulate: error:") and message in err, err
    assert not (tmp_path / "o").exists()


def test_params_file_from_identify_and_overrides(tmp_path):
    """params_file (JSON, as `jaxsoft identify` writes) supplies the fields, extra keys are
    ignored, and [params] entries override it."""
    (tmp_path / "params.json").write_text(
        json.dumps(
            {
                "mass": [2.0],
                "kb": [0.3],
                "ke": [400.0],
                "rest_length": [0.4],
                "damping": [0.5, 0.02],
                "gravity": 9.81,
                "stderr": {"kb": [0.01]},
            }
        )
    )
    text = 'params_file = "params.json"\n' + BASE.replace(
        "mass = 1.0\nkb = 0.2\nke = 500.0\nrest_length = 0.5\ndamping = [1.0, 0.01]\n", ""
    )
    spec = load_config(write(tmp_path, text.replace("gravity = 9.81", "gravity = 0.0") + RUN))
    p = spec["params"]
    assert float(p.mass[0]) == 2.0 and float(p.ke[0]) == 400.0 and float(p.gravity) == 0.0
    np.testing.assert_allclose(p.damping, [0.5, 0.02])


def test_failed_rollout_reports_and_suggests_smaller_dt(tmp_path, capsys):
    """Too large a step: exit 1, a message with the time and 'smaller dt', status in the sidecar."""
    stiff = BASE.replace("ke = 500.0", "ke = 5e5")
    config = write(
        tmp_path, stiff + RUN.replace("dt = 1e-3", "dt = 0.05").replace("save_every = 10", "save_every = 1")
    )
    out = tmp_path / "out"
    assert cli.main(["simulate", str(config), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "failed at t =" in err and "try a smaller dt (<=" in err
    assert json.loads((out / "trajectory.json").read_text())["status"]["code"] in (1, 2)


def test_table_inputs_and_computed_torque(tmp_path):
    """A CSV input table (t, tau1, tau2) and a computed-torque set point both run; the
    controller's error plots are written and the set point is reached."""
    t = np.linspace(0.0, 0.2, 5)
    rows = "\n".join(f"{a},{b},{c}" for a, b, c in zip(t, 2 * t, -t))
    (tmp_path / "tau.csv").write_text("t,tau1,tau2\n" + rows + "\n")
    table = BASE + '[inputs]\nkind = "table"\nfile = "tau.csv"\n' + RUN
    spec = load_config(write(tmp_path, table))
    np.testing.assert_allclose(spec["inputs"](0.1), [0.2, -0.1])

    ct = (
        BASE
        + '[inputs]\nkind = "computed_torque"\nkp = 400.0\nkv = 40.0\ntarget = [0.52, 0.5]\n'
        + RUN.replace("t1 = 0.2", "t1 = 0.5")
    )
    out = tmp_path / "ct"
    assert cli.main(["simulate", str(write(tmp_path, ct, "ct.toml")), "--out", str(out), "--quiet"]) == 0
    assert (out / "errors_lengths.png").exists() and (out / "errors_curvatures.png").exists()
    log = io.load_log(out / "trajectory.csv")
    np.testing.assert_allclose(np.asarray(log.q)[-1], [0.52, 0.5], atol=1e-3)
