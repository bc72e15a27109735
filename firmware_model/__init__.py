"""The controller's numerics as they run on the ECU: numpy and numba only.

Table 2 damper map and its inverse, the sensor signal chain, OSMC, the fuzzy
gain, AFFOSMC and the baseline laws, all behind one compiled step::

    step(t_s, dt_s, inputs, params, state, out)
"""

from . import layout
from .controller import step
from .damper_map import phi, phi_inv
from .params import DEFAULT_GAINS, make_params

__all__ = ["DEFAULT_GAINS", "layout", "make_params", "phi", "phi_inv", "step"]
