"""Sidecars found by the lookup rule (`jaxsoft.io.find_sidecar`): a given file, else
`<log>.json`, else `<log>.toml`; `--sidecar` for `jaxsoft identify` and `predict`, and a
`sidecar` key per log in jobs. One-section arm of test_identify.py."""

import json

import numpy as np
import pytest
from test_identify import TRUE, clean_log, noisy

from jaxsoft.cli import main
from jaxsoft.commands.identify import load_job
from jaxsoft.io import LogError, find_sidecar, load_log, load_logs, write_log
from jaxsoft.schema import ConfigError


def write_arm(folder, name="run1"):
    """The arm's noisy log at `folder/name.csv` with no sidecar beside it."""
    t, q, tau = clean_log()
    log = noisy((t, q, tau), 3)
    path = folder / f"{name}.csv"
    write_log(path, log.t, log.q, log.tau)
    path.with_suffix(".json").unlink()
    return path, np.asarray(log.meta["noise_std"])


def test_lookup_order_given_then_json_then_toml_then_none(tmp_path):
    t, q, tau = clean_log()
    path = tmp_path / "a.csv"
    write_log(path, t, q, tau, metadata={"gravity_m_s2": 1.0})
    path.with_suffix(".toml").write_text("gravity_m_s2 = 2.0\n")
    (tmp_path / "meta.toml").write_text("gravity_m_s2 = 3.0\n")
    assert load_log(path, sidecar=tmp_path / "meta.toml").gravity == 3.0
    assert find_sidecar(path) == path.with_suffix(".json")
    assert load_log(path).gravity == 1.0
    path.with_suffix(".json").unlink()
    assert load_log(path).gravity == 2.0
    path.with_suffix(".toml").unlink()
    assert find_sidecar(path) is None
    assert load_log(path).gravity is None


def test_a_given_sidecar_must_exist_and_be_json_or_toml(tmp_path):
    path, _ = write_arm(tmp_path)
    with pytest.raises(
        FileNotFoundError, match=r"sidecar .*nowhere\.json not found \(given for .*run1\.csv\)"
    ):
        load_log(path, sidecar=tmp_path / "nowhere.json")
    (tmp_path / "meta.yaml").write_text("gravity_m_s2: 1.0\n")
    with pytest.raises(LogError, match=r"meta\.yaml of .*run1\.csv: .*\.json or \.toml \(got \.yaml\)"):
        load_log(path, sidecar=tmp_path / "meta.yaml")
    (tmp_path / "meta.json").write_text("gravity_m_s2 = 1.0\n")  # TOML text in a .json file
    with pytest.raises(LogError, match=r"meta\.json: not valid JSON"):
        load_log(path, sidecar=tmp_path / "meta.json")
    with pytest.raises(ValueError, match="one sidecars entry per log"):
        load_logs([path, path], sidecars=[None])


def test_job_logs_take_a_sidecar_each_relative_to_the_job(tmp_path):
    job = tmp_path / "jobs" / "job.toml"
    job.parent.mkdir()
    job.write_text(
        'logs = ["../a.csv", { path = "../b.csv", sidecar = "../meta/b.toml" }]\n'
        'validate = [{ path = "/abs/c.csv", sidecar = "/abs/c.json" }]\n'
    )
    values = load_job(job)
    assert values["logs"] == [str(tmp_path / "a.csv"), str(tmp_path / "b.csv")]
    assert values["log_sidecars"] == [None, str(tmp_path / "meta" / "b.toml")]
    assert values["validate"] == ["/abs/c.csv"] and values["validate_sidecars"] == ["/abs/c.json"]
    for bad in (
        '{ path = "b.csv", meta = "b.toml" }',
        '{ sidecar = "b.toml" }',
        "3",
        '{ path = "b.csv", sidecar = 1 }',
    ):
        job.write_text(f'logs = ["a.csv", {bad}]\n')
        with pytest.raises(ConfigError, match=r"logs #2 must be a path or a table \{ path = "):
            load_job(job)
    job.write_text('logs = ["a.csv", { path = "a.csv" }]\n')
    with pytest.raises(ConfigError, match="must be distinct"):
        load_job(job)


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    """The arm's log in `logs/`, its sidecar (noise 3x the true level) in `meta/`, and the
    true parameters as a params.json."""
    folder = tmp_path_factory.mktemp("arm")
    (folder / "logs").mkdir()
    (folder / "meta").mkdir()
    path, noise = write_arm(folder / "logs")
    sidecar = folder / "meta" / "run1_meta.toml"
    sidecar.write_text(f"section_mass_kg = [0.4]\nnoise_std = {json.dumps((3 * noise).tolist())}\n")
    params = folder / "params.json"
    fields = {name: np.atleast_1d(np.asarray(getattr(TRUE, name))).tolist() for name in ("mass", "kb", "ke")}
    fields |= {"rest_length": [0.35], "damping": [1.0, 0.05], "gravity": 9.81}
    params.write_text(json.dumps(fields | {"model": "PCC", "n_sections": 1}))
    return folder, path, sidecar, 3 * noise


def test_predict_reads_the_given_sidecar(arm, tmp_path):
    folder, path, sidecar, noise = arm
    out = tmp_path / "out"
    args = ["predict", "--params", str(folder / "params.json"), str(path), "--out", str(out), "--no-plots"]
    assert main(args + ["--sidecar", str(sidecar)]) == 0
    (entry,) = json.loads((out / "predictions.json").read_text())["predictions"]
    # RMSE over noise uses the sidecar's noise level (3x the true one), not an estimate
    np.testing.assert_allclose(
        np.asarray(entry["rmse"]) / np.asarray(entry["rmse_over_noise"]), noise, rtol=1e-12
    )


def test_sidecar_flags_are_checked_before_any_work(arm, tmp_path, capsys):
    folder, path, sidecar, _ = arm
    out = tmp_path / "out"
    predict = ["predict", "--params", str(folder / "params.json"), str(path), "--out", str(out)]
    assert main(predict + ["--sidecar", str(folder / "meta" / "none.toml")]) == 2
    assert "sidecar" in capsys.readouterr().err and not out.exists()
    assert main(predict + ["--sidecar", str(sidecar), "--sidecar", str(sidecar)]) == 2
    assert "--sidecar given 2 times for 1 LOGs" in capsys.readouterr().err
    assert main(["identify", str(path), "--out", str(out), "--sidecar", str(folder / "meta" / "m.yaml")]) == 2
    assert ".json or .toml (got .yaml)" in capsys.readouterr().err and not out.exists()
    job = tmp_path / "job.toml"
    job.write_text(f'logs = ["{path}"]\n')
    assert main(["identify", "--config", str(job), "--out", str(out), "--sidecar", str(sidecar)]) == 2
    assert "--sidecar is for LOG arguments" in capsys.readouterr().err


def test_identify_takes_the_job_sidecar(arm, tmp_path):
    """Masses are neither free nor fixed: only the sidecar in the job gives them."""
    _, path, sidecar, _ = arm
    job = tmp_path / "job.toml"
    job.write_text(
        f'logs = [{{ path = "{path}", sidecar = "{sidecar}" }}]\nfree = ["kb"]\n'
        "[fixed]\nke = 600.0\nrest_length = 0.35\ndamping = [1.0, 0.05]\n[fit]\nmax_iter = 2\nopen_loop = false\n"
    )
    out = tmp_path / "out"
    assert main(["identify", "--config", str(job), "--out", str(out), "--no-plots", "--quiet"]) == 0
    params = json.loads((out / "params.json").read_text())
    assert params["mass"] == [0.4] and abs(params["kb"][0] / 2.0 - 1) < 0.05
