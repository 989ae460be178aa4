"""The docs site builds with ``mkdocs build --strict`` (every link and anchor resolves, every
docstring of the API reference parses) and holds every page the project names; the README is a
landing page whose links all resolve; LICENSE, NOTICE and CITATION.cff name what they must."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]

PAGES = {
    "index": "slungsim",
    "install": "Installing and running",
    "live-service": "The live service",
    "twin": "A/B twin",
    "scenarios": "Scenarios and recordings",
    "campaigns": "Monte-Carlo campaigns",
    "training": "Training and certification",
    "sweeps": "Sweeps",
    "reproduction": "Reproduce the paper",
    "model": "The model",
    "architecture": "Architecture",
    "benchmarks": "Benchmarks",
    "benchmarks-history": "Benchmarks: history",
    "history": "History",
    "troubleshooting": "Troubleshooting",
    "glossary": "Glossary",
    "cli": "Command line",
    "python-api": "Python API",
}
# the API reference: a page per module group, and objects it must document
API = {
    "api/sim_core": ["sim_core.simulate", "sim_core.preset", "sim_core.ClosedLoop", "sim_core.Traces"],
    "api/params": ["sim_core.params.SimParams"],
    "api/ccm": ["sim_core.ccm.load", "sim_core.ccm.certify.certify", "sim_core.ccm.train.TrainConfig"],
    "api/scenarios": ["sim_core.scenario.load_scenario", "sim_core.recording.replay"],
    "api/campaign": ["sim_core.campaign.run_campaign", "sim_core.campaign.bound.Bound"],
    "api/sweep": ["sim_core.sweep.run_sweep"],
    "api/twin": ["sim_core.twin.fork"],
}


@pytest.mark.slow
def test_the_site_builds_strictly_with_every_page_and_the_api_reference(tmp_path):
    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    r = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--quiet", "-f", str(ROOT / "mkdocs.yml"), "-d", str(site)],
        cwd=ROOT, capture_output=True, text=True, timeout=300, env=env,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for page, title in PAGES.items():
        html = site / ("index.html" if page == "index" else f"{page}/index.html")
        assert html.is_file(), page
        assert "<h1" in (text := html.read_text()) and title in text, page
    for page, objects in API.items():
        html = (site / page / "index.html").read_text()
        for name in objects:
            assert f'id="{name}"' in html, f"{page}: {name} is not documented"
    assert (site / "twin.png").is_file()  # the pictures travel with the pages


def test_every_docs_page_is_in_the_nav_and_every_nav_entry_exists():
    nav = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"]

    def files(entries):
        for e in entries:
            for v in e.values():
                yield from files(v) if isinstance(v, list) else [v]

    listed = set(files(nav))
    pages = {p.relative_to(ROOT / "docs").as_posix() for p in (ROOT / "docs").rglob("*.md")}
    assert listed == pages, (listed ^ pages)
    assert {f"{p}.md" for p in PAGES} | {f"{p}.md" for p in API} <= pages


def test_the_glossary_defines_the_terms_the_docs_use():
    text = (ROOT / "docs" / "glossary.md").read_text()
    for term in ("**p1.**", "**p2.**", "**C2.**", "**k\\* (the feed-forward).**", "**The envelope.**", "**The bound.**"):
        assert term in text, term


def test_the_readme_is_a_landing_page_whose_links_resolve():
    text = (ROOT / "README.md").read_text()
    assert len(text.encode()) < 12_000
    head = text[:1500]
    assert "![" in head and "github.com/maxl-xy/ACC2026" in head  # a picture and the authors' code up top
    for heading in ("## Prerequisites", "## Your first five minutes in the browser", "## Reproduce the paper", "## License and citation"):
        assert heading in text, heading
    for cmd in ("./dev run", "./dev test", "pip install .", "docker build", "slungsim paper"):
        assert cmd in text, cmd
    assert "@inproceedings{" in text and "@software{" in text
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if not target.startswith(("http://", "https://")):
            assert (ROOT / target).exists(), f"README links to a missing {target}"


def test_license_notice_and_citation():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "Apache-2.0" and "Apache License" in (ROOT / "LICENSE").read_text()[:200]
    notice = (ROOT / "NOTICE").read_text()
    third_party = ["models/acc2026_authors.pt", *[f"tests/data/{p.name}" for p in (ROOT / "tests" / "data").iterdir() if p.name != "README.md"]]
    for path in third_party:
        assert path in notice or Path(path).name in notice, f"NOTICE does not name {path}"
    assert "publishes no license" in notice and "What the wheel carries" in notice
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] and cff["license"] == "Apache-2.0"
    assert cff["preferred-citation"]["title"].startswith("A Robust Neural Control Design")
