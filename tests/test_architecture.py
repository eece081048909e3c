"""docs/ARCHITECTURE.md's package table and import layers, enforced: the import-linter contracts in
pyproject.toml, and ruff."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _lint_imports() -> str | None:
    """import-linter's script beside this interpreter (a venv's Python run without activating the venv
    has its scripts off PATH), else on PATH."""
    beside = Path(sys.executable).with_name("lint-imports")
    return str(beside) if beside.is_file() else shutil.which("lint-imports")


def test_import_contracts_hold():
    lint_imports = _lint_imports()
    assert lint_imports, "import-linter is a test dependency: pip install -e '.[test]'"
    result = subprocess.run([lint_imports], cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout


def test_ruff_is_clean():
    result = subprocess.run([sys.executable, "-m", "ruff", "check", "."], cwd=ROOT, capture_output=True,
                            text=True)
    if "No module named ruff" in result.stderr:
        pytest.fail("ruff is a test dependency: pip install -e '.[test]'")
    assert result.returncode == 0, result.stdout + result.stderr


def test_the_readme_points_at_files_that_exist_and_keeps_its_quick_start():
    readme = (ROOT / "README.md").read_text()
    targets = re.findall(r"\]\(([^)\s]+)\)", readme)  # markdown links and images
    local = [t for t in targets if "://" not in t and not t.startswith("#")]
    assert "docs/ARCHITECTURE.md" in local
    assert any(t.endswith("test_learning_screen_mid_session[80x24].svg") for t in local)  # the screenshot
    assert [t for t in local if not (ROOT / t).is_file()] == []
    assert "pip install -e . && flinglab\n" in readme
    assert "pip install -e '.[test]' && python -m pytest -q\n" in readme
