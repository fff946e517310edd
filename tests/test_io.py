"""Logs in and out: round trips, sidecars, units, and malformed input ending in LogError."""

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxsoft.io import LogError, column_names, load_log, load_logs, write_log

N = 3


def sample_arrays(T=40, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(T) * 0.01
    q = np.concatenate([0.35 + 0.01 * rng.normal(size=(T, N)), rng.normal(size=(T, N))], axis=1)
    tau = rng.normal(size=(T, 2 * N))
    return t, q, tau


def test_round_trip_is_exact_and_sidecar_written(tmp_path):
    t, q, tau = sample_arrays()
    qd = np.random.default_rng(3).normal(size=q.shape)
    path = tmp_path / "log.csv"
    write_log(path, t, q, tau, qd=qd, metadata={"section_mass_kg": [0.1, 0.2, 0.3], "gravity_m_s2": 9.81})
    log = load_log(path)
    np.testing.assert_array_equal(log.t, t)
    np.testing.assert_array_equal(log.q, q)
    np.testing.assert_array_equal(log.tau, tau)
    np.testing.assert_array_equal(log.qd, qd)
    np.testing.assert_array_equal(log.mass, [0.1, 0.2, 0.3])
    assert log.gravity == 9.81 and log.n_sections == N
    assert json.loads((tmp_path / "log.json").read_text())["n_sections"] == N


def test_write_refuses_to_overwrite_without_force(tmp_path):
    t, q, tau = sample_arrays()
    write_log(tmp_path / "a.csv", t, q, tau)
    with pytest.raises(FileExistsError):
        write_log(tmp_path / "a.csv", t, q, tau)
    write_log(tmp_path / "a.csv", t, q, 2 * tau, force=True)
    np.testing.assert_array_equal(load_log(tmp_path / "a.csv").tau, 2 * tau)


def test_column_order_free_extra_columns_ignored(tmp_path):
    t, q, tau = sample_arrays()
    names = column_names(N)
    table = np.concatenate([t[:, None], q, tau, np.ones((t.size, 1))], axis=1)
    order = np.random.default_rng(0).permutation(len(names) + 1)
    header = names + ["temperature"]
    lines = [",".join(header[i] for i in order)] + [
        ",".join(repr(float(row[i])) for i in order) for row in table
    ]
    (tmp_path / "x.csv").write_text("\n".join(lines) + "\n")
    log = load_log(tmp_path / "x.csv")
    np.testing.assert_array_equal(log.q, q)
    np.testing.assert_array_equal(log.tau, tau)


def test_npz_and_toml_sidecar(tmp_path):
    t, q, tau = sample_arrays()
    np.savez(tmp_path / "x.npz", t=t, q=q, tau=tau)
    (tmp_path / "x.toml").write_text('n_sections = 3\nsection_mass_kg = [0.1, 0.1, 0.1]\n[units]\nd = "mm"\n')
    log = load_log(tmp_path / "x.npz")
    np.testing.assert_allclose(log.q[:, :N], q[:, :N] * 1e-3)  # mm converted to m
    np.testing.assert_array_equal(log.q[:, N:], q[:, N:])


def test_cosserat_sidecar_keys_are_understood():
    log = load_log("data/cosserat_rod_chirp.csv")
    assert log.n_sections == 3 and log.q.shape == (2001, 6)
    np.testing.assert_allclose(log.noise_std, [5e-4] * 3 + [0.02] * 3)
    assert log.mass.shape == (3,) and log.gravity == 9.81


def test_unsupported_unit_is_refused(tmp_path):
    t, q, tau = sample_arrays()
    write_log(tmp_path / "u.csv", t, q, tau, metadata={"units": {"d": "inch"}})
    with pytest.raises(LogError, match="inch"):
        load_log(tmp_path / "u.csv")


def test_joint_fit_needs_equal_section_counts(tmp_path):
    t, q, tau = sample_arrays()
    write_log(tmp_path / "a.csv", t, q, tau)
    write_log(tmp_path / "b.csv", t, q[:, [0, 1, 3, 4]], tau[:, :4])
    with pytest.raises(LogError, match="disagree"):
        load_logs([tmp_path / "a.csv", tmp_path / "b.csv"])


# -- malformed logs: every one ends in LogError naming the problem -------------------------


def good_csv_lines(T=30):
    t, q, tau = sample_arrays(T)
    table = np.concatenate([t[:, None], q, tau], axis=1)
    return [",".join(column_names(N))] + [",".join(repr(float(x)) for x in row) for row in table]


def corrupt(kind, data):
    """A malformed CSV text (and sidecar dict or None) and the words the error must contain."""
    lines = good_csv_lines()
    names = column_names(N)
    sidecar = {"n_sections": N}
    row = data.draw(st.integers(1, len(lines) - 1))
    col = data.draw(st.integers(0, len(names) - 1))
    if kind == "missing_column":
        drop = data.draw(st.integers(1, len(names) - 1))
        lines = [",".join(c for j, c in enumerate(line.split(",")) if j != drop) for line in lines]
        expect = [f"line 1: missing column(s) {names[drop]} for {N} sections"]
    elif kind == "renamed_column":
        new = lines[0].split(",")
        renamed = data.draw(st.integers(0, len(names) - 1))
        new[renamed] = new[renamed].upper() + "_x"
        lines[0] = ",".join(new)
        expect = [f"line 1: missing column(s) {names[renamed]} for {N} sections"]
    elif kind in ("nan", "inf", "text"):
        cells = lines[row].split(",")
        cells[col] = {
            "nan": "nan",
            "inf": "-inf",
            "text": data.draw(st.sampled_from(["abc", "1.2.3", "--", "0x"])),
        }[kind]
        lines[row] = ",".join(cells)
        problem = "is not a number" if kind == "text" else "is not finite"
        expect = [f"line {row + 1}, column {names[col]!r}: {cells[col]!r} {problem}"]
    elif kind == "shuffled_times":
        body = lines[1:]
        i = data.draw(st.integers(0, len(body) - 2))
        body[i], body[i + 1] = body[i + 1], body[i]
        lines = [lines[0]] + body
        expect = [f"time is decreasing at sample {i + 1} "]
    elif kind == "repeated_time":
        i = data.draw(st.integers(1, len(lines) - 2))
        lines.insert(i + 1, lines[i])
        expect = [f"time is repeated at sample {i} "]
    elif kind == "non_uniform":
        body = lines[1:]
        gap = data.draw(st.integers(1, len(body) - 2))
        del body[gap]
        lines = [lines[0]] + body
        expect = [f"non-uniform sampling at sample {gap} "]
    elif kind == "wrong_sections":
        n = data.draw(st.sampled_from([1, 2, 4, 5]))
        sidecar = {"n_sections": n}
        expect = [f"missing column(s) d{N + 1}"] if n > N else [f"exceeds the {n} sections of the sidecar"]
    elif kind == "negative_length":
        cells = lines[row].split(",")
        d = data.draw(st.integers(1, N))
        cells[d] = "-0.1"
        lines[row] = ",".join(cells)
        expect = [f"section length d{d} = ", f"<= 0 at sample {row - 1}"]
    elif kind == "empty":
        lines = data.draw(st.sampled_from([[], [""], ["   "]]))
        expect = ["empty file"]
    elif kind == "header_only":
        lines = lines[:1]
        expect = ["no samples after the header"]
    elif kind == "truncated":
        cut = data.draw(st.integers(1, lines[row].rfind(",")))  # at least the last field goes
        lines = lines[:row] + [lines[row][:cut]]
        expect = [f"line {row + 1}: ", f"fields, the header has {len(names)}"]
    elif kind == "too_short":
        lines = lines[:5]
        expect = ["only 4 samples: too short"]
    elif kind == "bad_sidecar":
        sidecar, phrase = data.draw(st.sampled_from(sorted(BAD_SIDECARS.items())))
        expect = [phrase]
    else:
        raise AssertionError(kind)
    return "\n".join(lines) + ("\n" if lines else ""), sidecar, expect


# Sidecar texts and the phrase each error must contain.
BAD_SIDECARS = {
    "{not json": "not valid JSON",
    '{"n_sections": "three"}': "n_sections must be a positive integer, got 'three'",
    '{"section_mass_kg": [1, -1, 1]}': "section_mass_kg must be positive",
    '{"gravity_m_s2": "g"}': "gravity_m_s2 must be a number",
    "[1, 2]": "expected an object of metadata keys, got list",
    '{"section_mass_kg": [1, 2]}': f"section_mass_kg has shape (2,), expected ({N},)",
}


KINDS = [
    "missing_column",
    "renamed_column",
    "nan",
    "inf",
    "text",
    "shuffled_times",
    "repeated_time",
    "non_uniform",
    "wrong_sections",
    "negative_length",
    "empty",
    "header_only",
    "truncated",
    "too_short",
    "bad_sidecar",
]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(KINDS), data=st.data())
def test_malformed_logs_raise_log_error_and_leave_files_untouched(tmp_path, kind, data):
    text, sidecar, expect = corrupt(kind, data)
    # Neutral file names, and the paths cut out of the message: the phrase must come from
    # the check itself, not from a word that happens to be in a file or folder name.
    log_path = tmp_path / "log.csv"
    side_path = tmp_path / "log.json"
    log_path.write_text(text)
    side_path.write_text(sidecar if isinstance(sidecar, str) else json.dumps(sidecar))
    before = (log_path.read_bytes(), side_path.read_bytes())
    with pytest.raises(LogError) as info:
        load_log(log_path)
    message = str(info.value)
    named = side_path if kind == "bad_sidecar" else log_path
    assert message.startswith(f"{named}: "), message
    rest = message.replace(str(side_path), "<sidecar>").replace(str(log_path), "<log>")
    for phrase in expect:
        assert phrase in rest, (kind, phrase, message)
    assert (log_path.read_bytes(), side_path.read_bytes()) == before


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_constant_time_stamps_are_refused_naming_the_time_column_and_sample(tmp_path, suffix):
    """A time column that never advances would give dt = 0: refused at its first sample."""
    t, q, tau = sample_arrays()
    t = np.full_like(t, 0.5)
    path = tmp_path / f"log{suffix}"
    if suffix == ".csv":
        write_log(path, t, q, tau)
    else:
        np.savez(path, t=t, q=q, tau=tau)
    with pytest.raises(LogError) as info:
        load_log(path)
    message = str(info.value)
    assert message.startswith(f"{path}: time is repeated at sample 1 (t = "), message
    assert message.endswith("): times must increase strictly"), message
