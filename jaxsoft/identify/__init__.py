"""Identification: fit stiffness, rest lengths and damping to logs, with uncertainty."""

from jaxsoft.identify.fit import FitResult as FitResult
from jaxsoft.identify.fit import fit as fit
from jaxsoft.identify.fit import nrmse as nrmse
