"""The command line around the work: `--version`, `--quiet`, output folders checked before
any work, implausible logs refused, and SIGINT / SIGTERM stopping each command with one
line and exit code 130 / 143 (checkpoints intact)."""

import io
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from jaxsoft import cli, interrupts
from jaxsoft.io import Log, write_log
from jaxsoft.plausibility import PlausibilityError, check_log

ROOT = Path(__file__).resolve().parents[1]
SIMULATE = """
[model]
n_sections = 1
[params]
mass = 0.4
kb = 2.0
ke = 600.0
rest_length = 0.35
damping = [1.0, 0.05]
[inputs]
kind = "signals"
[[inputs.signals]]
type = "sinusoid"
joint = 2
amplitude = 0.5
period = 1.0
[run]
dt = 1e-3
t1 = {t1}
save_every = 10
"""
MONTECARLO = """
[model]
n_sections = 1
[params]
mass = 0.4
kb = 2.0
ke = 600.0
rest_length = 0.35
damping = [1.0, 0.05]
[distributions]
kb = {{ dist = "lognormal", sigma = 0.2 }}
[run]
n_samples = {n}
dt = 1e-3
t1 = {t1}
save_every = 50
batch_size = 8
chunk_size = 16
dtype = "float64"
"""


def arm_log(scale=1.0, mass=0.4, n=200, dt=0.02):
    """A plausible one-section log (lengths about 0.35 m), lengths multiplied by `scale`."""
    t = np.arange(n) * dt
    q = np.stack([(0.35 + 0.01 * np.sin(t)) * scale, 2.0 * np.sin(3 * t)], axis=1)
    tau = np.stack([5.0 + np.sin(t), 0.2 * np.cos(2 * t)], axis=1)
    meta = {"section_mass_kg": [mass], "gravity_m_s2": 9.81, "n_sections": 1}
    return Log(t=t, q=q, tau=tau, qd=None, meta=meta, source="arm.csv")


def write_arm_log(folder, scale=1.0):
    log = arm_log(scale)
    path = Path(folder) / "arm.csv"
    write_log(path, log.t, log.q, log.tau, metadata=log.meta)
    return path


def test_version(capsys):
    with pytest.raises(SystemExit) as stop:
        cli.main(["--version"])
    assert stop.value.code == 0 and capsys.readouterr().out.strip() == f"jaxsoft {cli.version()}"
    assert cli.version()[0].isdigit()


@pytest.mark.parametrize("code, leaves", [(0, False), (2, False), (130, True), (143, True)])
def test_the_command_leaves_at_once_only_when_stopped_by_a_signal(monkeypatch, code, leaves):
    left = []
    monkeypatch.setattr(cli, "main", lambda argv=None: code)
    monkeypatch.setattr(cli.os, "_exit", left.append)
    assert cli.command([]) == code
    assert left == ([code] if leaves else [])


# Plausibility: a log in mm labelled m, and its cousins.


def test_a_plausible_log_passes_silently():
    assert check_log(arm_log(), rest_length=[0.35]) == []


def test_lengths_in_mm_labelled_m_are_refused_naming_mm():
    with pytest.raises(PlausibilityError, match=r"lengths up to 360 m .* a log in mm labelled m"):
        check_log(arm_log(scale=1000.0))


def test_lengths_far_from_the_rest_lengths_are_refused():
    with pytest.raises(
        PlausibilityError, match=r"1e\+03 x the rest lengths \[0.0035\] m: the log in mm labelled"
    ):
        check_log(arm_log(scale=10.0), rest_length=[0.0035])  # a 3.5 mm arm logged in mm
    with pytest.raises(
        PlausibilityError, match=r"0.00101 x the rest lengths \[350.0\] m: the rest lengths in mm"
    ):
        check_log(arm_log(), rest_length=[350.0])
    check_log(arm_log(), rest_length=[0.3])  # 17 % off: fine


