"""jaxsoft: differentiable dynamics and identification of planar extensible continuum arms."""

from jaxsoft.xla_flags import enable_small_loop_kernels as _enable_small_loop_kernels
from jaxsoft.xla_flags import use_one_pool_thread as _use_one_pool_thread

_use_one_pool_thread()  # before the opt-in below, which writes XLA_FLAGS
_enable_small_loop_kernels()

from jaxsoft import control as control
from jaxsoft import paper as paper
from jaxsoft.actuation import Actuation as Actuation
from jaxsoft.actuation import AxialForce as AxialForce
from jaxsoft.actuation import Chamber as Chamber
from jaxsoft.actuation import Channels as Channels
from jaxsoft.actuation import Couple as Couple
from jaxsoft.actuation import Tendon as Tendon
from jaxsoft.control import ComputedTorque as ComputedTorque
from jaxsoft.experiment import load_experiment as load_experiment
from jaxsoft.experiment import write_experiment as write_experiment
from jaxsoft.identify import FitResult as FitResult
from jaxsoft.identify import fit as fit
from jaxsoft.inputs import InputTable as InputTable
from jaxsoft.integrate import Status as Status
from jaxsoft.integrate import Trajectory as Trajectory
from jaxsoft.integrate import simulate as simulate
from jaxsoft.integrate import simulate_in_chunks as simulate_in_chunks
from jaxsoft.inversion import invert_markers as invert_markers
from jaxsoft.io import Log as Log
from jaxsoft.io import LogError as LogError
from jaxsoft.io import load_log as load_log
from jaxsoft.io import load_logs as load_logs
from jaxsoft.io import write_log as write_log
from jaxsoft.mc import montecarlo as montecarlo
from jaxsoft.models import PCC as PCC
from jaxsoft.models import ContinuumModel as ContinuumModel
from jaxsoft.models import EnergyTerms as EnergyTerms
from jaxsoft.models import Paper2007 as Paper2007
from jaxsoft.observe import Calibration as Calibration
from jaxsoft.observe import Joints as Joints
from jaxsoft.observe import Markers as Markers
from jaxsoft.observe import Pose as Pose
from jaxsoft.observe import observe as observe
from jaxsoft.params import Params as Params
