"""``--vehicle FILE|PRESET``: the car of ``identify``, ``vmm2-fit``, ``fit`` and ``simulate``
(:mod:`uahl.simulate.vehicle_choice`)."""

from __future__ import annotations

import click

from uahl.simulate.vehicles import VEHICLES

VEHICLE_OPTION = click.option(
    "--vehicle", "vehicle", default=None, metavar="FILE|PRESET",
    help="The car: a preset (" + ", ".join(VEHICLES) + ") or a TOML/JSON file with "
    "VehicleParams fields in SI (at least wheelbase and mass; a generic prior supplies the "
    "rest). Default: the car a simulated folder's manifest names, else smart_fortwo "
    "(announced).",
)  # fmt: skip


def chosen_params(vehicle: str | None, params_file: str | None, data):
    """(VehicleChoice, params) for the options: ``--params`` (a full parameter file, e.g.
    from ``uahl identify --out``) or ``--vehicle`` or the data's manifest or the default;
    the choice's one-line note is printed."""
    from uahl.errors import ConfigError
    from uahl.physics.params import VehicleParams
    from uahl.simulate.vehicle_choice import VehicleChoice, choose_vehicle

    if params_file is not None:
        if vehicle is not None:
            raise ConfigError("give --vehicle or --params, not both (--params is a complete "
                              "parameter file)")  # fmt: skip
        params = VehicleParams.load(params_file)
        choice = VehicleChoice(f"params {params_file}", params, f"file {params_file}")
    else:
        choice = choose_vehicle(vehicle, data)
        params = choice.params
    click.echo(choice.note)
    return choice, params
