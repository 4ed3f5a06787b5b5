"""modemap: approximate hybrid MPC with a mode-sequence map (Marcucci et al. 2017)."""
__version__ = "0.1.0"

from .condensing import CondensedQp, condense
from .polytope import Polytope
from .problem import MpcProblem
from .pwa import IllPosedSystemError, Mode, PwaSystem

__all__ = ["CondensedQp", "condense", "Polytope", "MpcProblem", "IllPosedSystemError", "Mode",
           "PwaSystem", "__version__"]
