"""Repository hygiene: tracked files name no paths outside the repository, and published text
(README, docs, model cards, comments, docstrings and strings in sim_core/ and server/) describes
the project, not how it was developed.

Each rule is a plain function of a string, so the tests below also check it on planted samples:
a rule that could never fire would pass silently otherwise.
"""

from __future__ import annotations

import io
import re
import subprocess
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SELF = Path(__file__).resolve().relative_to(ROOT).as_posix()

# ----- rule 1: paths outside the repository -------------------------------------------------

# A path starts at the beginning of a line or after whitespace, a quote, a backtick, a bracket,
# '=' or ','. So URL paths (http://host/docs), paths inside the repository (tests/data) and
# "$HOME/x" never start one.
_START = r"(?:^|(?<=[\s\"'`(\[{=,]))"
_OUTSIDE = re.compile(
    "|".join(
        [
            # the sibling folder of the checkout that held the development material
            r"(?:\.\./)+shared\b",
            _START + r"shared/(?:reference|paper|SPEC)",
            # absolute locations of a particular machine's files
            _START + r"/(?:work|root|tmp|mnt|scratch|media)/",
            _START + r"/(?:home|Users)/[A-Za-z0-9_.-]+",
            r"\b[A-Za-z]:\\Users\\",
        ]
    ),
    re.MULTILINE,
)
# Absolute paths that are not data locations: each names one program's own default, exactly.
# (System paths such as /usr/bin/chromium, /etc/passwd or /var/lib/apt are not matched at all.)
_ALLOWED = (
    "/tmp/torchinductor_$USER",  # where torch's inductor keeps its compile cache by default
)


def outside_paths(text: str) -> list[tuple[int, str]]:
    """(line number, line) for each line of ``text`` that names a path outside the repository."""
    hits = []
    for m in _OUTSIDE.finditer(text):
        if any(text.startswith(a, m.start()) for a in _ALLOWED):
            continue
        line_no = text.count("\n", 0, m.start()) + 1
        if not hits or hits[-1][0] != line_no:
            hits.append((line_no, text.splitlines()[line_no - 1].strip()))
    return hits


# ----- rule 2: development talk in published text -------------------------------------------

_DEV_TALK = re.compile(
    r"\bsessions?\b|\btoday\b|\bquieter day\b|\bthis machine\b|\bthe issue\b"
    r"|\bSPEC\b|\bthe spec(?:ification)?\b"
    r"|\bthis branch\b|\bat the commit\b|\bnot shipped\b",
    re.IGNORECASE,
)
_SPEC_CASE = re.compile(r"\bspec\b")  # lower-case "spec" alone is an ordinary word in a string


def dev_talk(text: str) -> list[tuple[int, str]]:
    """(line number, line) for each line of prose ``text`` that talks about the development."""
    hits = []
    for n, line in enumerate(text.splitlines(), 1):
        for m in _DEV_TALK.finditer(line):
            word = m.group(0)
            if word.lower() == "spec" and _SPEC_CASE.fullmatch(word):
                continue
            hits.append((n, line.strip()))
            break
    return hits


def python_prose(source: str) -> str:
    """The comments and string literals (docstrings, help and messages) of Python source, each
    at its own line number; everything else blanked. Names such as a variable ``spec`` are code."""
    lines = [""] * (source.count("\n") + 2)
    kinds = {tokenize.COMMENT, tokenize.STRING}
    kinds |= {getattr(tokenize, "FSTRING_MIDDLE", tokenize.STRING)}
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type in kinds:
            for k, part in enumerate(tok.string.split("\n")):
                lines[tok.start[0] - 1 + k] += " " + part
    return "\n".join(lines)


# ----- the files ----------------------------------------------------------------------------


def tracked_text_files() -> list[str]:
    """Tracked files that are text (no NUL byte, UTF-8), as repository-relative paths."""
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout: the tracked files are unknown")
    files = []
    for name in out.decode().split("\0"):
        path = ROOT / name
        if not name or not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue
        try:
            data.decode("utf-8")
        except UnicodeDecodeError:
            continue
        files.append(name)
    return files


