from jaxsoft.models.base import ContinuumModel as ContinuumModel
from jaxsoft.models.base import EnergyTerms as EnergyTerms
from jaxsoft.models.paper2007 import Paper2007 as Paper2007
from jaxsoft.models.pcc import PCC as PCC
