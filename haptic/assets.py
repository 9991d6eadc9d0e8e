"""Locate and load the MJCF models with errors that name the bad file."""

from __future__ import annotations

from pathlib import Path

__all__ = ["mjcf_dir", "mjcf_path", "load_model"]


def mjcf_dir() -> Path:
    """Directory holding the MJCF files.

    In a source checkout (or editable install) it is ``<repo>/assets/mjcf``; in a wheel the same
    files are shipped as the package ``haptic._assets``.
    """
    repo = Path(__file__).resolve().parent.parent / "assets" / "mjcf"
    if repo.is_dir():
        return repo
    from importlib.resources import files

    return Path(str(files("haptic._assets") / "mjcf"))


def mjcf_path(name: str) -> Path:
    """Path of a bundled model (``"master.xml"``, ``"scene_master.xml"`` ...) or of a user file."""
    p = Path(name)
    if p.is_file():
        return p
    candidate = mjcf_dir() / name
    if candidate.is_file():
        return candidate
    raise FileNotFoundError(f"MJCF file not found: {name!r} (looked in the working directory and {mjcf_dir()})")


def load_model(name_or_path: str | Path):
    """Compile an MJCF file into an ``mujoco.MjModel``.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: MuJoCo rejected the file; the message names the file and MuJoCo's reason.
    """
    import mujoco

    path = mjcf_path(str(name_or_path))
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        raise ValueError(f"malformed MJCF file {str(path)!r}: {exc}") from exc
