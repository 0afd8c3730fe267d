"""The ``uahl`` command. Thin: every command calls a function of the package.

Each area registers its commands from its own module here, so that the CLI holds no logic.
"""

from __future__ import annotations

import click

from uahl import __version__
from uahl.cli._guard import guard_command, run_guarded


class _Group(click.Group):
    """Print a user's error (bad file, bad option value, unwritable path) as one line, exit
    2; an interrupt as one line, exit 130 (:mod:`uahl.cli._guard`)."""

    def invoke(self, ctx: click.Context):
        return run_guarded(lambda: super(_Group, self).invoke(ctx))


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="uahl")
def main() -> None:
    """uahl: uncertainty-aware hybrid virtual sensors for the vehicle sideslip angle."""


def _register() -> None:
    from uahl.cli import (
        data_cmds,
        demo,
        ml_cmds,
        physics_cmds,
        run_cmds,
        sensor_cmds,
        simulate_cmds,
    )

    for module in (demo, data_cmds, simulate_cmds, physics_cmds, ml_cmds, sensor_cmds, run_cmds):
        for command in module.COMMANDS:
            main.add_command(guard_command(command))


_register()
