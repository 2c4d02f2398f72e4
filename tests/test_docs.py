"""What a newcomer reads: the README's test command is CI's, and the product page stays short."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _editable_install(text: str) -> str:
    (match,) = re.findall(r'pip install (?:--quiet )?-e "?(\.[^"\s]*)"?', text)
    return match


def test_the_readme_test_command_installs_what_ci_installs_and_runs_the_same_pytest():
    readme = (ROOT / "README.md").read_text()
    (command,) = [line for line in readme.splitlines() if "python -m pytest" in line]
    ci = (ROOT / ".ci" / "run").read_text()
    assert _editable_install(command) == _editable_install(ci.split("# The README's test command:")[0])
    assert command.rstrip().endswith("python -m pytest -q")
    assert ci.rstrip().splitlines()[-1] == "python -m pytest -q"
    assert "pip install torch==2.13.0" in command and "pip install --quiet torch==2.13.0" in ci


def test_the_readme_stays_a_product_page_under_16_kb():
    assert len((ROOT / "README.md").read_bytes()) < 16_000
