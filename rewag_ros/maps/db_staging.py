"""
Atomic tile-database folders: a build is written beside its target and renamed into place.

`staging` creates the hidden sibling ``.NAME.building-*`` that a build writes into; `commit`
renames it to the target, so a failed or interrupted build leaves nothing that
`TileDatabase.open` accepts and never damages a database already at the target (a rebuild
replaces it only once complete, keeping its drivable map when the area and origin are the
same). `check_target` refuses a target that is a file or holds anything but tile-database files.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

import yaml

from rewag_ros.base.errors import DatabaseError
from rewag_ros.maps.drivable import CONFIG_NAME as DRIVABLE_CONFIG
from rewag_ros.maps.drivable import FILE_NAME as DRIVABLE_FILE
from rewag_ros.maps.field_map import CONFIG_NAME as FIELD_MAP_CONFIG
from rewag_ros.maps.field_map import FILE_NAME as FIELD_MAP_FILE
from rewag_ros.maps.tile_db import EMB_NAME, META_NAME, OVERVIEW_NAME, VALID_NAME
from rewag_ros.maps.tile_grid import TileGrid

BUILD_CONFIG_NAME = 'build_config.yaml'
# a rebuild drops the field map: it is tied to the old build's bounds (`rewag db field` again)
DB_FILES = {META_NAME, EMB_NAME, VALID_NAME, OVERVIEW_NAME, BUILD_CONFIG_NAME, DRIVABLE_FILE,
            DRIVABLE_CONFIG, FIELD_MAP_FILE, FIELD_MAP_CONFIG}


def check_target(out: Path) -> None:
    """Refuse an ``out`` that a build must not replace (a file, or a folder of other files)."""
    if not out.exists():
        return
    if not out.is_dir():
        raise DatabaseError(f'{out} exists and is not a folder; choose another output folder')
    if Path.cwd().resolve().is_relative_to(out.resolve()):
        raise DatabaseError(f'{out} is (or holds) the current directory, which a build cannot '
                            'replace; run from elsewhere or choose another output folder')
    other = sorted(p.name for p in out.iterdir() if p.name not in DB_FILES)
    if other:
        raise DatabaseError(f'{out} holds files that are not part of a tile database '
                            f'({", ".join(other[:5])}); refusing to replace it: choose a new '
                            'or empty output folder')


def staging(out: Path) -> Path:
    """Create the hidden sibling folder that the build of ``out`` is written into."""
    out = Path(os.path.abspath(out))
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=f'.{out.name}.building-', dir=out.parent))
    except OSError as exc:
        raise DatabaseError(f'cannot create a build folder next to {out}: {exc.strerror or exc}'
                            ) from exc


def commit(tmp: Path, out: Path, grid: TileGrid, geo_origin: list) -> None:
    """Rename the finished build ``tmp`` to ``out``; a database already there goes last."""
    out = Path(os.path.abspath(out))
    try:
        if not out.exists():
            os.rename(tmp, out)
            return
        keep_drivable(out, tmp, grid, geo_origin)
        old = tmp.with_name(tmp.name.replace('.building-', '.old-', 1))
        os.rename(out, old)
        try:
            os.rename(tmp, out)
        except BaseException:
            os.rename(old, out)
            raise
    except OSError as exc:
        raise DatabaseError(f'cannot move the finished build {tmp} to {out}: '
                            f'{exc.strerror or exc}') from exc
    shutil.rmtree(old, ignore_errors=True)


def keep_drivable(old: Path, new: Path, grid: TileGrid, geo_origin: list) -> None:
    """Copy the old DB's drivable map into the rebuild if its area and origin are the same."""
    if not (old / DRIVABLE_FILE).is_file():
        return
    try:
        meta = yaml.safe_load((old / META_NAME).read_text()) or {}
        same = (meta.get('bounds') == list(grid.bounds) and meta.get('frame', {}).get(
            'geo_origin') == list(geo_origin))
    except (OSError, yaml.YAMLError, AttributeError):
        same = False
    if not same:
        print(f'{old}: the rebuilt database covers another area or origin, so its drivable '
              'map was not kept; add one again with `rewag db drivable`', file=sys.stderr)
        return
    for name in (DRIVABLE_FILE, DRIVABLE_CONFIG):
        if (old / name).is_file():
            shutil.copy2(old / name, new / name)
