"""Unit conversion of logged signals into the package's units (SI; brake pressure in kPa).

The factors are the ones the ReV-StED reader uses (:data:`uahl.signals.KMH`,
:data:`uahl.signals.DEG`, :data:`uahl.signals.G`), so that a signal logged in km/h or deg
ends up exactly where the same signal read from a ReV-StED file does. Brake pressure is
passed through the ReV-StED files unscaled in their documented kPa; a log in bar or MPa
is brought to kPa, so that a model trained on ReV-StED sees the same scale.
"""

from __future__ import annotations

from uahl import signals

#: Quantity of each schema channel.
QUANTITY: dict[str, str] = {
    "speedometer": "speed",
    "steering_wheel_angle": "angle",
    "yaw_rate": "angular rate",
    "lateral_acceleration": "acceleration",
    "brake_pressure": "pressure",
    **{key: "speed" for key in signals.WHEEL_SPEED_KEYS},
    "sideslip": "angle",
}

#: Factor from each unit to the package unit of its quantity (``package = logged * factor``).
UNITS: dict[str, dict[str, float]] = {
    "speed": {"m/s": 1.0, "km/h": signals.KMH, "kph": signals.KMH, "kmh": signals.KMH,
              "mph": 0.44704},  # fmt: skip
    "angle": {"rad": 1.0, "deg": signals.DEG, "°": signals.DEG},
    "angular rate": {"rad/s": 1.0, "deg/s": signals.DEG, "°/s": signals.DEG},
    "acceleration": {"m/s^2": 1.0, "m/s²": 1.0, "m/s2": 1.0, "g": signals.G},
    "pressure": {"kpa": 1.0, "bar": 100.0, "mbar": 0.1, "pa": 1e-3, "mpa": 1e3,
                 "psi": 6.894757293168361},  # fmt: skip
}

#: The unit each quantity has inside the package.
PACKAGE_UNIT = {"speed": "m/s", "angle": "rad", "angular rate": "rad/s",
                "acceleration": "m/s^2", "pressure": "kPa"}  # fmt: skip

#: The unit a template proposes when the log does not declare one.
DEFAULT_LOG_UNIT = {"speed": "km/h", "angle": "deg", "angular rate": "deg/s",
                    "acceleration": "m/s^2", "pressure": "bar"}  # fmt: skip


def normalise(unit: str) -> str:
    """Spelling-insensitive form of a unit: lower case, no blanks, ``deg/sec`` -> ``deg/s``."""
    u = unit.strip().lower().replace(" ", "").replace("sec", "s")
    return {"degree": "deg", "degrees": "deg", "m/s/s": "m/s^2", "m/ss": "m/s^2"}.get(u, u)


def quantity_of(unit: str) -> str | None:
    """The quantity a unit measures, None for a unit outside the table."""
    u = normalise(unit)
    for quantity, table in UNITS.items():
        if u in table:
            return quantity
    return None


def factor(key: str, unit: str) -> float | None:
    """Factor from ``unit`` to the package unit of channel ``key``; None if not convertible."""
    return UNITS[QUANTITY[key]].get(normalise(unit))


def known_units(key: str) -> str:
    return ", ".join(UNITS[QUANTITY[key]])
