"""
Build the `Localizer` the node runs: weights + tile DB (mmap) + `LocalizerConfig`.

Network weights score particles against the DB's tile embeddings; warp-field weights
(`rewag warp-field train`) against the DB's field map (`rewag db field`).

The only place where the node constructs the ROS-free layers (model, maps, localization).
Empty paths mean the shipped defaults (`rewag_ros.base.paths.default_paths`): the bundled
demo database, and the shipped network, or the shipped warp field when the database holds a
field map (a user who built one for real imagery gets the model that works on it).
"""

from __future__ import annotations

from pathlib import Path

from rewag_ros.base.errors import ConfigError, DatabaseError, ModelError
from rewag_ros.base.geodesy import LocalTangentPlane
from rewag_ros.base.paths import default_paths, default_weights


def resolve_paths(weights_path: str, db_path: str) -> tuple[Path, Path]:
    """
    Parameter strings -> (weights file, DB directory); empty -> shipped defaults.

    Empty ``weights_path``: the shipped warp field if the database holds a field map, else the
    shipped network.
    """
    defaults = default_paths()
    db = Path(db_path).expanduser() if db_path else defaults['demo_db']
    if weights_path:
        weights = Path(weights_path).expanduser()
    else:
        weights = default_weights(db)
    if not weights.is_file():
        raise ConfigError(f'weights_path: {weights} does not exist (train with `rewag train` '
                          'or point weights_path at a .safetensors file)')
    if not db.is_dir():
        raise ConfigError(f'db_path: {db} is not a directory (build one with `rewag db build`)')
    return weights, db


def build_localizer(node_cfg, loc_cfg):
    """(GeolocalizerConfig, LocalizerConfig) -> (Localizer, LocalTangentPlane | None)."""
    import torch

    from rewag_ros.localization.calibration import find_calibration
    from rewag_ros.localization.localizer import Localizer
    from rewag_ros.maps.tile_db import TileDatabase
    from rewag_ros.model import load_model

    weights, db_dir = resolve_paths(node_cfg.weights_path, node_cfg.db_path)
    # Extra OpenMP threads contend with the node's own threads and other processes; on this
    # class of CPU one thread gave 17-22 ms per update against up to 1.2 s with two under load.
    torch.set_num_threads(node_cfg.torch_threads)
    from rewag_ros.model.field_ground import is_field_file
    if is_field_file(weights):
        # a warp field: particles are scored through the DB's field map (`rewag db field`)
        from rewag_ros.maps.field_map import open_field
        try:
            ground, db, fmap = open_field(weights, db_dir)
        except DatabaseError as exc:
            if node_cfg.weights_path:
                raise
            raise DatabaseError(f'weights_path is unset and {db_dir} holds a field map, so the '
                                f'shipped warp field {weights} was used: {exc}. Set '
                                f'weights_path to the field that built the map') from exc
        localizer = Localizer(loc_cfg, ground, db, find_calibration(weights, ground.identity),
                              field_map=fmap)
        return localizer, _plane(db)
    try:
        model = load_model(weights)
    except (OSError, ValueError) as exc:
        raise ModelError(f'cannot load weights {weights}: {exc}') from exc
    db = TileDatabase.open(db_dir, model=model)
    if db is None:  # pragma: no cover - defensive
        raise DatabaseError(f'cannot open {db_dir}')
    # The weights' measurement calibration (`rewag calibrate`), when stored next to them.
    localizer = Localizer(loc_cfg, model, db, find_calibration(weights, model.identity))
    return localizer, _plane(db)


def _plane(db) -> LocalTangentPlane | None:
    origin = db.geo_origin
    return LocalTangentPlane(*origin) if origin is not None else None
