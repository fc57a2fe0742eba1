"""
Where the package's installed data lives (config, shipped model, demo data).

On a colcon/ROS install the files are in ``share/rewag_ros`` (found with ament_index); in a
source checkout (``pip install -e .``) they are read from the repository root.
"""

from __future__ import annotations

from pathlib import Path

PACKAGE = 'rewag_ros'
# a warp field tabulated over a tile database, stored in its folder (`rewag db field`)
FIELD_MAP_FILE = 'field_map.safetensors'
_REPO_ROOT = Path(__file__).resolve().parents[2]


def share_dir() -> Path:
    """Return the directory holding ``config/``, ``models/`` and ``data/`` of this package."""
    if (_REPO_ROOT / 'package.xml').is_file() and (_REPO_ROOT / 'config').is_dir():
        return _REPO_ROOT
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(PACKAGE))
    except (ImportError, LookupError, ValueError):
        return _REPO_ROOT


def default_paths() -> dict[str, Path]:
    """Return the default files a user gets without configuring anything."""
    root = share_dir()
    return {
        'config': root / 'config' / 'geolocalizer.yaml',
        'model': root / 'models' / 'rewag_default.safetensors',
        'field': root / 'models' / 'warp_field_default.safetensors',
        'demo_db': root / 'data' / 'demo' / 'db',
        'demo_world': root / 'data' / 'demo' / 'world',
    }


def default_weights(db_dir: str | Path) -> Path:
    """Return the shipped weights for a database: the warp field if it holds a field map."""
    return default_paths()['field' if (Path(db_dir) / FIELD_MAP_FILE).is_file() else 'model']
