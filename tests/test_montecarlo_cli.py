"""`jaxsoft montecarlo`: outputs, refusal to overwrite, --resume, --force, bad run files."""

import json
import re

import numpy as np
import pytest

from jaxsoft.cli import main

RUN_FILE = """
[model]
kind = "pcc"
n_sections = 1

[params]
mass = [0.1]
kb = [0.05]
ke = [50.0]
rest_length = [0.3]
damping = 0.1

[distributions]
kb = { dist = "lognormal", sigma = 0.2 }

[initial]
q0 = [0.3, 0.5]
q0_dist = { dist = "normal", std = [0.0, 0.2] }

[inputs]
kind = "sinusoid"
joint = 2
period = 0.02
amplitude_dist = { dist = "uniform", low = 0.0, high = 0.01 }

[run]
n_samples = 24
dt = 1e-3
t1 = 0.02
save_every = 2
dtype = "float64"
batch_size = 8
chunk_size = 8
quantiles = [0.1, 0.5, 0.9]

[plots]
histograms = ["kappa1", "tip_z"]
"""


def test_montecarlo_command_writes_summary_statistics_and_plots(tmp_path, capsys):
    config = tmp_path / "mc.toml"
    config.write_text(RUN_FILE)
    out = tmp_path / "out"
    assert main(["montecarlo", str(config), "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_samples"] == 24 and summary["n_ok"] == 24
    assert summary["settings"]["n_chunks"] == 3
    assert set(summary["final"]) == {"d1", "kappa1", "tip_x", "tip_z"}
    stats = np.load(out / "statistics.npz")
    assert stats["mean"].shape == (11, 4) and stats["quantile_values"].shape == (3, 11, 4)
    for name in ("envelopes.png", "tip_path.png", "final_histograms.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    err = capsys.readouterr().err
    assert "3/3 chunks" in err and "rollouts/s" in err and "ETA" in err

    # An existing run is kept: refused without a flag; --resume finishes at once; --force redoes it.
    before = (out / "summary.json").read_bytes()
    assert main(["montecarlo", str(config), "--out", str(out)]) == 2
    assert "--resume" in capsys.readouterr().err and (out / "summary.json").read_bytes() == before
    assert main(["montecarlo", str(config), "--out", str(out), "--resume"]) == 0
    assert json.loads((out / "summary.json").read_text())["final"] == summary["final"]
    assert main(["montecarlo", str(config), "--out", str(out), "--force", "--samples", "16"]) == 0
    assert json.loads((out / "summary.json").read_text())["n_samples"] == 16


@pytest.mark.parametrize(
    "edit, message",
    [
        (("[run]", "[runs]"), "unknown keys"),
        (('kind = "pcc"', 'kind = "cosserat"'), "kind must be one of"),
        (('dist = "lognormal"', 'dist = "beta"'), r"\[distributions\] kb\.dist must be one of"),
        (('histograms = ["kappa1", "tip_z"]', 'histograms = ["kappa9"]'), "unknown channels"),
        (("n_samples = 24", "n_samples = 24\nsamples = 3"), r"\[run\]: unknown keys \['samples'\]"),
    ],
)
def test_bad_run_file_is_refused_with_a_clear_message(tmp_path, capsys, edit, message):
    config = tmp_path / "mc.toml"
    config.write_text(RUN_FILE.replace(*edit))
    assert main(["montecarlo", str(config), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxsoft montecarlo: error:")
    assert re.search(message, err), err


def _strict_json(path):
    def refuse(constant):
        raise ValueError(f"{path}: not strict JSON: {constant}")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_failed_rollouts_exit_1_with_first_failures_and_a_dt_hint(tmp_path, capsys):
    # ke 1e6x stiffer: omega dt >> 2.8 at dt = 1 ms, every RK4 rollout diverges.
    config = tmp_path / "mc.toml"
    config.write_text(RUN_FILE.replace("ke = [50.0]", "ke = [5e7]"))
    out = tmp_path / "out"
    assert main(["montecarlo", str(config), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "24/24 rollouts failed (24 nonfinite); first failures:" in err
    assert re.search(r"sample 0 failed at t = [0-9.e-]+ s \(step \d+\): the state diverged", err), err
    assert re.search(r"omega dt = [0-9.e+]+: try a smaller dt \(<= [0-9.e-]+ s\)", err), err
    assert "--allow-failures" in err
    assert "state_p0of1.npz" in err and "--resume" in err  # the checkpoint is explained
    summary = _strict_json(out / "summary.json")
    assert summary["n_ok"] == 0 and summary["final"]["kappa1"]["mean"] is None
    assert [f["sample"] for f in summary["first_failures"]] == list(range(20))
    assert {f["cause"] for f in summary["first_failures"]} == {"nonfinite"}
    assert all(0 < f["time_s"] <= 0.02 for f in summary["first_failures"])
    assert main(["montecarlo", str(config), "--out", str(out), "--force", "--allow-failures"]) == 0
    assert "24/24 rollouts failed" in capsys.readouterr().err


def test_quiet_run_prints_no_progress(tmp_path, capsys):
    config = tmp_path / "mc.toml"
    config.write_text(RUN_FILE)
    assert main(["montecarlo", str(config), "--samples", "8", "--out", str(tmp_path / "out"), "--quiet"]) == 0
    assert capsys.readouterr().err == ""
