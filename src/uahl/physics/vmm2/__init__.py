"""VMM-2: wheel-speed sideslip measurement and a linear single-track Kalman filter (Eq. 6-8).

The package, in the order a reader follows it:

* :mod:`.measurement` — the rough β̃ (Eq. 6 as printed, and the alternatives);
* :mod:`.discretisation` — the single-track model A(v), B(v) and its exact ZOH Φ, Γ;
* :mod:`.filter` — the one reference filter: ``predict`` and ``update`` with the
  equations as comments (H = I, Joseph form);
* :mod:`.kernel` — the same filter batched over recordings (the fast path);
* :mod:`.config` — :class:`Vmm2Config` and the noise :class:`Vmm2Noise`;
* :mod:`.model` — :class:`Vmm2` (per-sample quantities, batches, typed results, JSON);
* :mod:`.stream` — :class:`Vmm2Stream`, one sample at a time.

The batched kernel and the stream are tested against :mod:`.filter`, and that against
FilterPy. All agree to 1e-9.
"""

from uahl.physics.vmm2.config import Vmm2Config, Vmm2Noise
from uahl.physics.vmm2.discretisation import (
    continuous_matrices,
    model_constants,
    psi_series,
    zoh,
    zoh_scalar,
)
from uahl.physics.vmm2.measurement import (
    MEASUREMENTS,
    Measurement,
    rough_beta,
    rough_beta_paper,
    rough_beta_steady_state,
)
from uahl.physics.vmm2.model import FORMAT, BatchResult, PreparedBatch, Vmm2, Vmm2Output
from uahl.physics.vmm2.stream import Vmm2Stream

__all__ = [
    "FORMAT",
    "MEASUREMENTS",
    "BatchResult",
    "Measurement",
    "PreparedBatch",
    "Vmm2",
    "Vmm2Config",
    "Vmm2Noise",
    "Vmm2Output",
    "Vmm2Stream",
    "continuous_matrices",
    "model_constants",
    "psi_series",
    "rough_beta",
    "rough_beta_paper",
    "rough_beta_steady_state",
    "zoh",
    "zoh_scalar",
]