def published(name: str) -> bool:
    """README and every other Markdown file, docs/, the model cards, and sim_core/ and server/."""
    if name.endswith(".md") or name.startswith("docs/"):
        return True
    if name.startswith("models/") and name.endswith(".json"):
        return True
    return name.startswith(("sim_core/", "server/")) and name.endswith(".py")


def _report(hits: dict[str, list[tuple[int, str]]]) -> str:
    return "\n".join(f"{f}:{n}: {line}" for f, rows in sorted(hits.items()) for n, line in rows)


def test_no_tracked_file_names_a_path_outside_the_repository():
    hits = {}
    for name in tracked_text_files():
        if name == SELF:  # its samples below are violations on purpose
            continue
        found = outside_paths((ROOT / name).read_text(encoding="utf-8"))
        if found:
            hits[name] = found
    assert not hits, "paths outside the repository:\n" + _report(hits)


def test_published_text_speaks_of_the_project_only():
    hits = {}
    for name in tracked_text_files():
        if not published(name):
            continue
        text = (ROOT / name).read_text(encoding="utf-8")
        found = dev_talk(python_prose(text) if name.endswith(".py") else text)
        if found:
            hits[name] = found
    assert not hits, "development talk in published text:\n" + _report(hits)


# ----- the rules fire on planted violations, and only on them -------------------------------


# The planted paths are split into adjacent literals so that this file itself names none.
@pytest.mark.parametrize(
    "text",
    [
        "the paper in `.." "/shared/paper/`",
        "compare with ../.." "/shared/reference/golden.npz",
        '"source_file": "shared/reference/acc2026_model_best.pth.tar"',
        "np.load('/wo" "rk/main/data.npz')",
        "written to /tmp/out.npz",
        'root = "/root/checkpoints"',
        "see /home/alice/runs",
        "open(r'C:\\Users\\bob\\x.npz')",
    ],
)
def test_outside_path_rule_fires(text):
    assert outside_paths("ok line\n" + text) == [(2, text.strip())]


@pytest.mark.parametrize(
    "text",
    [
        "inductor's cache in `/tmp/torchinductor_$USER`",
        'CHROMIUM = "/usr/bin/chromium"',
        '({"json": {"name": "/etc/passwd"}}, 422, "outside models/")',
        "docs at <http://127.0.0.1:8000/docs>, `GET /traces?since=T`",
        "rm -rf /var/lib/apt/lists/*",
        "tests/data/golden_hover_ude_on.npz and docs/model.md",
        "#!/usr/bin/env bash",
        "2>/dev/null",
        "shared memory, a shared/ folder name alone",
        "$HOME/tmp/x and ~/wo" "rk/y",
    ],
)
def test_outside_path_rule_spares_legitimate_paths(text):
    assert outside_paths(text) == []


@pytest.mark.parametrize(
    "text",
    [
        "figures from session 1",
        "11-24 % in 30 s runs today",
        "4.65 % on a quieter day",
        "on this machine: 98 steps/s",
        "the independent check quoted in the issue",
        "x* by RK4 of k* (SPEC) or exact flat",
        "as the specification says",
        "**after** is this branch: trace bodies",
        "run once before, at the commit that added the section",
        "timing scripts around the named functions, not shipped",
    ],
)
def test_dev_talk_rule_fires(text):
    assert dev_talk(text) == [(1, text)]


def test_dev_talk_rule_reads_python_prose_only():
    source = (
        "def parse_signals(spec: str) -> list[str]:\n"
        '    """Comma-separated names."""\n'
        "    names = spec.split(',')  # one per signal\n"
        "    names = names  # kept for the session\n"
        '    raise ValueError(f"bad {spec!r}: as the SPEC says")\n'
    )
    assert [n for n, _ in dev_talk(python_prose(source))] == [4, 5]
    assert dev_talk("msgspec, respectively, a pydantic field spec") == []
