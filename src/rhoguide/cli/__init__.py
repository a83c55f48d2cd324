"""The ``rhoguide`` command line. Each pipeline stage registers its commands from its own module."""

from __future__ import annotations

import importlib
import sys
from typing import Any

import typer
from typer.core import TyperGroup


def _click_exceptions() -> tuple[tuple[type, ...], tuple[type, ...], tuple[type, ...]]:
    """(UsageError, ClickException, Abort) classes of the click that typer runs on: its
    vendored copy (typer >= 0.2x) and/or the click package."""
    usage: list[type] = []
    click_exc: list[type] = []
    abort: list[type] = [typer.Abort]
    for name in ("typer._click.exceptions", "click.exceptions"):
        try:
            mod = importlib.import_module(name)
        except ImportError:
            continue
        usage.append(mod.UsageError)
        click_exc.append(mod.ClickException)
        if hasattr(mod, "Abort"):
            abort.append(mod.Abort)
    return tuple(usage), tuple(click_exc), tuple(abort)


class _OneLineErrors(TyperGroup):
    """The command group, with usage errors (a bad option value, an unknown option) as one
    line on stderr, ``error: ...``, exit code 2, like the ConfigError messages."""

    def main(self, args: Any = None, prog_name: str | None = None,
             complete_var: str | None = None, standalone_mode: bool = True,
             windows_expand_args: bool = True, **extra: Any) -> Any:
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, False, windows_expand_args,
                                **extra)
        import warnings

        usage, click_exc, abort = _click_exceptions()
        shown = warnings.formatwarning
        warnings.formatwarning = _one_line_warning  # put back below: callers keep theirs
        try:
            rv = super().main(args, prog_name, complete_var, False, windows_expand_args,
                              **extra)
        except usage as exc:
            if type(exc).__name__ == "NoArgsIsHelpError":  # bare `rhoguide`: the help
                typer.echo(exc.format_message(), err=True)
            else:
                ctx = getattr(exc, "ctx", None)
                cmd = f" {ctx.info_name}" if ctx is not None and ctx.parent else ""
                typer.echo(f"error: {exc.format_message()} (see rhoguide{cmd} --help)",
                           err=True)
            sys.exit(getattr(exc, "exit_code", 2))
        except click_exc as exc:
            exc.show()
            sys.exit(getattr(exc, "exit_code", 1))
        except abort:
            typer.echo("Aborted!", err=True)
            sys.exit(1)
        finally:
            warnings.formatwarning = shown
        sys.exit(rv if isinstance(rv, int) else 0)


# rich_markup_mode=None: help texts are plain text, so units in brackets or parentheses are
# printed as written (Rich markup would delete "[deg]").
app = typer.Typer(
    name="rhoguide",
    help="Planetary entry guidance with learned atmospheric density estimation.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_show_locals=False,
    rich_markup_mode=None,
    cls=_OneLineErrors,
)


def _version_callback(value: bool) -> None:
    if value:
        from rhoguide import __version__

        typer.echo(f"rhoguide {__version__}")
        raise typer.Exit()


@app.callback()
def _main(
    version: bool = typer.Option(False, "--version", help="print the version and exit",
                                 callback=_version_callback, is_eager=True),
) -> None:
    """Planetary entry guidance with learned atmospheric density estimation."""


def _one_line_warning(message: Warning | str, category: type[Warning], filename: str,
                      lineno: int, line: str | None = None) -> str:
    """Warnings on the command line: ``warning: ...``, one line, no source line."""
    return f"warning: {message}\n"


# Command modules register themselves on ``app`` when imported (one name per module).
from rhoguide.cli import (  # noqa: E402,F401,I001
    _core,
    _calibrate,
    _campaign,
    _export,
    _generalize,
    _learning,
    _report,
    _study,
)
