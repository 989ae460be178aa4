"""Every command's ``--help`` prints usage and exits 0, and follows the one convention of
docs/cli.md: --out for outputs, --json on every command with a result, --compile/--no-compile
where compiling applies, every default shown and no "None", meaningful metavars, the same names
for the same things, ``--version``, and one error format. All of it in-process, from the parsers.

(argparse %-formats help strings, so a stray "%" in a pydantic description once turned
``slungsim train --help`` into an error.)
"""

from __future__ import annotations

import argparse
import re
from importlib.metadata import version
from pathlib import Path

import pytest

from sim_core import cli_base
from slungsim.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]

RESULT_COMMANDS = {"simulate", "replay", "paper", "bench", "train", "certify", "campaign", "sweep"}
COMPILE_COMMANDS = {"simulate", "replay", "paper", "bench", "train", "campaign", "serve"}
# spellings the convention replaced; old ones may parse as hidden aliases, never show
RETIRED = {"--out-dir", "--output", "--output-dir", "--outdir", "--lam", "--certify-horizon-s", "--certify-lam"}


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


PARSERS = _subparsers()


def _options(p: argparse.ArgumentParser) -> list[argparse.Action]:
    """The options --help shows (not -h, not hidden aliases)."""
    return [
        a for a in p._actions
        if a.option_strings and a.help != argparse.SUPPRESS and not isinstance(a, (argparse._HelpAction, argparse._VersionAction))
    ]


def _shown(p: argparse.ArgumentParser) -> set[str]:
    return {s for a in _options(p) for s in a.option_strings}


def _help_of(p: argparse.ArgumentParser, action: argparse.Action) -> str:
    return p._get_formatter()._expand_help(action)


def test_every_command_is_listed():
    assert {"simulate", "replay", "paper", "bench", "train", "certify", "campaign", "sweep", "serve"} == set(PARSERS)


@pytest.mark.parametrize("argv", [[]] + [[c] for c in sorted(PARSERS)], ids=lambda a: a[0] if a else "slungsim")
def test_help_exits_zero_and_prints_no_none(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main([*argv, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: slungsim")
    assert "error" not in out.splitlines()[0]
    assert not re.search(r"\bNone\b", out), out


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_every_option_has_help_a_shown_default_and_a_meaningful_metavar(name):
    p = PARSERS[name]
    for a in _options(p):
        flag = a.option_strings[-1]
        text = _help_of(p, a)
        assert text.strip(), f"{name} {flag}: no help"
        takes_value = a.nargs != 0
        switches_on = isinstance(a, argparse.BooleanOptionalAction)
        extra_output = re.match(r"(with [^:]+: )?also ", text)  # written only when given
        if (takes_value or switches_on) and not a.required and not extra_output:
            assert "default" in text, f"{name} {flag}: the default is not shown: {text!r}"
        if takes_value:
            assert a.choices is not None or a.metavar, f"{name} {flag}: argparse's own metavar {a.dest.upper()}"
            assert a.metavar not in ("V", "VALUE") and "CFG_" not in str(a.metavar or ""), f"{name} {flag}: metavar {a.metavar}"
        else:
            assert a.metavar is None


@pytest.mark.parametrize("name", sorted(PARSERS))
def test_outputs_json_and_compile_are_spelled_alike(name):
    p = PARSERS[name]
    shown = _shown(p)
    assert not shown & RETIRED, f"{name}: {shown & RETIRED}"
    assert ("--out" in shown) == (name != "serve"), f"{name}: every command with an output writes it to --out"
    if name in RESULT_COMMANDS:
        (j,) = [a for a in _options(p) if "--json" in a.option_strings]
        assert isinstance(j, argparse._StoreTrueAction), name
    compile_ = [a for a in _options(p) if "--compile" in a.option_strings]
    assert bool(compile_) == (name in COMPILE_COMMANDS), name
    for a in compile_:
        assert isinstance(a, argparse.BooleanOptionalAction) and "--no-compile" in a.option_strings, name


def test_certify_and_train_name_lambda_samples_and_horizon_alike():
    certify, train = _shown(PARSERS["certify"]), _shown(PARSERS["train"])
    assert {"--lambda", "--samples", "--horizon", "--models-dir"} <= certify
    assert {"--lambda", "--certify-samples", "--certify-horizon", "--certify-lambda"} <= train
    for name in ("simulate", "paper", "replay", "certify", "campaign", "serve"):
        assert "--models-dir" in _shown(PARSERS[name]), name


def test_retired_spellings_still_parse_as_the_new_options():
    ap = build_parser()
    assert ap.parse_args(["paper", "--out-dir", "o"]).out == "o"
    a = ap.parse_args(["train", "--out", "m.pt", "--lam", "0.7", "--certify-horizon-s", "5"])
    assert a.cfg_lam == "0.7" and a.cfg_certify_horizon_s == "5"
    assert ap.parse_args(["train", "--out", "m.pt", "--lambda", "0.7"]).cfg_lam == "0.7"
    assert ap.parse_args(["train", "--out", "m.pt", "--no-compile"]).cfg_compile is False
    assert ap.parse_args(["train", "--out", "m.pt"]).cfg_compile is None  # the config file decides
    assert ap.parse_args(["bench", "--no-train"]).train is False


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"slungsim {version('slungsim')}"


@pytest.mark.parametrize(
    "argv, prog, fragment",
    [
        (["simulate"], "slungsim simulate", "the following arguments are required: --out"),
        (["no-such-command"], "slungsim", "invalid choice"),
        (["campaign", "c.yaml", "--out", "o", "--device", "cuda"], "slungsim campaign", "unrecognized arguments: --device cuda"),
        (["certify", "ccm_default.pt", "--samples", "0"], "slungsim certify", "argument --samples: 0 is outside"),
        (["certify", "no_such_checkpoint.pt"], "slungsim certify", "no_such_checkpoint"),
        (["train", "--out", "m.pt", "--epochs", "zero"], "slungsim train", "epochs"),
        (["campaign", "no_such_file.yaml", "--out", "o"], "slungsim campaign", "cannot read"),
        (["simulate", "--out", "o.npz", "--record", "r.json"], "slungsim simulate", "--record needs --scenario"),
    ],
)
def test_one_error_format(argv, prog, fragment, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == cli_base.EXIT_USAGE
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"{prog}: error: ") and fragment in err, err
    assert not list(tmp_path.iterdir())  # nothing written


def test_help_lists_the_exit_codes_that_docs_cli_documents(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    page = (ROOT / "docs" / "cli.md").read_text()
    for code, meaning in cli_base.EXIT_CODES.items():
        assert f"{code} {meaning}" in out
        assert re.search(rf"^\| `?{code}`? \|", page, re.MULTILINE), f"docs/cli.md has no row for exit code {code}"


def test_results_are_one_compact_json_line():
    assert cli_base.json_line({"a": [1, 2.5], "b": "x"}) == '{"a":[1,2.5],"b":"x"}'
    for path in ("sim_core/cli.py", "sim_core/ccm/cli.py", "sim_core/campaign/cli.py", "sim_core/sweep/cli.py", "server/cli.py"):
        source = (ROOT / path).read_text()
        assert "print(json.dumps" not in source, f"{path}: results go through cli_base.print_result"


def test_serve_describes_the_sim_process():
    text = PARSERS["serve"].description
    assert "One process" not in text and "process of its own" in text
