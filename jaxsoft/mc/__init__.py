"""Monte-Carlo rollouts: sampled parameters, states and inputs; streamed, sharded statistics."""

from jaxsoft.mc.result import Failure as Failure
from jaxsoft.mc.run import MonteCarloResult as MonteCarloResult
from jaxsoft.mc.run import Progress as Progress
from jaxsoft.mc.run import load_trajectories as load_trajectories
from jaxsoft.mc.run import montecarlo as montecarlo
from jaxsoft.mc.sampling import Fixed as Fixed
from jaxsoft.mc.sampling import LogNormal as LogNormal
from jaxsoft.mc.sampling import Normal as Normal
from jaxsoft.mc.sampling import PerSample as PerSample
from jaxsoft.mc.sampling import Posterior as Posterior
from jaxsoft.mc.sampling import Uniform as Uniform
