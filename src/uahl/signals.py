"""Canonical signal schema: the onboard input vector x_t (paper Eq. 15) and the target y_t.

Every other module refers to channels through this one. Inside the package all values are
SI in ISO 8855 axes (x forward, y left, angles and yaw rate positive to the left). The
ReV-StED files use deg, deg/s, km/h and a lateral acceleration of the opposite sign
(``LatAcc_obd`` is negative in a left turn, docs/conventions.md, "Signals and
conventions"); conversion happens here and only here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

KMH = 1.0 / 3.6  # m/s per km/h
DEG = math.pi / 180.0  # rad per deg
SAMPLE_RATE_HZ = 50.0  # ReV-StED onboard rate
G = 9.80665  # m/s^2, standard gravity (ISO 80000-3); the only value of g in the package
#: Fastest plausible reversing, m/s (43 km/h): a test-track day has reversing, so negative
#: speeds down to this are accepted (and flagged by ``uahl data inspect``).
REVERSE_MAX_MS = 12.0


@dataclass(frozen=True)
class Channel:
    """One signal: canonical SI name, ReV-StED column names and the file-to-SI factor.

    ``si = file_value * to_si``; ``to_si`` carries both the unit conversion and, for
    the lateral acceleration, the sign flip from the dataset's convention to ISO 8855.
    """

    key: str
    """Canonical name, also the column name of the canonical SI files."""
    symbol: str
    si_unit: str
    file_unit: str
    revsted_names: tuple[str, ...]
    """Accepted ReV-StED column names; the first is the full dataset's and is written."""
    to_si: float
    description: str
    plausible_si: tuple[float, float]
    """Physically possible range in SI; values outside point to a wrong unit or a fault."""

    @property
    def file_name(self) -> str:
        return self.revsted_names[0]

    def file_to_si(self, value):
        return value * self.to_si

    def si_to_file(self, value):
        return value / self.to_si


TIME = Channel(
    key="time",
    symbol="t",
    si_unit="s",
    file_unit="s",
    revsted_names=("INS_time_sec",),
    to_si=1.0,
    description="master time (Unix epoch in ReV-StED)",
    plausible_si=(-math.inf, math.inf),
)

SPEEDOMETER = Channel(
    key="speedometer",
    symbol="v_s",
    si_unit="m/s",
    file_unit="km/h",
    revsted_names=("speedo_obd",),
    to_si=KMH,
    description="speedometer reading (over-reads by design, EU 75/443/EEC)",
    plausible_si=(-REVERSE_MAX_MS, 70.0),
)
STEERING_WHEEL_ANGLE = Channel(
    key="steering_wheel_angle",
    symbol="theta_sw",
    si_unit="rad",
    file_unit="deg",
    revsted_names=("SW_pos_obd",),
    to_si=DEG,
    description="steering wheel angle, positive left",
    plausible_si=(-900 * DEG, 900 * DEG),
)
YAW_RATE = Channel(
    key="yaw_rate",
    symbol="psi_dot",
    si_unit="rad/s",
    file_unit="deg/s",
    revsted_names=("Yawrate_obd", "yaw_rate"),
    to_si=DEG,
    description="yaw rate, positive left",
    plausible_si=(-150 * DEG, 150 * DEG),
)
LATERAL_ACCELERATION = Channel(
    key="lateral_acceleration",
    symbol="a_y",
    si_unit="m/s^2",
    file_unit="m/s^2 (dataset sign: negative in a left turn)",
    revsted_names=("LatAcc_obd",),
    to_si=-1.0,
    description="lateral acceleration at the sensor, ISO sign (positive in a left turn)",
    plausible_si=(-25.0, 25.0),
)
BRAKE_PRESSURE = Channel(
    key="brake_pressure",
    symbol="p_br",
    si_unit="as recorded",
    file_unit="as recorded (documented kPa)",
    revsted_names=("brake_pressure_obd",),
    to_si=1.0,
    description="brake pressure, passed through unscaled (docs/conventions.md)",
    plausible_si=(-5.0, 25000.0),
)


def _wheel(corner: str, long_name: str) -> Channel:
    return Channel(
        key=f"wheel_speed_{corner}",
        symbol=f"v_{corner}",
        si_unit="m/s",
        file_unit="km/h",
        revsted_names=(f"Vel{corner.upper()}_obd",),
        to_si=KMH,
        description=f"wheel speed {long_name}",
        plausible_si=(-REVERSE_MAX_MS, 70.0),
    )


WHEEL_SPEED_FL = _wheel("fl", "front left")
WHEEL_SPEED_FR = _wheel("fr", "front right")
WHEEL_SPEED_RL = _wheel("rl", "rear left")
WHEEL_SPEED_RR = _wheel("rr", "rear right")

SIDESLIP = Channel(
    key="sideslip",
    symbol="beta",
    si_unit="rad",
    file_unit="deg",
    revsted_names=(
        "Correvit_vehiclesideslip_angle_COG",
        "Correvit_slip_angle_COG_corrvittiltcorrected",
    ),
    to_si=DEG,
    description="ground-truth vehicle sideslip angle at the CoG (Correvit), positive left",
    plausible_si=(-60 * DEG, 60 * DEG),
)

#: The input vector x_t in Eq. 15 order (paper Eq. 15). Column j of every input array.
INPUT_CHANNELS: tuple[Channel, ...] = (
    SPEEDOMETER,
    STEERING_WHEEL_ANGLE,
    YAW_RATE,
    LATERAL_ACCELERATION,
    BRAKE_PRESSURE,
    WHEEL_SPEED_FL,
    WHEEL_SPEED_FR,
    WHEEL_SPEED_RL,
    WHEEL_SPEED_RR,
)
TARGET: Channel = SIDESLIP
N_INPUTS = len(INPUT_CHANNELS)
INPUT_KEYS: tuple[str, ...] = tuple(c.key for c in INPUT_CHANNELS)

#: Column index of each input channel, e.g. ``IDX["yaw_rate"] == 2``.
IDX: dict[str, int] = {c.key: i for i, c in enumerate(INPUT_CHANNELS)}
#: Public column indices of x_t, for code that indexes input arrays directly.
I_SPEEDOMETER = IDX["speedometer"]
I_STEERING = IDX["steering_wheel_angle"]
I_YAW_RATE = IDX["yaw_rate"]
I_LAT_ACC = IDX["lateral_acceleration"]
I_BRAKE = IDX["brake_pressure"]
I_WHEEL_FL = IDX["wheel_speed_fl"]
I_WHEEL_FR = IDX["wheel_speed_fr"]
I_WHEEL_RL = IDX["wheel_speed_rl"]
I_WHEEL_RR = IDX["wheel_speed_rr"]
I_WHEELS: tuple[int, int, int, int] = (I_WHEEL_FL, I_WHEEL_FR, I_WHEEL_RL, I_WHEEL_RR)

WHEEL_SPEED_KEYS: tuple[str, ...] = (
    WHEEL_SPEED_FL.key,
    WHEEL_SPEED_FR.key,
    WHEEL_SPEED_RL.key,
    WHEEL_SPEED_RR.key,
)

ALL_CHANNELS: tuple[Channel, ...] = (TIME, *INPUT_CHANNELS, TARGET)
BY_KEY: dict[str, Channel] = {c.key: c for c in ALL_CHANNELS}


def channel(key: str) -> Channel:
    """Look a channel up by its canonical key, with a helpful error."""
    try:
        return BY_KEY[key]
    except KeyError:
        raise KeyError(f"unknown channel {key!r}; known: {', '.join(BY_KEY)}") from None
