"""Every command's ``--help`` prints usage and exits 0 (argparse %-formats help strings, so a
stray "%" in a pydantic description once turned ``slungsim train --help`` into an error)."""

from __future__ import annotations

import argparse

import pytest

from slungsim.cli import build_parser, main


def _commands() -> list[str]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sorted(sub.choices)


def test_every_command_is_listed():
    assert {"simulate", "paper", "bench", "train", "certify", "serve"} <= set(_commands())


@pytest.mark.parametrize("argv", [[]] + [[c] for c in _commands()], ids=lambda a: a[0] if a else "slungsim")
def test_help_exits_zero(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main([*argv, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: slungsim")
    assert "error" not in out.splitlines()[0]
