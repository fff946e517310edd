"""Identification: fit stiffness, rest lengths and damping to logs, with uncertainty.

`fit` runs the whole job; the pieces are public for use in your own code:
`make_problem` (logs -> `Problem`), `residuals` / `loss` (pure, jit-, vmap- and
grad-compatible in `Variables`), and the solvers (`levenberg_marquardt`,
`minimize_optax`); `select_damping` compares dissipation models.
"""

from jaxsoft.identify.experiment_predict import predict_experiment as predict_experiment
from jaxsoft.identify.fit import FitResult as FitResult
from jaxsoft.identify.fit import fit as fit
from jaxsoft.identify.metrics import Trace as Trace
from jaxsoft.identify.metrics import nrmse as nrmse
from jaxsoft.identify.observation_fit import ObservationFit as ObservationFit
from jaxsoft.identify.observation_fit import fit_experiment as fit_experiment
from jaxsoft.identify.problem import Problem as Problem
from jaxsoft.identify.problem import Variables as Variables
from jaxsoft.identify.problem import loss as loss
from jaxsoft.identify.problem import make_problem as make_problem
from jaxsoft.identify.problem import residuals as residuals
from jaxsoft.identify.selection import Selection as Selection
from jaxsoft.identify.selection import select_damping as select_damping
from jaxsoft.identify.solvers import Solution as Solution
from jaxsoft.identify.solvers import levenberg_marquardt as levenberg_marquardt
from jaxsoft.identify.solvers import minimize_optax as minimize_optax
