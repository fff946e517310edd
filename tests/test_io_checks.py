"""Log input checks one by one (`jaxsoft/io.py`): each bad input ends in a `LogError` whose
message names the file and the problem, and each accepted variant is read correctly.

Companion of test_io.py, written from the survivors of a mutation run (issue 15). The
files have neutral names, and messages are checked on their specific phrase.
"""

import dataclasses
import json
import os
import re
import stat

import numpy as np
import pytest

from jaxsoft.io import (
    LogError,
    column_names,
    load_log,
    load_logs,
    sidecar_path,
    write_atomic,
    write_json,
    write_log,
)

N = 2


def arrays(T=30, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(T) * 0.01
    q = np.concatenate([0.3 + 0.01 * rng.normal(size=(T, N)), rng.normal(size=(T, N))], axis=1)
    return t, q, rng.normal(size=(T, 2 * N))


def csv_text(names, table):
    return "\n".join([",".join(names)] + [",".join(repr(float(x)) for x in row) for row in table]) + "\n"


def refused(path, sidecar=None):
    """The message of the `LogError` that loading `path` raises, with the paths cut out."""
    with pytest.raises(LogError) as info:
        load_log(path, sidecar=sidecar)
    message = str(info.value)
    for p in (path, sidecar, sidecar_path(path), path.with_suffix(".toml")):
        if p is not None:
            message = message.replace(str(p), "<file>")
    return message


# -- writing ----------------------------------------------------------------------------------


def test_write_atomic_gives_the_usual_mode_and_leaves_no_temporary_file(tmp_path):
    path = tmp_path / "sub" / "a.txt"
    umask = os.umask(0o022)
    try:
        write_atomic(path, "x")
    finally:
        os.umask(umask)
    assert path.read_text() == "x"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    write_atomic(path, b"\x00\x01", force=True)
    assert path.read_bytes() == b"\x00\x01"
    assert sorted(p.name for p in path.parent.iterdir()) == ["a.txt"]


def test_write_atomic_removes_its_temporary_file_on_failure(tmp_path):
    with pytest.raises(TypeError):
        write_atomic(tmp_path / "a.txt", 3.0)
    assert list(tmp_path.iterdir()) == []


def test_write_json_converts_numpy_values(tmp_path):
    write_json(tmp_path / "a.json", {"x": np.float32(1.5), "y": np.arange(3), "z": [np.int64(2)]})
    assert json.loads((tmp_path / "a.json").read_text()) == {"x": 1.5, "y": [0, 1, 2], "z": [2]}
    with pytest.raises(TypeError, match="cannot write object to JSON"):
        write_json(tmp_path / "b.json", {"x": object()})


@pytest.mark.parametrize(
    "change, message",
    [
        ({"t": np.zeros((30, 1))}, r"expected t \(T,\) and q \(T, 2N\), got \(30, 1\) and \(30, 4\)"),
        ({"q": np.zeros((29, 4))}, r"expected t \(T,\) and q \(T, 2N\)"),
        ({"q": np.zeros((31, 4)), "tau": np.zeros((31, 4))}, r"expected t \(T,\) and q \(T, 2N\)"),
        ({"q": np.zeros((30, 4, 1)), "tau": np.zeros((30, 4, 1))}, r"expected t \(T,\) and q \(T, 2N\)"),
        ({"q": np.zeros((30, 3))}, r"expected t \(T,\) and q \(T, 2N\)"),
        ({"tau": np.zeros((30, 2))}, r"tau must have the shape of q \(30, 4\), got \(30, 2\)"),
        ({"qd": np.zeros((30, 2))}, r"qd must have the shape of q \(30, 4\), got \(30, 2\)"),
        ({"metadata": {"n_sections": 3}}, "metadata n_sections = 3 but q has 2 sections"),
    ],
)
def test_write_log_checks_its_arguments(tmp_path, change, message):
    t, q, tau = arrays()
    kwargs = {"t": t, "q": q, "tau": tau} | change
    with pytest.raises(ValueError, match=message):
        write_log(tmp_path / "log.csv", **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_write_log_refuses_an_existing_sidecar_too(tmp_path):
    t, q, tau = arrays()
    (tmp_path / "log.json").write_text("{}")
    with pytest.raises(FileExistsError, match="log.json exists"):
        write_log(tmp_path / "log.csv", t, q, tau)
    assert not (tmp_path / "log.csv").exists()


def test_column_names_with_rates():
    assert column_names(2, with_rates=True) == [
        "t", "d1", "d2", "kappa1", "kappa2", "tau1", "tau2", "tau3", "tau4", "dd1", "dd2", "dkappa1", "dkappa2",
    ]  # fmt: skip


# -- reading: metadata --------------------------------------------------------------------------


def test_log_properties_from_the_sidecar(tmp_path):
    t, q, tau = arrays()
    meta = {"mass": 0.2, "gravity": 9.8, "measurement_noise": {"d_std_m": 1e-3, "kappa_std_per_m": 0.05}}
    write_log(tmp_path / "log.csv", t, q, tau, metadata=meta)
    log = load_log(tmp_path / "log.csv")
    np.testing.assert_array_equal(log.mass, [0.2, 0.2])
    assert log.gravity == 9.8
    np.testing.assert_array_equal(log.noise_std, [1e-3, 1e-3, 0.05, 0.05])
    assert log.dt == pytest.approx(0.01, rel=1e-12)
    assert log.qd is None and log.n_sections == N and log.source == str(tmp_path / "log.csv")


def test_log_is_immutable(tmp_path):
    t, q, tau = arrays()
    write_log(tmp_path / "log.csv", t, q, tau)
    with pytest.raises(dataclasses.FrozenInstanceError):
        load_log(tmp_path / "log.csv").t = t


def test_noise_std_list_and_missing_metadata(tmp_path):
    t, q, tau = arrays()
    write_log(tmp_path / "log.csv", t, q, tau, metadata={"noise_std": [1, 2, 3, 4]})
    log = load_log(tmp_path / "log.csv")
    np.testing.assert_array_equal(log.noise_std, [1, 2, 3, 4])
    assert log.mass is None and log.gravity is None
    (tmp_path / "log.json").unlink()
    log = load_log(tmp_path / "log.csv")  # no sidecar: sections from the columns
    assert log.meta == {} and log.noise_std is None and log.n_sections == N


@pytest.mark.parametrize(
    "meta, message",
    [
        ({"n_sections": True}, "n_sections must be a positive integer, got True"),
        ({"n_sections": 0}, "n_sections must be a positive integer, got 0"),
        ({"n_sections": 2.0}, "n_sections must be a positive integer, got 2.0"),
        ({"mass": [0.1, 0.1, 0.1], "n_sections": 2}, "section_mass_kg has 3 entries but n_sections = 2"),
        ({"mass": [0.1, 0.0]}, "section_mass_kg must be positive, got [0.1, 0.0]"),
        ({"section_mass_kg": [0.1, float("inf")]}, "section_mass_kg must be positive"),
        ({"gravity": [9.81]}, "gravity_m_s2 must be one number, got [9.81]"),
        ({"gravity_m_s2": float("nan")}, "gravity_m_s2 must be finite"),
        ({"mass": "heavy"}, "section_mass_kg must be a number or a list of numbers, got 'heavy'"),
        ({"units": "SI"}, "units must be a table of quantity -> unit, got 'SI'"),
        (
            {"units": {"kappa": "1/in"}},
            "unit '1/in' for kappa is not supported: use 1/m (or one of ['1/cm', '1/mm'])",
        ),
        ({"units": {"tau_length": "kN"}}, "unit 'kN' for tau_length is not supported: use N (or one of [])"),
        ({"noise_std": [1, 2]}, "noise_std has shape (2,), expected (4,) for the 2 sections of <file>"),
        ({"noise_std": [1, 2, 3, 4, 5]}, "noise_std has shape (5,), expected (4,)"),
        ({"mass": [0.1, 0.1, 0.1]}, "section_mass_kg has shape (3,), expected (2,) for the 2 sections"),
        ({"noise_std": ["a", 1, 1, 1]}, "noise_std must be numbers, got ['a', 1, 1, 1]"),
        ({"noise_std": [0.1, -0.1, 0.1, 0.1]}, "sidecar masses and noise levels must be finite and >= 0"),
        (
            {"measurement_noise": {"d_std_m": "x", "kappa_std_per_m": 1}},
            "measurement_noise values must be numbers",
        ),
    ],
)
def test_bad_metadata_is_refused(tmp_path, meta, message):
    t, q, tau = arrays()
    write_log(tmp_path / "log.csv", t, q, tau)
    (tmp_path / "log.json").write_text(json.dumps(meta))
    text = refused(tmp_path / "log.csv")
    assert text.startswith("<file>: ") and message in text, text


def test_unknown_quantities_and_si_spellings_in_units_are_accepted(tmp_path):
    t, q, tau = arrays()
    units = {"t": "s", "kappa": "m^-1", "tau_curvature": "Nm^2", "temperature": "K"}
    write_log(tmp_path / "log.csv", t, q, tau, metadata={"units": units})
    np.testing.assert_array_equal(load_log(tmp_path / "log.csv").q, q)


def test_units_are_converted_on_load_including_rates(tmp_path):
    t, q, tau = arrays()
    qd = np.ones_like(q)
    units = {"t": "ms", "d": "cm", "kappa": "1/mm"}
    write_log(tmp_path / "log.csv", 1e3 * t, q, tau, qd=qd, metadata={"units": units})
    log = load_log(tmp_path / "log.csv")
    np.testing.assert_allclose(log.t, t, rtol=1e-12)
    np.testing.assert_allclose(log.q[:, :N], 1e-2 * q[:, :N], rtol=1e-12)
    np.testing.assert_allclose(log.q[:, N:], 1e3 * q[:, N:], rtol=1e-12)
    np.testing.assert_allclose(log.qd[:, :N], 1e-2 / 1e-3, rtol=1e-12)  # cm/ms -> m/s
    np.testing.assert_allclose(log.qd[:, N:], 1e3 / 1e-3, rtol=1e-12)
    np.testing.assert_array_equal(log.tau, tau)


@pytest.mark.parametrize("units, factor", [({"d": "mm"}, [1e-3, 1.0]), ({"kappa": "1/mm"}, [1.0, 1e3])])
def test_rates_follow_a_length_or_curvature_unit_alone(tmp_path, units, factor):
    t, q, tau = arrays()
    write_log(tmp_path / "log.csv", t, q, tau, qd=np.ones_like(q), metadata={"units": units})
    log = load_log(tmp_path / "log.csv")
    np.testing.assert_allclose(log.qd, np.repeat(factor, N)[None, :] * np.ones_like(q), rtol=1e-12)


def test_noise_std_list_follows_the_section_count(tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(30) * 0.01
    q = np.concatenate([0.3 + 0.01 * rng.normal(size=(30, 3)), rng.normal(size=(30, 3))], axis=1)
    write_log(tmp_path / "log.csv", t, q, q, metadata={"noise_std": [1, 2, 3, 4, 5, 6]})
    np.testing.assert_array_equal(load_log(tmp_path / "log.csv").noise_std, [1, 2, 3, 4, 5, 6])


def test_any_suffix_but_npz_is_read_as_csv(tmp_path):
    t, q, tau = arrays()
    write_log(tmp_path / "log.csv", t, q, tau)
    (tmp_path / "log.csv").rename(tmp_path / "log.txt")
    np.testing.assert_array_equal(load_log(tmp_path / "log.txt").q, q)


NUMBER = r"(np\.float64\()?{}\)?"  # NumPy 2 may print scalars as np.float64(x)


@pytest.mark.parametrize("kind", ["repeated", "decreasing"])
def test_time_messages_give_the_two_stamps(tmp_path, kind):
    t, q, tau = arrays()
    t[6] = t[5] if kind == "repeated" else t[5] - 0.001
    message = refused(npz(tmp_path, t=t, q=q, tau=tau))
    stamps = rf"\(t = {NUMBER.format(re.escape(repr(float(t[5]))))} then {NUMBER.format(re.escape(repr(float(t[6]))))}\)"
    assert re.search(rf"time is {kind} at sample 6 {stamps}: times must increase strictly", message), message


def test_sidecar_given_explicitly_or_as_toml(tmp_path):
    t, q, tau = arrays()
    write_log(tmp_path / "log.csv", t, q, tau)
    (tmp_path / "log.json").unlink()
    (tmp_path / "log.toml").write_text("gravity = 1.5\n")
    assert load_log(tmp_path / "log.csv").gravity == 1.5
    (tmp_path / "other.json").write_text('{"gravity": 2.5}')
    assert load_log(tmp_path / "log.csv", sidecar=tmp_path / "other.json").gravity == 2.5
    with pytest.raises(FileNotFoundError, match="sidecar .*missing.json not found"):
        load_log(tmp_path / "log.csv", sidecar=tmp_path / "missing.json")
    with pytest.raises(FileNotFoundError, match="log .*none.csv not found"):
        load_log(tmp_path / "none.csv")
    (tmp_path / "log.toml").write_text("gravity = \n")
    assert refused(tmp_path / "log.csv").startswith("<file>: not valid TOML: ")
    (tmp_path / "log.toml").write_bytes(b"\xff\xfe")
    assert refused(tmp_path / "log.csv").startswith("<file>: not valid TOML: ")


def test_load_logs_needs_at_least_one():
    with pytest.raises(LogError, match="no log given"):
        load_logs([])


# -- reading: CSV -------------------------------------------------------------------------------


def test_rate_columns_are_read_and_must_be_complete(tmp_path):
    t, q, tau = arrays()
    qd = np.random.default_rng(1).normal(size=q.shape)
    names = column_names(N, with_rates=True)
    table = np.concatenate([t[:, None], q, tau, qd], axis=1)
    (tmp_path / "log.csv").write_text(csv_text(names, table))
    np.testing.assert_array_equal(load_log(tmp_path / "log.csv").qd, qd)
    (tmp_path / "log.csv").write_text(csv_text(names[:-1], table[:, :-1]))
    assert "line 1: rate columns incomplete, missing dkappa2" in refused(tmp_path / "log.csv")


def test_csv_structure_errors(tmp_path):
    t, q, tau = arrays()
    names = column_names(N)
    table = np.concatenate([t[:, None], q, tau], axis=1)
    path = tmp_path / "log.csv"
    path.write_text(csv_text(names + ["d1"], np.concatenate([table, table[:, 1:2]], axis=1)))
    assert "line 1: column 'd1' appears twice" in refused(path)
    path.write_text(csv_text(names + ["tau5"], np.concatenate([table, table[:, 1:2]], axis=1)))
    assert refused(path, sidecar=None).endswith("column 'tau5' exceeds the 2 sections of the sidecar")
    path.write_text(csv_text(names + ["dkappa3"], np.concatenate([table, table[:, 1:2]], axis=1)))
    assert "column 'dkappa3' exceeds the 2 sections" in refused(path)
    path.write_text(csv_text(names + ["d1x", "tau_sum"], np.concatenate([table, table[:, :2]], axis=1)))
    np.testing.assert_array_equal(load_log(path).q, q)  # not joint columns: ignored
    path.write_text(csv_text(["t"] + names[3:], table[:, [0, 3, 4, 5, 6, 7, 8]]))
    assert "no length columns d1, d2, ... in the header (and no sidecar n_sections)" in refused(path)
    path.write_bytes(b"t,d1\n\xff\n")
    assert refused(path).startswith("<file>: not a UTF-8 text file")


def test_blank_lines_keep_their_line_numbers(tmp_path):
    t, q, tau = arrays()
    lines = csv_text(column_names(N), np.concatenate([t[:, None], q, tau], axis=1)).splitlines()
    lines.insert(3, "")
    lines[5] = lines[5].replace(lines[5].split(",")[2], "oops", 1)
    (tmp_path / "log.csv").write_text("\n".join(lines) + "\n")
    assert "line 6, column 'd2': 'oops' is not a number" in refused(tmp_path / "log.csv")


def test_a_utf8_bom_and_spaces_in_the_header_are_accepted(tmp_path):
    t, q, tau = arrays()
    text = csv_text([f" {n} " for n in column_names(N)], np.concatenate([t[:, None], q, tau], axis=1))
    (tmp_path / "log.csv").write_bytes(b"\xef\xbb\xbf" + text.encode())
    np.testing.assert_array_equal(load_log(tmp_path / "log.csv").tau, tau)


# -- reading: NPZ -------------------------------------------------------------------------------


def npz(tmp_path, **arrays_):
    path = tmp_path / "log.npz"
    np.savez(path, **arrays_)
    return path


def test_npz_with_rates_is_read(tmp_path):
    t, q, tau = arrays()
    qd = np.ones_like(q)
    log = load_log(npz(tmp_path, t=t, q=q, tau=tau, qd=qd))
    np.testing.assert_array_equal(log.qd, qd)
    np.testing.assert_array_equal(log.t, t)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"tau": None}, "missing array 'tau' (found ['q', 't'])"),
        ({"q": np.array(["a"] * 4)}, "array 'q' is not numeric (dtype <U1)"),
        ({"t": np.zeros((30, 1))}, "'t' must be one-dimensional, got shape (30, 1)"),
        ({"q": np.zeros((29, 4))}, "'q' must have shape (30, 2N), got (29, 4)"),
        ({"q": np.zeros((30, 3))}, "'q' must have shape (30, 2N), got (30, 3)"),
        ({"q": np.zeros((30, 0))}, "'q' must have shape (30, 2N), got (30, 0)"),
        ({"q": np.zeros(30)}, "'q' must have shape (30, 2N), got (30,)"),
        ({"qd": np.zeros((30, 3))}, "'qd' must have shape (30, 2N), got (30, 3)"),
        ({"tau": np.zeros((30, 2))}, "'tau' and 'qd' must have the shape of 'q' (30, 4)"),
        ({"qd": np.zeros((30, 2))}, "'tau' and 'qd' must have the shape of 'q' (30, 4)"),
        ({"tau": "nan"}, "tau[3, 1] is nan (NaN or inf)"),
        ({"t": "inf"}, "t[3, 0] is inf (NaN or inf)"),
    ],
)
def test_bad_npz_is_refused(tmp_path, change, message):
    t, q, tau = arrays()
    data = {"t": t, "q": q, "tau": tau}
    for key, value in change.items():
        if value is None:
            del data[key]
        elif isinstance(value, str):
            data[key] = data[key].copy()
            data[key][(3,) if data[key].ndim == 1 else (3, 1)] = float(value)
        else:
            data[key] = value
    text = refused(npz(tmp_path, **data))
    assert text.startswith("<file>: ") and message in text, text


