"""Project hygiene: the lint rules of pyproject.toml ([tool.ruff.lint]) hold for the whole project (unused imports,
undefined names, import order and the other selected checks fail the suite, so they never land), and every Python
package folder is listed for installation (a non-editable install would silently drop one that is not)."""

import subprocess
import sys
from pathlib import Path

import tomllib


def test_ruff_finds_nothing(project_root):
    r = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--output-format", "concise", "."],
                       cwd=project_root, capture_output=True, text=True, check=False)
    assert r.returncode == 0, f"ruff check . reports (fix with: ruff check --fix .):\n{r.stdout}{r.stderr}"


def test_every_package_folder_is_installed(project_root):
    cfg = tomllib.loads((Path(project_root) / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    found = set()
    for name, folder in cfg["package-dir"].items():
        root = Path(project_root) / folder
        for module in root.rglob("*.py"):  # a folder of modules is a package (namespace packages included)
            found.add(".".join((name, *module.parent.relative_to(root).parts)))
    assert found == listed, f"not listed in [tool.setuptools] packages: {sorted(found - listed)}; " \
                            f"listed but missing: {sorted(listed - found)}"
