"""The paper's physics: the tire and quarter-car model, eqs. (1)-(14), and its parameters.

Pure functions of ``(x, u, params)``, no I/O: :mod:`tirevs.model.equations` holds the
equations, :mod:`tirevs.model.params` the parameters and their packed layout. Both are
re-exported here (``from tirevs import model; model.effective_radius(...)``).
"""

from tirevs.model import equations, params
from tirevs.model.equations import *  # noqa: F403
from tirevs.model.params import *  # noqa: F403

__all__ = [*equations.__all__, *params.__all__]