def test_unreadable_npz_and_section_count_mismatch(tmp_path):
    path = tmp_path / "log.npz"
    path.write_bytes(b"not a zip")
    assert refused(path).startswith("<file>: not a readable NPZ file (")
    t, q, tau = arrays()
    npz(tmp_path, t=t, q=q, tau=tau)
    (tmp_path / "log.json").write_text('{"n_sections": 3}')
    assert "the sidecar says n_sections = 3 but the log has 2 sections" in refused(path)


# -- reading: sampling --------------------------------------------------------------------------


def test_sampling_tolerance_allows_rounded_time_stamps_only(tmp_path):
    t, q, tau = arrays()
    path = tmp_path / "log.npz"
    rounded = t.copy()
    rounded[5] += 0.0009 * 0.01  # within 0.1 % of the step
    load_log(npz(tmp_path, t=rounded, q=q, tau=tau))
    rounded[5] += 0.0003 * 0.01
    message = refused(npz(tmp_path, t=rounded, q=q, tau=tau))
    assert "non-uniform sampling at sample 5 (step " in message
    assert "resample the log to a uniform rate first" in message
    assert path.exists()


def test_minimum_length_is_inclusive(tmp_path):
    t, q, tau = arrays(T=20)
    assert load_log(npz(tmp_path, t=t, q=q, tau=tau)).t.shape == (20,)
    assert "only 19 samples: too short to fit (need at least 20)" in refused(
        npz(tmp_path, t=t[:19], q=q[:19], tau=tau[:19])
    )


def test_zero_length_is_refused_but_any_positive_length_is_accepted(tmp_path):
    t, q, tau = arrays()
    q[:, 0] = 1e-9
    load_log(npz(tmp_path, t=t, q=q, tau=tau))
    q[7, 1] = 0.0
    assert "section length d2 = " in refused(npz(tmp_path, t=t, q=q, tau=tau))
    assert "<= 0 at sample 7" in refused(npz(tmp_path, t=t, q=q, tau=tau))
