"""``uahl demo``: the main job on the embedded default benchmark."""

import click

COMMANDS: list[click.Command] = []


@click.command()
def demo() -> None:
    """Run the whole pipeline that exists on the embedded simulated benchmark."""
    click.echo("uahl demo: pipeline under construction.")


COMMANDS.append(demo)
