"""The command line's convention, declared once (docs/cli.md): exit codes, the one-line error,
help that shows every default, and the options every command spells the same way.

Every ``slungsim`` command is built on ``Parser`` and run by ``run``; its handler returns one of
the exit codes below and raises ``UsageError`` (exit 2) or ``Failure`` (exit 1) for the user's
mistakes. Anything else is a bug: one line on stderr all the same (``SLUNGSIM_DEBUG=1`` shows the
traceback).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable

from sim_core.assets import ENV_MODELS_DIR

EXIT_OK = 0
EXIT_FAILURE = 1  # the command could not do its work: an unreadable or refused file, a failed run
EXIT_USAGE = 2  # bad options, or an input document that fails validation
EXIT_LEFT_DOMAIN = 3  # a flight left the model's domain (simulate, replay, paper, campaign)
EXIT_MISMATCH = 4  # replay --compare: the replay differs from the compared run
EXIT_INTERRUPTED = 130  # Ctrl-C

EXIT_CODES = {
    EXIT_OK: "success",
    EXIT_FAILURE: "the command could not do its work (an unreadable or refused file, a failed run)",
    EXIT_USAGE: "bad options, or an input document that fails validation",
    EXIT_LEFT_DOMAIN: "a flight left the model's domain (simulate, replay, paper, campaign)",
    EXIT_MISMATCH: "replay: the replayed traces differ from the compared run",
    EXIT_INTERRUPTED: "interrupted (Ctrl-C)",
}


class UsageError(Exception):
    """Bad options or an invalid input document; exit code 2."""

    def __init__(self, message: str, *, prog: str | None = None, parser_error: bool = False) -> None:
        super().__init__(message)
        self.prog, self.parser_error = prog, parser_error


class Failure(Exception):
    """The command could not do its work (a refused checkpoint, a failed run); exit code 1."""


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option that takes a value, or switches something on by default, shows its default;
    an option whose help already says what its default is, or that has none (None), keeps its
    help as written, so "None" is never printed."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if isinstance(action, argparse.BooleanOptionalAction):
            # Python 3.10-3.12 append "(default: %(default)s)" themselves, 3.13 does not
            text = text.replace(" (default: %(default)s)", "")
            if "default" not in text and action.default is not None:
                text += f" (default: {'on' if action.default else 'off'})"
            return text
        if "default" in text or not action.option_strings or action.required:
            return text
        if action.default is None or action.default is False or action.default is argparse.SUPPRESS or action.nargs == 0:
            return text
        return text + " (default: %(default)s)"


class RawDescriptionFormatter(argparse.RawDescriptionHelpFormatter, HelpFormatter):
    """``HelpFormatter`` that keeps the description's and epilog's line breaks."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (``UsageError``), not the usage block."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        raise UsageError(message, prog=self.prog, parser_error=True)


def bounded(lo: float, hi: float, kind=float):
    """An argparse type: a number of ``kind`` within [lo, hi]."""

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {'an integer' if kind is int else 'a number'}: {text!r}") from None
        if not (lo <= v <= hi):
            raise argparse.ArgumentTypeError(f"{v} is outside [{lo}, {hi}]")
        return v

    return parse


# ----- the options every command spells the same way -----


def add_json_arg(sp: argparse.ArgumentParser) -> None:
    """``--json``: the result as one compact JSON line, the only line on stdout."""
    sp.add_argument("--json", action="store_true", help="print the result as one compact JSON line, alone on stdout (no progress bar)")


def add_compile_arg(sp: argparse.ArgumentParser, *, default: bool | None, help: str) -> None:
    """``--compile/--no-compile``: fly (or train) the torch.compile'd code or the eager one."""
    sp.add_argument("--compile", action=argparse.BooleanOptionalAction, default=default, help=help)


def add_quiet_arg(sp: argparse.ArgumentParser, what: str = "progress bar") -> None:
    sp.add_argument("--quiet", action="store_true", help=f"no {what}")


def deprecated_alias(sp: argparse.ArgumentParser, old: str, new: str, **kwargs) -> None:
    """An old spelling of ``new`` that still parses, hidden from --help (docs/cli.md lists it)."""
    dest = new.lstrip("-").replace("-", "_")
    sp.add_argument(old, dest=kwargs.pop("dest", dest), help=argparse.SUPPRESS, **kwargs)


def json_line(obj) -> str:
    """The one compact JSON line every command prints its result as."""
    return json.dumps(obj, separators=(",", ":"))


def print_result(obj) -> None:
    print(json_line(obj), flush=True)


def error_line(prog: str, message: str) -> str:
    """``slungsim CMD: error: MESSAGE``, argparse's own style, on one line."""
    return f"{prog}: error: {' '.join(str(message).split())}"


def run(parser: Parser, argv: list[str] | None, *, prepare: Callable | None = None) -> int:
    """Parse ``argv``, call the command's handler and map what it raises to the exit codes."""
    debug = bool(os.environ.get("SLUNGSIM_DEBUG"))
    prog = parser.prog
    try:
        args = parser.parse_args(argv)
        if getattr(args, "command", None):
            prog = f"{parser.prog} {args.command}"
        if getattr(args, "json", False) and hasattr(args, "quiet"):
            args.quiet = True  # --json: the result line alone, no progress bar either
        if prepare is not None:
            prepare(args)
        return int(args.func(args) or 0)
    except UsageError as e:
        where = e.prog or prog
        if where == parser.prog:  # argparse reports unknown options at the top: name the command
            where = next((f"{parser.prog} {a}" for a in (argv if argv is not None else sys.argv[1:]) if a in _commands(parser)), where)
        hint = f" (see {where} --help)" if e.parser_error else ""
        print(error_line(where, f"{e}{hint}"), file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as e:
        print(error_line(prog, str(e) or "interrupted"), file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as e:  # noqa: BLE001 - the promise is one line, never a traceback
        if debug:
            raise
        print(error_line(prog, failure_message(e)), file=sys.stderr)
        return EXIT_FAILURE


def _commands(parser: argparse.ArgumentParser) -> set[str]:
    return {c for a in parser._actions if isinstance(a, argparse._SubParsersAction) for c in a.choices}


def failure_message(e: Exception) -> str:
    """One line for an exception: its message, prefixed by its type where that is not one of the
    user-facing kinds (a bug must still read as one line); a refused checkpoint is a ValueError."""
    text = str(e).strip()
    msg = text.splitlines()[0][:300] if text else type(e).__name__
    plain = isinstance(e, (Failure, ValueError, OSError))
    return msg if plain else f"unexpected {type(e).__name__}: {msg}"


def add_models_dir_arg(sp: argparse.ArgumentParser) -> None:
    """``--models-dir``: where bare checkpoint names are looked up."""
    sp.add_argument(
        "--models-dir",
        metavar="DIR",
        help=f"folder of checkpoints for bare names (default: ${ENV_MODELS_DIR}, else the shipped models)",
    )
