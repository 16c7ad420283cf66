"""The ``agvfmu`` command line: one Typer app, its commands registered here, explicitly.

Each command group lives in its own module and imports only downwards (the layers below the
command line); nothing registers itself by being imported. The modules import typer, rich and
the standard library at the top and everything else inside the commands, so ``agvfmu
--version`` and ``agvfmu COMMAND -h`` start in a fraction of a second (a test checks that
importing this module imports none of scipy, dask, matplotlib, ziglang, numpy or pymavlink).

:func:`main` is the one way out of every command: its status (0, 1 for a failure, 2 for a
usage error, 128 + N on signal N), one line on stderr for anything that went wrong.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import typer

from .._version import __version__
from . import crosscheck, fmu, identify, info, mavlink, onboard, perf, plot, simrover
from .common import Interrupted, errors, signals

__all__ = ["app", "main"]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode=None,  # help text is printed as written: "[default: ...]" stays
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
    help="Backstepping trajectory tracking for differential-drive AGVs: FMUs and co-simulation.",
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"agvfmu {__version__}")
        raise typer.Exit()


@app.callback()
def _options(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """Backstepping trajectory tracking for differential-drive AGVs: FMUs and co-simulation."""


app.command("build")(fmu.build)
app.command("simulate")(fmu.simulate)
app.command("paper")(fmu.paper)
app.command("scenarios")(fmu.list_scenarios_command)
app.command("info")(info.info)
app.command("validate")(info.validate)
app.command("bench")(perf.bench)
app.command("tune")(perf.tune)
app.command("gateway")(mavlink.gateway)
app.command("simrover")(simrover.simrover)
app.command("identify")(identify.identify)
app.command("plot")(plot.plot)
app.command("cross-check")(crosscheck.cross_check)
app.add_typer(onboard.app, name="onboard")


def _one_default(command: Any) -> None:
    """An option whose help says its default in words shows no second, automatic one."""
    for param in command.params:
        if "[default:" in (getattr(param, "help", None) or ""):
            param.show_default = False  # type: ignore[attr-defined]
    for sub in getattr(command, "commands", {}).values():
        _one_default(sub)


def _start_value_pairs(args: list[str]) -> list[str]:
    """fmpy's ``--start-values NAME VALUE [NAME VALUE ...]`` as click takes it: one token per flag.

    Pairs are read while a name (not a flag) and a value (not a flag, unless a negative number)
    follow; what follows them is left as it was (SCENARIO, further flags). ``simulate`` pairs the
    tokens up again (``fmu.start_value_pairs``).
    """

    def value(token: str) -> bool:
        if not token.startswith("-"):
            return True
        try:
            float(token)
        except ValueError:
            return False
        return True

    out: list[str] = []
    i = 0
    while i < len(args):
        token = args[i]
        i += 1
        if token != "--start-values":
            out.append(token)
            continue
        pairs = 0
        while i + 1 < len(args) and not args[i].startswith("-") and value(args[i + 1]):
            out += ["--start-values", args[i], "--start-values", args[i + 1]]
            pairs += 1
            i += 2
        if not pairs:
            out.append(token)  # click says what is missing
    return out


def _command_help(command: Any, args: list[str]) -> bool:
    """``agvfmu COMMAND -h``: the command's help, printed without processing its parameters.

    The same text click prints; but typer's processing of a parameter, even of ``-h`` itself,
    first imports pydantic (its type coercion), which alone costs more than the rest of startup.
    """
    if len(args) != 2 or args[1] not in ("-h", "--help") or args[0] not in command.commands:
        return False
    sub = command.commands[args[0]]
    parent = command.context_class(command, info_name="agvfmu", **command.context_settings)
    context = sub.context_class(sub, info_name=args[0], parent=parent, **sub.context_settings)
    typer.echo(sub.get_help(context))
    return True


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of the ``agvfmu`` script: run the command, exit with its status."""
    signals.install()
    args = _start_value_pairs(list(sys.argv[1:] if argv is None else argv))
    command = typer.main.get_command(app)
    _one_default(command)
    # click's exceptions, wherever this typer has click from (its own copy, since typer 0.20)
    click_errors = sys.modules[typer.BadParameter.__module__]
    no_args = getattr(click_errors, "NoArgsIsHelpError", ())
    if _command_help(command, args):
        sys.exit(0)
    try:
        status = command.main(args=args, prog_name="agvfmu", standalone_mode=False)
    except no_args as error:  # type: ignore[misc]
        error.show()
        status = error.exit_code
    except click_errors.UsageError as error:
        where = error.ctx.command_path if error.ctx is not None else "agvfmu"
        line = " ".join(error.format_message().split())
        errors.print(f"error: {line} (see '{where} -h')", soft_wrap=True, style=None)
        status = 2
    except (typer.Abort, getattr(click_errors, "Abort", typer.Abort)):
        status = 1
    except Interrupted as stop:
        errors.print(f"error: interrupted by {stop.name}", soft_wrap=True)
        status = stop.status
    sys.exit(status if isinstance(status, int) else 0)
