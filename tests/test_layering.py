"""The layers stand apart: nothing in sim_core/ imports server/ or the CLI package, and the
service's HTTP process loads nothing of the sim process."""

from __future__ import annotations

import ast
import subprocess
import sys

from support import REPO


def imported_modules(source: str) -> set[str]:
    """Top-level names of every module a Python source imports."""
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and getattr(node.func, "id", None) == "__import__" and node.args:
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                names.add(arg.value.split(".")[0])
    return names


def test_the_checker_sees_every_import_form():
    src = "import server.app\nfrom slungsim import cli\nx = __import__('server.cli')\nfrom . import y\n"
    assert imported_modules(src) == {"server", "slungsim"}


def test_sim_core_imports_neither_server_nor_the_cli():
    offenders = {
        str(path.relative_to(REPO)): sorted(found)
        for path in sorted((REPO / "sim_core").rglob("*.py"))
        if (found := imported_modules(path.read_text()) & {"server", "slungsim"})
    }
    assert not offenders, f"sim_core must not depend on the layers above it: {offenders}"


def test_the_http_process_loads_no_module_of_the_sim_process():
    """server/sim/ runs in the sim process: the service's own process (the routes, the scene, the
    client) works through server.contract and never imports it (it would load the loop's stack)."""
    code = "import sys, server.app, server.cli; print(' '.join(sorted(m for m in sys.modules if m.startswith('server.'))))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True).stdout.split()
    assert "server.http.app" in out and "server.scene.live" in out  # the check sees what loaded
    assert [m for m in out if m == "server.sim" or m.startswith("server.sim.")] == []
