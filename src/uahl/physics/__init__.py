"""Model-based branch: vehicle parameters, VMM-1, VMM-2, identification, Hypothesis 1.

Modules, named after the paper's components: :mod:`~uahl.physics.vmm1` (Eq. 4-5, 10),
:mod:`~uahl.physics.vmm2` (Eq. 6-8), :mod:`~uahl.physics.noise` (VMM-2's Q and R),
:mod:`~uahl.physics.identification` (``uahl identify``), :mod:`~uahl.physics.hypothesis`
(Hypothesis 1), :mod:`~uahl.physics.quality` (Table 2 style errors), :mod:`~uahl.physics.api`.
The functions ``vmm1.vmm1`` etc. stay in their modules (a package attribute ``vmm1`` would
shadow the module).
"""

from uahl.physics.params import SMART_FORTWO, VehicleParams
from uahl.physics.vmm1 import Vmm1, Vmm1Output
from uahl.physics.vmm2 import Vmm2, Vmm2Config, Vmm2Noise, Vmm2Output, Vmm2Stream

__all__ = [
    "SMART_FORTWO",
    "VehicleParams",
    "Vmm1",
    "Vmm1Output",
    "Vmm2",
    "Vmm2Config",
    "Vmm2Noise",
    "Vmm2Output",
    "Vmm2Stream",
]
