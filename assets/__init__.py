"""MJCF models shipped with telerecon."""

from importlib.resources import files
from pathlib import Path


def asset_path(name: str) -> Path:
    """Return the path of a bundled asset, e.g. ``asset_path("two_link_arm.xml")``."""
    return Path(str(files(__name__).joinpath(name)))
