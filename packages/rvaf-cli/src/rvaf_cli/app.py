"""Entry point of the ``rvaf`` command: the Typer application and its commands, nothing else.

Each command (``rvaf_cli.commands``) parses its arguments, calls one function and presents the
result. That function is a library's where one library does the job (``rvaf train``,
``rvaf eval``, ``rvaf serve``, ...) and a workflow's (``rvaf_cli.workflows``) where several
libraries must be composed (``rvaf quickstart``, ``rvaf ablate``, ``rvaf deploy``,
``rvaf collect --robot``). Heavy imports (torch, MuJoCo, Zenoh) happen inside the commands so
that ``rvaf --help`` stays instant.
"""

from __future__ import annotations

import typer

from rvaf_cli import __version__
from rvaf_cli.commands.calibrate_command import calibrate_command
from rvaf_cli.commands.eval_commands import ablate_command, eval_command, quickstart_command
from rvaf_cli.commands.export_commands import export_app
from rvaf_cli.commands.import_commands import import_app
from rvaf_cli.commands.model_commands import train_command
from rvaf_cli.commands.robot_commands import deploy_command, serve_command, sim_robot_command
from rvaf_cli.commands.sim_commands import collect_command, tasks_command
from rvaf_cli.commands.view_command import view_command

app = typer.Typer(
    name="rvaf",
    help="RVAF: multi-view robotic manipulation with AmpAttention.",
    no_args_is_help=True,
    add_completion=False,
)


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"rvaf {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_print_version, is_eager=True, help="Print the version."
    ),
) -> None:
    """RVAF: multi-view robotic manipulation with AmpAttention."""


app.command("tasks")(tasks_command)
app.command("collect")(collect_command)
app.command("train")(train_command)
app.command("eval")(eval_command)
app.command("quickstart")(quickstart_command)
app.command("ablate")(ablate_command)
app.command("sim-robot")(sim_robot_command)
app.command("deploy")(deploy_command)
app.command("serve")(serve_command)
app.command("calibrate")(calibrate_command)
app.command("view")(view_command)
app.add_typer(import_app, name="import")
app.add_typer(export_app, name="export")


def main() -> None:
    """Run the ``rvaf`` command line."""
    app()
