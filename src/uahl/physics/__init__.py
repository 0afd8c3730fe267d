"""Model-based branch: vehicle parameters, VMM-1, VMM-2, identification, Hypothesis 1."""

from uahl.physics.params import SMART_FORTWO, VehicleParams

__all__ = ["SMART_FORTWO", "VehicleParams"]
