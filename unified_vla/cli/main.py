"""Entry point of the ``uvla`` console script."""

from __future__ import annotations

import typer

from unified_vla import __version__
from unified_vla.cli import demo, presets, prompt
from unified_vla.cli import data
from unified_vla.cli import collect, view
from unified_vla.cli import eval as eval_cli
from unified_vla.cli import stage
from unified_vla.cli import baseline
from unified_vla.cli import serve
from unified_vla.cli import compare
from unified_vla.cli import transfer

app = typer.Typer(
    name="uvla",
    help="unified_vla: train one embodiment-prompted VLA policy for many robot bodies.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.add_typer(prompt.app, name="prompt")
app.add_typer(presets.app, name="presets")
app.add_typer(data.app, name="data")
app.add_typer(stage.app, name="stage")
app.add_typer(baseline.app, name="baseline")
app.command("eval")(eval_cli.eval_command)
app.command("demo")(demo.demo)
app.command("collect")(collect.collect_command)
app.command("view")(view.view_command)
app.command("serve")(serve.serve_command)
app.command("compare")(compare.compare_command)
app.command("transfer")(transfer.transfer_command)


def _version(value: bool) -> None:
    if value:
        typer.echo(__version__)
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """unified_vla: train one embodiment-prompted VLA policy for many robot bodies."""


def main() -> None:
    app()


if __name__ == "__main__":
    main()
