"""The documentation: the site builds strictly (every link and anchor resolves, every page is in the nav, the
command reference generates from the CLI), and the README stays a front page."""

import html
import os
import re
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def test_the_docs_site_builds_strictly(tmp_path):
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")], cwd=REPO,
                       capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    page = (tmp_path / "site" / "reference" / "cli" / "index.html").read_text()
    reference = html.unescape(re.sub(r"<[^>]+>", "", page))
    assert "Usage: cli.py finetune [OPTIONS]" in reference and "Usage: cli.py robot emulate [OPTIONS]" in reference


def test_the_readme_is_a_front_page():
    lines = (REPO / "README.md").read_text().splitlines()
    assert len(lines) <= 250
    first = next(i for i, line in enumerate(lines) if line.startswith(("make ", "python ")))
    assert first < 20
    for target in re.findall(r"\]\(((?!https?:)[^)#]+)", "\n".join(lines)):  # every link to a file resolves
        assert (REPO / target).exists(), target
