"""A generic car's parameters from its wheelbase and mass: the prior of ``--vehicle FILE``.

A vehicle file names any subset of :class:`~uahl.physics.params.VehicleParams`' fields in
SI; ``wheelbase`` and ``mass`` are required, because onboard signals determine only the
ratio of steering ratio to wheelbase (``θ_sw ≈ r_s · l ψ̇ / v``) and lateral dynamics only
C/m. Every field the file leaves out comes from this prior, scaled by the given (or
already completed) numbers, in this order (docs/physics.md, "Vehicle prior"):

* ``lr = 0.55 l`` (55 % of the weight on the front axle, the usual front-engine car);
* ``yaw_inertia = m l_f l_r`` (the two-point-mass rule of thumb);
* ``track_front = track_rear = 0.58 l``, within 1.3 … 1.8 m;
* ``cog_height = 0.55 m``, ``wheel_radius = 0.30 m``, ``steering_ratio = 16``,
  ``steering_offset = 0``;
* cornering stiffness per axle = normalised stiffness × static axle load,
  ``C_f = 13 /rad · m g l_r / l``, ``C_r = 20 /rad · m g l_f / l`` (the three simulator
  presets span 11.6–13.7 and 17.9–22 /rad; the stiffer rear makes the car understeer).

Identification then replaces what the data determine (``uahl identify``: r_s and θ_0 from
onboard signals; l_r, C_f, C_r with β).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from uahl.errors import ConfigError
from uahl.physics.params import VehicleParams
from uahl.signals import G

REQUIRED = ("wheelbase", "mass")
FRONT_LOAD_SHARE = 0.55
TRACK_PER_WHEELBASE = 0.58
TRACK_RANGE = (1.3, 1.8)
COG_HEIGHT = 0.55
WHEEL_RADIUS = 0.30
STEERING_RATIO = 16.0
FRONT_STIFFNESS_PER_LOAD = 13.0
"""C_f per N of static front-axle load, 1/rad."""
REAR_STIFFNESS_PER_LOAD = 20.0

FIELD_NAMES = tuple(f.name for f in fields(VehicleParams))


def complete_params(given: Mapping[str, Any], *, source: str = "vehicle") -> tuple[
        VehicleParams, tuple[str, ...]]:  # fmt: skip
    """``given`` (a subset of VehicleParams' fields, SI) completed by the prior: the
    parameters and the names the prior supplied. Bad or missing fields: ConfigError
    naming ``source``."""
    unknown = sorted(set(given) - set(FIELD_NAMES))
    if unknown:
        raise ConfigError(f"{source}: unknown vehicle field(s) {unknown}; known: "
                          f"{', '.join(FIELD_NAMES)}")  # fmt: skip
    missing = [k for k in REQUIRED if k not in given]
    if missing:
        raise ConfigError(f"{source}: needs {' and '.join(missing)} (SI: m, kg); the rest "
                          "may come from the generic prior")  # fmt: skip
    values: dict[str, Any] = {}
    for key, value in given.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{source}: {key} must be a number, got {value!r}")
        values[key] = float(value)
    l, m = values["wheelbase"], values["mass"]
    if not (l > 0 and m > 0):
        raise ConfigError(f"{source}: wheelbase and mass must be positive")
    lr = values.setdefault("lr", FRONT_LOAD_SHARE * l)
    if not 0 < lr < l:
        raise ConfigError(f"{source}: lr ({lr}) must lie between 0 and the wheelbase ({l})")
    lf = l - lr
    track = min(max(TRACK_PER_WHEELBASE * l, TRACK_RANGE[0]), TRACK_RANGE[1])
    prior = {
        "lr": lr,
        "yaw_inertia": m * lf * lr,
        "track_front": track,
        "track_rear": track,
        "cog_height": COG_HEIGHT,
        "cornering_stiffness_front": FRONT_STIFFNESS_PER_LOAD * m * G * lr / l,
        "cornering_stiffness_rear": REAR_STIFFNESS_PER_LOAD * m * G * lf / l,
        "steering_ratio": STEERING_RATIO,
        "wheel_radius": WHEEL_RADIUS,
        "steering_offset": 0.0,
    }
    supplied = tuple(k for k in FIELD_NAMES if k not in given)
    for key in supplied:
        values.setdefault(key, prior[key])
    return VehicleParams.from_dict(values, source=source), supplied
