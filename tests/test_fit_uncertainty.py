"""`fit`'s standard errors end to end: scaled by the residual variance (chi^2 / dof), so they
do not depend on the noise level the weights assume (issue 15: the coverage test gives the
true noise, where chi^2 / dof is about 1 and a missing scaling is invisible)."""

import time

import numpy as np
from test_identify import MODEL, TRUE, clean_log, noisy

from jaxsoft import fit


def test_standard_errors_do_not_depend_on_the_assumed_noise_level():
    log = noisy(clean_log(), seed=3)
    sigma = np.asarray(log.meta["noise_std"])
    free = ("kb", "ke", "rest_length")
    begin = time.perf_counter()
    said = []
    true_noise = fit(log, model=MODEL, fixed=TRUE, init=TRUE, free=free, noise_std=sigma, open_loop=False,
                     progress=said.append)  # fmt: skip
    wall, timings = time.perf_counter() - begin, true_noise.timings
    assert said[0].startswith("output error (lm): ") and said[1].startswith("pass 1: ")
    assert not any("prediction" in line for line in said), said  # none asked for
    assert (
        0 < timings["initializer"] + timings["output_error"] + timings["predict"] <= timings["total"] <= wall
    )
    # A noise level assumed 2.1 times too small: chi^2/dof about 4.4, past the warning's 4.
    small = fit(log, model=MODEL, fixed=TRUE, init=TRUE, free=free, noise_std=sigma / 2.1, open_loop=False)
    assert true_noise.converged and small.converged
    chi2 = true_noise.metrics["chi2_per_dof"], small.metrics["chi2_per_dof"]
    assert 0.8 < chi2[0] < 1.2
    np.testing.assert_allclose(chi2[1], chi2[0] * 2.1**2, rtol=1e-3)
    for name in free:
        np.testing.assert_allclose(getattr(small.params, name), getattr(true_noise.params, name), rtol=1e-6)
        np.testing.assert_allclose(small.std_error[name], true_noise.std_error[name], rtol=1e-3, err_msg=name)
    far = [w for w in small.warnings if "far worse than the noise level" in w]
    assert len(far) == 1 and far[0].startswith(f"chi^2/dof = {chi2[1]:.3g}:"), small.warnings
    assert "noise_std set too small" in far[0] and "not converged" not in far[0]
    assert not any("far worse" in w for w in true_noise.warnings), true_noise.warnings
