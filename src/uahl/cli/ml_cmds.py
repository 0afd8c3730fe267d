"""CLI commands of this area (registered in uahl.cli)."""

import click

COMMANDS: list[click.Command] = []