def test_bend_angles_of_many_turns_are_refused():
    log = arm_log()
    log = Log(t=log.t, q=log.q * [1.0, 100.0], tau=log.tau, qd=None, meta=log.meta, source="arm.csv")
    with pytest.raises(PlausibilityError, match=r"bend angles kappa d up to 7\d\.\d+ rad"):
        check_log(log)


def test_masses_in_grams_and_huge_forces_are_warned_about():
    (warning,) = check_log(arm_log(mass=400.0))
    assert "g labelled kg" in warning and "kg/m" in warning
    log = arm_log()
    log = Log(t=log.t, q=log.q, tau=log.tau * 1e6, qd=None, meta=log.meta, source="arm.csv")
    (warning,) = check_log(log)
    assert "inputs up to 6e+06 N" in warning and "weight (3.924 N)" in warning


def test_identify_refuses_a_mm_log_labelled_m_before_any_work(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("jaxsoft.identify.fit", lambda *a, **k: pytest.fail("the fit ran"))
    path = write_arm_log(tmp_path, scale=1000.0)
    assert cli.main(["identify", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxsoft identify: error: ") and "a log in mm labelled m" in err, err
    assert not (tmp_path / "out").exists()


# Output folders: checked before any work.


def test_identify_refuses_a_folder_with_metrics_but_no_params_before_the_fit(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("jaxsoft.identify.fit", lambda *a, **k: pytest.fail("the fit ran"))
    out = tmp_path / "out"
    out.mkdir()
    (out / "metrics.json").write_text("{}")
    assert cli.main(["identify", str(write_arm_log(tmp_path)), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "already holds metrics.json" in err and "--force" in err
    assert (out / "metrics.json").read_text() == "{}"


def _commands(tmp_path):
    (tmp_path / "sim.toml").write_text(SIMULATE.format(t1=0.1))
    (tmp_path / "mc.toml").write_text(MONTECARLO.format(n=16, t1=0.1))
    return {
        "simulate": (["simulate", str(tmp_path / "sim.toml")], "jaxsoft.integrate.simulate_in_chunks"),
        "montecarlo": (["montecarlo", str(tmp_path / "mc.toml")], "jaxsoft.mc.montecarlo"),
        "identify": (["identify", str(write_arm_log(tmp_path))], "jaxsoft.identify.fit"),
    }


@pytest.mark.parametrize("command", ["simulate", "montecarlo", "identify"])
def test_an_output_folder_that_cannot_be_created_is_refused_before_any_work(
    tmp_path, capsys, monkeypatch, command
):
    args, work = _commands(tmp_path)[command]
    monkeypatch.setattr(work, lambda *a, **k: pytest.fail("the work ran"))
    (tmp_path / "file").write_text("not a folder")
    assert cli.main(args + ["--out", str(tmp_path / "file" / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"jaxsoft {command}: error: output folder ") and "cannot be written" in err, err


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
@pytest.mark.parametrize("command", ["simulate", "montecarlo", "identify"])
def test_a_read_only_output_folder_is_refused_before_any_work(tmp_path, capsys, monkeypatch, command):
    args, work = _commands(tmp_path)[command]
    monkeypatch.setattr(work, lambda *a, **k: pytest.fail("the work ran"))
    out = tmp_path / "ro"
    out.mkdir(mode=0o500)
    try:
        assert cli.main(args + ["--out", str(out), "--quiet"]) == 2
    finally:
        out.chmod(0o700)
    assert "cannot be written" in capsys.readouterr().err


def test_quiet_silences_progress_but_not_results(tmp_path, capsys):
    (tmp_path / "mc.toml").write_text(MONTECARLO.format(n=16, t1=0.05))
    assert cli.main(["montecarlo", str(tmp_path / "mc.toml"), "--out", str(tmp_path / "q"), "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err == "" and "16/16 rollouts ok" in captured.out
    assert cli.main(["montecarlo", str(tmp_path / "mc.toml"), "--out", str(tmp_path / "v")]) == 0
    assert "rollouts/s" in capsys.readouterr().err


# Interrupts, in a subprocess: one line, exit code 128 + signal, checkpoints intact.


def _start(args, cwd):
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    proc = subprocess.Popen(
        [sys.executable, "-m", "jaxsoft.cli", *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )  # fmt: skip
    err = bytearray()

    def read():
        for chunk in iter(lambda: proc.stderr.read1(1024), b""):
            err.extend(chunk)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    return proc, err, reader


def _interrupt(args, ready, sig, cwd, timeout=240):
    """Run `jaxsoft ARGS`, send `sig` once `ready` shows on stderr; (exit code, stderr, seconds to exit)."""
    proc, err, reader = _start(args, cwd)
    deadline = time.monotonic() + timeout
    while ready.encode() not in err:
        assert proc.poll() is None, f"ended before {ready!r}: {err.decode()}"
        assert time.monotonic() < deadline, err.decode()
        time.sleep(0.05)
    sent = time.monotonic()
    proc.send_signal(sig)
    code = proc.wait(timeout=timeout)
    reader.join(timeout=10)
    return code, err.decode(), time.monotonic() - sent


def _one_line(stderr, command, name):
    """The last stderr line is the interrupt's, and it is the only line after the signal."""
    assert "Traceback" not in stderr, stderr
    last = stderr.rstrip("\n").split("\n")[-1]
    assert last.startswith(f"jaxsoft {command}: stopped by {name}; "), stderr
    return last


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupting_simulate(tmp_path, sig, code):
    (tmp_path / "sim.toml").write_text(SIMULATE.format(t1=2000.0))
    exit_code, err, _ = _interrupt(["simulate", "sim.toml", "--out", "out"], "simulate:", sig, tmp_path)
    assert exit_code == code, err
    line = _one_line(err, "simulate", sig.name)
    assert "nothing written" in line and "rerun" in line
    assert not (tmp_path / "out" / "trajectory.csv").exists()


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupting_identify(tmp_path, sig, code):
    job = ROOT / "identify" / "synthetic_pcc.toml"
    args = ["identify", "--config", str(job), "--out", "out"]
    exit_code, err, _ = _interrupt(args, "free kb", sig, tmp_path)
    assert exit_code == code, err
    assert "nothing written" in _one_line(err, "identify", sig.name)
    assert not (tmp_path / "out" / "params.json").exists()


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupting_montecarlo_keeps_the_checkpoint_and_resumes(tmp_path, sig, code):
    (tmp_path / "mc.toml").write_text(MONTECARLO.format(n=256, t1=0.5))
    args = ["montecarlo", "mc.toml", "--out", "out"]
    exit_code, err, _ = _interrupt(args, "] 1/16 chunks", sig, tmp_path)  # once a chunk is kept
    assert exit_code == code, err
    line = _one_line(err, "montecarlo", sig.name)
    assert "finished chunks are kept in out" in line and "--resume" in line, line
    assert list((tmp_path / "out").glob("state_p0of1.npz"))
    if sig == signal.SIGTERM:  # the checkpoint is intact: the run resumes and completes
        done = subprocess.run(
            [sys.executable, "-m", "jaxsoft.cli", *args, "--resume", "--quiet"], cwd=tmp_path, check=False,
            env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True, timeout=600,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        assert json.loads((tmp_path / "out" / "summary.json").read_text())["n_ok"] == 256


def test_a_swallowed_interrupt_stops_at_the_next_progress_line():
    """Python drops an exception raised inside a garbage-collector callback (the signal can
    land there): the signal is kept, and the next progress line raises it again."""
    from jaxsoft.commands import _progress

    try:
        cli._raise_for(signal.SIGTERM, None)
    except cli.Terminated:
        pass  # swallowed
    try:
        with pytest.raises(cli.Terminated):
            _progress.Progress(quiet=True)("the next stage")
    finally:
        interrupts.PENDING.clear()


def test_a_swallowed_interrupt_stops_a_simulation_at_its_next_chunk():
    """The rollout's chunk reports are progress lines too, quiet or not: a signal swallowed
    during the compile (CI saw `simulate` run its 2e6 steps to the end and exit 0) stops
    the run at the next chunk."""
    from jaxsoft.commands.simulate import _progress as chunk_report

    stream = io.StringIO()
    chunk_report(stream, 10.0)(0.5)
    assert "50.0%" in stream.getvalue()
    try:
        cli._raise_for(signal.SIGINT, None)
    except KeyboardInterrupt:
        pass  # swallowed
    try:
        for quiet in (False, True):
            with pytest.raises(KeyboardInterrupt):
                chunk_report(stream, 10.0, quiet)(0.55)
    finally:
        interrupts.PENDING.clear()
    assert "55.0%" not in stream.getvalue()


def test_a_swallowed_interrupt_stops_a_monte_carlo_run_at_its_next_report():
    """The same for `montecarlo`'s reports (every chunk, and every 2 s of a compiled call),
    with its progress bar or `--quiet`."""
    from jaxsoft.commands.montecarlo import chunk_reports
    from jaxsoft.mc.progress import Progress

    info = Progress(1, 4, 256, 1024, 3.0, 85.0, 9.0, 0.0)
    chunk_reports(False)(info)
    try:
        cli._raise_for(signal.SIGTERM, None)
    except cli.Terminated:
        pass  # swallowed
    try:
        for talk in (True, False):
            with pytest.raises(cli.Terminated):
                chunk_reports(talk)(info)
    finally:
        interrupts.PENDING.clear()


def test_a_signal_during_a_checkpoint_write_waits_for_the_file(tmp_path):
    """CI saw a SIGINT land inside numpy's archive writer: its clean-up raised "Can't close
    the ZIP file while there is an open writing handle" in the signal's place (exit 2, not
    130). The write now holds the signal: the file is whole, then the signal is raised."""
    from jaxsoft.mc import storage

    path = tmp_path / "state.npz"
    real_write = storage.write_atomic

    def signalled_write(*args, **kwargs):
        cli._raise_for(signal.SIGINT, None)  # kept, not raised, inside the write
        real_write(*args, **kwargs)

    try:
        with pytest.MonkeyPatch.context() as patch, pytest.raises(KeyboardInterrupt):
            patch.setattr(storage, "write_atomic", signalled_write)
            storage.save_npz(path, {"x": np.arange(3.0)})
        assert not interrupts.holding()
        np.testing.assert_array_equal(np.load(path)["x"], np.arange(3.0))
    finally:
        interrupts.PENDING.clear()
    with pytest.raises(KeyboardInterrupt):  # outside a write, the handler raises at once
        cli._raise_for(signal.SIGINT, None)
    interrupts.PENDING.clear()


def test_a_swallowed_interrupt_prints_no_traceback_but_other_unraisables_do():
    """Python reports the swallowed exception ("Exception ignored in ...") through
    `sys.unraisablehook`: ours stays silent about a signal kept in PENDING, and passes
    everything else on."""
    import types

    seen = []
    hook = cli._quiet_swallowed_stop(seen.append)

    def unraisable(exc):
        return types.SimpleNamespace(exc_value=exc, exc_type=type(exc), exc_traceback=None, object=None)

    interrupts.PENDING.append(KeyboardInterrupt)
    try:
        hook(unraisable(KeyboardInterrupt()))
        hook(unraisable(cli.Terminated()))
        assert seen == []
        other = unraisable(RuntimeError("a real bug"))
        hook(other)
        assert seen == [other]
    finally:
        interrupts.PENDING.clear()
    stray = unraisable(KeyboardInterrupt())
    hook(stray)  # not one of ours: no signal was received
    assert seen[-1] is stray
