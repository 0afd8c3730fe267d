"""Which car a command works on: ``--vehicle FILE|PRESET``, a dataset's manifest, or the
default (announced).

Onboard signals determine only the steering ratio over the wheelbase, so a command that
identifies or runs the physics must know the car. :func:`choose_vehicle` decides, in this
order: the ``--vehicle`` option (a preset name of :data:`uahl.simulate.vehicles.VEHICLES`
or a TOML/JSON file with any subset of ``VehicleParams``' fields in SI, at least
``wheelbase`` and ``mass``; :mod:`uahl.physics.vehicle_prior` supplies the rest), then
the ``vehicle.name`` of a simulated folder's ``manifest.json``, then the default preset,
with a one-line :attr:`VehicleChoice.note` saying so.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

from uahl.errors import ConfigError, DataError
from uahl.physics.params import VehicleParams
from uahl.physics.vehicle_prior import complete_params
from uahl.simulate.config import SimVehicle
from uahl.simulate.vehicles import VEHICLES

__all__ = ["VehicleChoice", "choose_vehicle", "read_vehicle_file", "sim_vehicle"]

DEFAULT_VEHICLE = next(iter(VEHICLES))


@dataclass(frozen=True)
class VehicleChoice:
    """The car a command uses and where its parameters came from."""

    name: str
    params: VehicleParams
    source: str
    """``preset``, ``file PATH``, ``manifest PATH`` or ``default``."""
    supplied_by_prior: tuple[str, ...] = ()
    """Fields a vehicle file left out (the generic prior's)."""

    @property
    def assumed(self) -> bool:
        """Nobody named the car: the default preset is an assumption."""
        return self.source == "default"

    @property
    def note(self) -> str:
        """One line: the car, its wheelbase and where both came from."""
        p = self.params
        head = f"vehicle: {self.name} (wheelbase {p.wheelbase:.3f} m, mass {p.mass:.0f} kg)"
        if self.assumed:
            return (f"{head} assumed: no --vehicle and no vehicle in the data's manifest; "
                    "say --vehicle FILE|PRESET for another car")  # fmt: skip
        extra = (f"; prior: {', '.join(self.supplied_by_prior)}"
                 if self.supplied_by_prior else "")  # fmt: skip
        return f"{head} from {self.source}{extra}"

    def to_dict(self) -> dict:
        return {"name": self.name, "source": self.source, "assumed": self.assumed,
                "supplied_by_prior": list(self.supplied_by_prior),
                "params": self.params.to_dict()}  # fmt: skip


def read_vehicle_file(path: str | Path) -> VehicleChoice:
    """A TOML or JSON vehicle file (flat, or under a ``vehicle_params`` key as
    ``uahl identify --out`` writes), completed by the prior."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
        data = (tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text))
    except (OSError, ValueError) as exc:  # tomllib/json decode errors are ValueErrors
        raise DataError(f"cannot read the vehicle file: {exc}", file=str(path)) from exc
    if isinstance(data, dict):
        data = data.get("vehicle_params", data)
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a vehicle file holds a table of VehicleParams fields")
    name = str(data.pop("name", path.stem))
    params, supplied = complete_params(data, source=str(path))
    return VehicleChoice(name, params, f"file {path}", supplied)


def _from_manifest(data: Path) -> VehicleChoice | None:
    """The car a simulated folder's manifest names (a preset by name, another car by the
    parameters stored beside its name); None without one."""
    folder = data if data.is_dir() else data.parent
    manifest = folder / "manifest.json"
    if not manifest.is_file():
        return None
    try:
        car = json.loads(manifest.read_text(encoding="utf-8")).get("vehicle", {})
        name = car.get("name")
    except (OSError, ValueError, AttributeError):
        return None
    if name in VEHICLES:
        return VehicleChoice(name, VEHICLES[name].vehicle.params, f"manifest {manifest}")
    if isinstance(name, str) and isinstance(car.get("params"), dict):
        params = VehicleParams.from_dict(car["params"], source=str(manifest))
        return VehicleChoice(name, params, f"manifest {manifest}")
    return None


def choose_vehicle(option: str | None, data: str | Path | None = None) -> VehicleChoice:
    """The car for ``--vehicle option`` on ``data`` (module docstring)."""
    if option:
        if option in VEHICLES:
            return VehicleChoice(option, VEHICLES[option].vehicle.params, "preset")
        if Path(option).is_file():
            return read_vehicle_file(option)
        raise ConfigError(f"--vehicle {option!r}: neither a preset ({', '.join(VEHICLES)}) "
                          "nor a vehicle file (TOML/JSON)")  # fmt: skip
    if data is not None:
        found = _from_manifest(Path(data))
        if found is not None:
            return found
    # The package's default parameters (VehicleParams(): the Smart Fortwo's, l_r 0.75 m
    # by the 40/60 estimate), as every command used before the car could be named.
    return VehicleChoice(DEFAULT_VEHICLE, VehicleParams(), "default")


def sim_vehicle(choice: VehicleChoice) -> tuple[SimVehicle, str]:
    """The simulated car of a choice and the preset its simulator-only parts (tyres,
    drivetrain, lock, sensor positions) come from: a preset itself, a file's car from the
    preset of the nearest wheelbase, with its brakes scaled to the file's mass."""
    if choice.name in VEHICLES and choice.source in ("preset", "default"):
        return VEHICLES[choice.name].vehicle, choice.name
    base = min(VEHICLES.values(),
               key=lambda p: abs(p.vehicle.params.wheelbase - choice.params.wheelbase))
    v = base.vehicle
    scale = choice.params.mass * choice.params.wheel_radius / (
        v.params.mass * v.params.wheel_radius)  # fmt: skip
    return replace(v, params=choice.params, brake_gain_front=v.brake_gain_front * scale,
                   brake_gain_rear=v.brake_gain_rear * scale), base.name  # fmt: skip

