"""What the fitted data show of each stiffness and dashpot (`jaxsoft.identify.visibility`)."""

import re

import numpy as np
import pytest

from jaxsoft.identify.parameterization import FreeSet
from jaxsoft.identify.visibility import (
    SILENT_SIGNAL_RATIO,
    signal_over_noise,
    unseen_entries,
    unseen_warnings,
)

T = 20000
SIGMA = np.array([1e-3, 1e-3, 0.02, 0.02])  # m, m, 1/m, 1/m: two sections
RNG = np.random.default_rng(0)


def measured(signal):
    return signal + RNG.normal(size=signal.shape) * SIGMA


def arm(length_amplitude, bend_level, bend_amplitude):
    """`(T, 4)`: lengths 0.3 m moving by `length_amplitude` (m), curvatures held at
    `bend_level` plus a sine of `bend_amplitude` (1/m)."""
    wave = np.sin(np.linspace(0, 40 * np.pi, T))[:, None]
    lengths = 0.3 + length_amplitude * wave * np.ones(2)
    bends = bend_level + bend_amplitude * wave * np.ones(2)
    return np.concatenate([lengths, bends], axis=1)


def test_signal_over_noise_takes_the_noise_out():
    # A sine of amplitude A has RMS A / sqrt(2); noise alone shows about nothing: the sample
    # variance's scatter, sqrt(2 / T) = 1 % of sigma^2 here, shows as up to about 0.15.
    amplitude = 5 * SIGMA
    q = measured(amplitude * np.sin(np.linspace(0, 40 * np.pi, T))[:, None] + 0.3)
    np.testing.assert_allclose(signal_over_noise(q, SIGMA), 5 / np.sqrt(2), rtol=0.03)
    assert np.all(signal_over_noise(measured(np.zeros((T, 4)) + 0.3), SIGMA) < 0.2)
    # About zero, a held level counts: a still bend of 3 noise stds shows kb.
    still = measured(np.zeros((T, 4)) + 3 * SIGMA)
    np.testing.assert_allclose(signal_over_noise(still, SIGMA, about_zero=True), 3, rtol=0.03)
    assert np.all(signal_over_noise(still, SIGMA) < 0.2)


def test_entries_on_a_still_coordinate_are_named_and_only_they():
    # Lengths still (the noise only), curvatures bent and moving: ke and the extension
    # dashpots cannot be told, kb and the bending dashpots can.
    logs = [measured(arm(0.0, 1.0, 0.2))]
    free = FreeSet(("kb", "ke", "rest_length", "loss_time"), 2)
    unseen = unseen_entries(free, logs, [SIGMA])
    assert [u.label for u in unseen] == ["ke[1]", "ke[2]", "loss_time[1]", "loss_time[2]"]
    assert [u.coordinate for u in unseen] == [0, 1, 0, 1]
    assert all(u.ratio < SILENT_SIGNAL_RATIO and not u.about_zero for u in unseen)
    (warning,) = unseen_warnings(free, logs, [SIGMA])
    assert warning.startswith("ke[1], ke[2], loss_time[1], loss_time[2] act on coordinates that show no signal")
    assert re.search(r"\(signal / noise: d1 0\.[01]\d, d2 0\.[01]\d; 0\.5 needed\)", warning), warning
    # With the rest lengths given, the stretch's level tells ke: only the dashpots are named.
    held = FreeSet(("kb", "ke", "damping"), 2)
    assert [u.label for u in unseen_entries(held, logs, [SIGMA])] == ["damping[1]", "damping[2]"]


def test_a_straight_still_arm_shows_no_bending_stiffness_but_a_held_bend_does():
    free = FreeSet(("kb", "ke", "rest_length", "damping"), 2)
    straight = [measured(arm(10 * SIGMA[0], 0.0, 0.0))]
    assert [u.label for u in unseen_entries(free, straight, [SIGMA])] == [
        "kb[1]", "kb[2]", "damping[3]", "damping[4]",
    ]  # fmt: skip
    held = [measured(arm(10 * SIGMA[0], 0.1, 0.0))]  # 5 noise stds of bend, still
    assert [u.label for u in unseen_entries(free, held, [SIGMA])] == ["damping[3]", "damping[4]"]


def test_a_curvature_named_by_its_level_and_its_motion_shows_both_ratios():
    # A held bend of 0.4 noise stds, still: kb (its level) and the bending dashpots (its
    # motion) are both named on each curvature, and the warning gives both ratios.
    free = FreeSet(("kb", "ke", "rest_length", "damping"), 2)
    (warning,) = unseen_warnings(free, [measured(arm(10 * SIGMA[0], 0.008, 0.0))], [SIGMA])
    assert warning.startswith("kb[1], kb[2], damping[3], damping[4] act on"), warning
    ratios = re.search(r"signal / noise: kappa1 (\S+), kappa1 level (\S+), kappa2 (\S+), kappa2 level (\S+);", warning)
    assert ratios, warning
    motion, level = np.array(ratios.groups(), float).reshape(2, 2).T
    assert np.all(motion < 0.2) and np.all((0.25 < level) & (level < 0.5)), (motion, level)


def test_a_coordinate_that_moves_in_any_fitted_log_counts():
    free = FreeSet(("kb", "ke", "rest_length", "damping"), 2)
    still, moving = measured(arm(0.0, 1.0, 0.2)), measured(arm(10 * SIGMA[0], 1.0, 0.2))
    assert unseen_entries(free, [still, moving], [SIGMA, SIGMA]) == []
    # Rows with NaN (frames the markers do not determine) are left out, not propagated.
    late = np.concatenate([still[: T // 2], moving[T // 2 :]])
    late[::7] = np.nan
    assert unseen_entries(free, [late], [SIGMA]) == []
    assert len(unseen_entries(free, [late[: T // 2]], [SIGMA])) == 4


@pytest.mark.parametrize("names", [("kb", "ke", "rest_length", "damping"), ("kb", "rest_length", "mass", "rayleigh")])
def test_moving_coordinates_give_no_warning(names):
    logs = [measured(arm(10 * SIGMA[0], 1.0, 0.2))]
    assert unseen_warnings(FreeSet(names, 2), logs, [SIGMA]) == []
