"""The wheel must ship every package and the MJCF assets (a non-editable install finds its models)."""

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_every_python_package_is_listed_in_pyproject():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(cfg["tool"]["setuptools"]["packages"])
    found = set()
    for top in ("haptic", "controllers", "viewer"):
        for init in (ROOT / top).rglob("*.py"):
            rel = init.parent.relative_to(ROOT)
            if "__pycache__" not in rel.parts:
                found.add(".".join(rel.parts))
    assert found <= listed, f"add to [tool.setuptools] packages: {sorted(found - listed)}"


def test_assets_are_package_data():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    st = cfg["tool"]["setuptools"]
    assert st["package-dir"]["haptic._assets"] == "assets"
    assert "mjcf/*.xml" in st["package-data"]["haptic._assets"]
    assert (ROOT / "assets" / "mjcf" / "master.xml").is_file()
