"""The loss-of-control guard: no scenario leaves the car's stable envelope unannounced.

Every simulated scenario is checked on its exact states (:class:`GuardParams` says how
far it may go): the CoG sideslip against the largest β a rolling car reaches, the
kinematic ``asin(l_r / R_min)`` at full lock; a spin (``v_x`` near or below zero); the yaw
rate against what the car can do, ``min(v / R_min, μ g / v)`` (the lock at walking pace,
the tyres at speed), never more than 90 % of the plausible ±150 °/s that the loader and
``uahl identify`` accept (a file the simulator writes must be readable). ReV-StED has
no spin, and its |β| never exceeds 15.1°, the kinematic full-lock value of its Smart. A
scenario that leaves the envelope is re-drawn with a new seed (its maneuver, driver, road
and car state stay) or, after
``GuardParams.redraws`` tries, dropped; :func:`uahl.simulate.benchmark.write_benchmark`
lists both in the manifest (``simulator.guard``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uahl.signals import YAW_RATE, G
from uahl.simulate.config import GuardParams, SimVehicle

PLAUSIBLE_YAW_SHARE = 0.9
"""The share of the loader's plausible yaw-rate range no scenario may exceed."""


@dataclass(frozen=True)
class StableEnvelope:
    """The limits of one car under :class:`GuardParams`."""

    max_beta: float
    """rad."""
    min_vx: float
    """m/s."""
    min_turning_radius: float
    """m, the CoG's path at full lock."""
    yaw_rate_factor: float
    yaw_rate_margin: float
    """rad/s."""

    @classmethod
    def of(cls, vehicle: SimVehicle, params: GuardParams) -> StableEnvelope:
        r_min = vehicle.min_turning_radius
        return cls(max_beta=math.asin(vehicle.params.lr / r_min) + params.beta_margin,
                   min_vx=params.min_vx, min_turning_radius=r_min,
                   yaw_rate_factor=params.yaw_rate_factor,
                   yaw_rate_margin=params.yaw_rate_margin)

    def max_yaw_rate(self, speed: np.ndarray, friction: float) -> np.ndarray:
        """The most yaw rate the car can turn with at ``speed`` (m/s) on ``friction``,
        rad/s: the full lock's ``v / R_min`` or the tyres' ``μ g / v``, whichever is less,
        times the factor plus the margin, at most 90 % of the plausible range."""
        v = np.maximum(speed, 0.1)
        plain = np.minimum(v / self.min_turning_radius, friction * G / v)
        return np.minimum(self.yaw_rate_factor * plain + self.yaw_rate_margin,
                          PLAUSIBLE_YAW_SHARE * YAW_RATE.plausible_si[1])

    def violation(self, truth: dict[str, np.ndarray], friction: float,
                  rate_hz: float = 50.0) -> str | None:
        """Why the scenario with exact states ``truth`` (``sim_*`` keys, SI, rows at
        ``rate_hz``) left the envelope, in words, or None when it stayed inside."""
        beta = np.abs(truth["sim_beta"])
        if beta.max() > self.max_beta:
            i = int(np.argmax(beta))
            return (f"|β| {math.degrees(beta[i]):.1f}° > {math.degrees(self.max_beta):.1f}° "
                    f"at t = {i / rate_hz:.1f} s")
        vx = truth["sim_vx"]
        if vx.min() < self.min_vx:
            i = int(np.argmin(vx))
            return f"spin: v_x {vx[i]:.2f} m/s < {self.min_vx:g} m/s at t = {i / rate_hz:.1f} s"
        yaw = np.abs(truth["sim_yaw_rate"])
        limit = self.max_yaw_rate(truth["sim_speed"], friction)
        if np.any(yaw > limit):
            i = int(np.argmax(yaw - limit))
            return (f"yaw rate {math.degrees(yaw[i]):.1f} °/s > the plausible "
                    f"{math.degrees(limit[i]):.1f} °/s at {truth['sim_speed'][i]:.1f} m/s, "
                    f"t = {i / rate_hz:.1f} s")
        return None


def redrawn_seed(seed: int, attempt: int) -> int:
    """The seed of a scenario's ``attempt``-th re-draw (deterministic, independent of the
    process count and of the other scenarios)."""
    state = np.random.SeedSequence([seed, attempt]).generate_state(1, np.uint64)[0]
    return int(state >> np.uint64(2))
