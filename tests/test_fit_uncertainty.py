"""`fit`'s standard errors end to end: scaled by the residual variance (chi^2 / dof), so they
do not depend on the noise level the weights assume (issue 15: the coverage test gives the
true noise, where chi^2 / dof is about 1 and a missing scaling is invisible)."""

import numpy as np
from test_identify import MODEL, TRUE, clean_log, noisy

from jaxsoft import fit


def test_standard_errors_do_not_depend_on_the_assumed_noise_level():
    log = noisy(clean_log(), seed=3)
    sigma = np.asarray(log.meta["noise_std"])
    free = ("kb", "ke", "rest_length")
    true_noise = fit(log, model=MODEL, fixed=TRUE, init=TRUE, free=free, noise_std=sigma, open_loop=False)
    twice = fit(log, model=MODEL, fixed=TRUE, init=TRUE, free=free, noise_std=2 * sigma, open_loop=False)
    assert true_noise.converged and twice.converged
    chi2 = true_noise.metrics["chi2_per_dof"], twice.metrics["chi2_per_dof"]
    assert 0.8 < chi2[0] < 1.2
    np.testing.assert_allclose(chi2[1], chi2[0] / 4, rtol=1e-3)
    for name in free:
        np.testing.assert_allclose(getattr(twice.params, name), getattr(true_noise.params, name), rtol=1e-6)
        np.testing.assert_allclose(twice.std_error[name], true_noise.std_error[name], rtol=1e-3, err_msg=name)
