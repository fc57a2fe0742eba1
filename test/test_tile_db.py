"""Tile database: build, memory-mapped round trip, mismatch rejection, GeoTIFF source."""

from pathlib import Path

import numpy as np
import pytest
import torch

from rewag_ros.base.errors import DatabaseError, ShapeError
from rewag_ros.io.imagery import GeoRaster
from rewag_ros.maps.tile_db import TileDatabase
from rewag_ros.maps.tile_db_builder import DbBuildConfig
from rewag_ros.maps.tile_db_builder import build as build_db
from rewag_ros.maps.tile_grid import TileGrid
from rewag_ros.model import ModelConfig, build_model

SPACENET = Path('/work/shared/data/spacenet_atlanta_pan_0p5m.tif')
QUIET = DbBuildConfig(show_progress=False, batch_size=8)


class PatternSource:
    """Deterministic procedural 'satellite' map: smooth colour blobs, any window."""

    bounds = (-100.0, 50.0, 200.0, 290.0)  # 5 x 4 tiles of 60 m
    geo_origin = (47.0, 8.0)

    def render_satellite(self, xmin, ymin, xmax, ymax, px):
        """Render a north-up window."""
        xs = np.linspace(xmin, xmax, px, endpoint=False) + (xmax - xmin) / px / 2
        ys = np.linspace(ymax, ymin, px, endpoint=False) - (ymax - ymin) / px / 2
        x, y = np.meshgrid(xs, ys)
        r = 127 + 120 * np.sin(x / 17.0) * np.cos(y / 23.0)
        g = 127 + 120 * np.sin((x + y) / 31.0)
        b = 127 + 120 * np.cos(x * y / 5000.0)
        return np.stack([r, g, b], -1).astype(np.uint8)


@pytest.fixture(scope='module')
def model():
    return build_model(ModelConfig(backbone='tiny'), seed=0)


@pytest.fixture(scope='module')
def db_dir(tmp_path_factory, model):
    out = tmp_path_factory.mktemp('db')
    build_db(PatternSource(), model, out, QUIET, weights_path='random-tiny')
    return out


def test_round_trip_embeddings_and_metadata(db_dir, model):
    db = TileDatabase.open(db_dir, model=model, tile_size_m=60.0)
    assert db.grid == TileGrid(60.0, 5, 4, -100.0, 50.0)
    assert db.bounds == (-100.0, 50.0, 200.0, 290.0)
    assert isinstance(db.embeddings, np.memmap) and db.embeddings.dtype == np.float16
    assert db.embeddings.shape == (20, model.cfg.embedding_dim)
    assert db.valid.all() and db.geo_origin == (47.0, 8.0)
    m = db.meta
    assert m['model']['identity'] == model.identity and m['metres_per_pixel'] == 120.0 / 128
    assert m['frame']['kind'] == 'enu_local' and m['source']['type'] == 'PatternSource'
    assert (db_dir / 'build_config.yaml').is_file()
    # Row t is the satellite embedding of the footprint centred on tile t.
    src = PatternSource()
    for t in (0, 7, 19):
        cx, cy = db.grid.center_of_flat([t])[0]
        img = src.render_satellite(cx - 60, cy - 60, cx + 60, cy + 60, 128)
        with torch.no_grad():
            ref = model.embed_satellite(model.prepare_satellite(img)[None])[0].numpy()
        np.testing.assert_allclose(db.embeddings[t].astype(np.float32), ref, atol=2e-3)
    overview, bounds = db.overview()
    assert overview.ndim == 3 and overview.shape[0] * 5 == overview.shape[1] * 4
    assert bounds == db.bounds


def test_locate_matches_tile_grid(db_dir):
    db = TileDatabase.open(db_dir)
    rng = np.random.default_rng(0)
    xy = rng.uniform([-150, 0], [250, 340], (5000, 2))
    ids, off = db.locate(xy)
    np.testing.assert_array_equal(ids, db.grid.flat_index(xy))
    inside = ids >= 0
    np.testing.assert_allclose(off[inside], db.grid.offset_from_center(xy[inside]))
    assert np.all(np.abs(off[inside]) <= 30.0)
    # the compiled lookup: non-finite points are outside, exact cell edges as the grid has them
    edges = np.array([[np.nan, 10.0], [10.0, np.inf], [-np.inf, 0.0], [60.0, 120.0],
                      [db.bounds[0], db.bounds[1]], [db.bounds[2], 5.0], [1e300, 0.0]])
    ids, off = db.locate(edges)
    np.testing.assert_array_equal(ids[:3], -1)
    np.testing.assert_array_equal(ids[3:], db.grid.flat_index(edges[3:]))
    assert db.locate(np.zeros((0, 2)))[0].shape == (0,)
    with pytest.raises(ShapeError):
        db.locate(np.zeros((3, 3)))


def test_refuses_other_model_and_geometry(db_dir, model):
    other = build_model(ModelConfig(backbone='tiny'), seed=1)
    with pytest.raises(DatabaseError, match='rebuild the database with these weights'):
        TileDatabase.open(db_dir, model=other)
    wider = build_model(ModelConfig(backbone='tiny', sat_footprint_m=90.0), seed=0)
    with pytest.raises(DatabaseError, match='tile geometry'):
        TileDatabase.open(db_dir, model=wider)
    with pytest.raises(DatabaseError, match='50'):
        TileDatabase.open(db_dir, tile_size_m=50.0)
    with pytest.raises(DatabaseError, match="model's tile size"):
        build_db(PatternSource(), model, db_dir.parent / 'x',
                 DbBuildConfig(tile_size_m=50.0, show_progress=False))


def test_block_rendering_equals_tile_by_tile(tmp_path, db_dir, model):
    # Blocks of 3 x 3 tiles (not dividing the 5 x 4 grid) vs one render per tile.
    per_tile = build_db(PatternSource(), model, tmp_path / 'single',
                        DbBuildConfig(show_progress=False, block_tiles=1))
    blocks = build_db(PatternSource(), model, tmp_path / 'blocks',
                      DbBuildConfig(show_progress=False, block_tiles=3, batch_size=7))
    np.testing.assert_allclose(per_tile.embeddings.astype(np.float32),
                               blocks.embeddings.astype(np.float32), atol=2e-3)
    np.testing.assert_array_equal(per_tile.overview()[0], blocks.overview()[0])


def test_missing_or_corrupt(tmp_path, db_dir):
    with pytest.raises(DatabaseError, match='not a tile database'):
        TileDatabase.open(tmp_path)
    bad = tmp_path / 'bad'
    bad.mkdir()
    for name in ('db.yaml', 'valid.npy'):
        (bad / name).write_bytes((db_dir / name).read_bytes())
    np.save(bad / 'embeddings.npy', np.zeros((3, 4), np.float16))
    with pytest.raises(DatabaseError, match='corrupt or partial'):
        TileDatabase.open(bad)


def test_build_from_real_geotiff(tmp_path, model):
    with GeoRaster(SPACENET) as src:
        db = build_db(src, model, tmp_path / 'atl', QUIET)
    assert (db.grid.nx, db.grid.ny) == (8, 8)  # 438.8 m covered by 8 centred 60 m tiles
    assert db.meta['frame']['kind'] == 'enu_ortho'
    assert db.meta['source']['src_crs'] == 'EPSG:32616'
    lat0, lon0 = db.geo_origin
    assert lat0 == pytest.approx(33.638, abs=0.01) and lon0 == pytest.approx(-84.479, abs=0.01)
    # Edge tiles overhang the imagery by ~20 m: still >= 50 % imagery, so valid.
    assert db.valid.all()
    inside = build_db(GeoRaster(SPACENET), model, tmp_path / 'in',
                      DbBuildConfig(show_progress=False, cover='inside'))
    assert (inside.grid.nx, inside.grid.ny) == (7, 7)
    e = db.embeddings.astype(np.float32)
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), 1.0, atol=5e-3)
    assert np.std(e, axis=0).mean() > 0  # different places embed differently
    assert db.meta['build']['tiles_per_second'] > 0


def test_nodata_tiles_are_invalid_and_unlocatable(tmp_path, model):
    import rasterio
    from rasterio.transform import from_origin
    data = np.random.default_rng(0).integers(1, 255, (1, 240, 240), dtype=np.uint8)
    data[:, :, :120] = 0  # west half has no imagery
    path = tmp_path / 'half.tif'
    with rasterio.open(path, 'w', driver='GTiff', width=240, height=240, count=1,
                       dtype='uint8', nodata=0, crs='EPSG:32632',
                       transform=from_origin(500000.0, 5200000.0, 1.0, 1.0)) as ds:
        ds.write(data)
    with GeoRaster(path) as src:
        db = build_db(src, model, tmp_path / 'half_db', QUIET)
    assert (db.grid.nx, db.grid.ny) == (4, 4)
    cols = db.valid.reshape(4, 4)
    assert not cols[:, :2].any() and cols[:, 2:].all()
    ids, _ = db.locate(np.array([[-90.0, 0.0], [90.0, 0.0]]))
    assert ids[0] == -1 and ids[1] >= 0


def test_build_many_renders_once_for_several_models(tmp_path, db_dir, model):
    from rewag_ros.maps.tile_db_builder import build_many
    other = build_model(ModelConfig(backbone='tiny'), seed=1)
    targets = [(model, tmp_path / 'a', None), (other, tmp_path / 'b', None)]
    a, b = build_many(PatternSource(), targets, QUIET)
    single = TileDatabase.open(db_dir, model=model)
    np.testing.assert_array_equal(a.embeddings, single.embeddings)
    assert b.model_identity == other.identity and a.meta['build']['models_in_build'] == 2
    assert not np.allclose(a.embeddings.astype(np.float32), b.embeddings.astype(np.float32))
    TileDatabase.open(tmp_path / 'b', model=other)  # each DB belongs to its own model


@pytest.mark.parametrize('block', [3, 1])
def test_parallel_rendering_is_byte_identical(tmp_path, db_dir, model, block):
    """Two worker processes render the blocks; the database equals a one-process build."""
    one = build_db(PatternSource(), model, tmp_path / 'one',
                   DbBuildConfig(show_progress=False, block_tiles=block))
    two = build_db(PatternSource(), model, tmp_path / 'two',
                   DbBuildConfig(show_progress=False, block_tiles=block, workers=2))
    np.testing.assert_array_equal(one.embeddings, two.embeddings)
    np.testing.assert_array_equal(one.valid, two.valid)
    np.testing.assert_array_equal(one.overview()[0], two.overview()[0])


def test_parallel_rendering_of_a_geotiff(tmp_path, model):
    cfg = DbBuildConfig(show_progress=False, bounds=(-100.0, -100.0, 100.0, 100.0))
    with GeoRaster(SPACENET) as src:
        one = build_db(src, model, tmp_path / 'one', cfg)
    with GeoRaster(SPACENET) as src:
        two = build_db(src, model, tmp_path / 'two',
                       DbBuildConfig(**{**cfg.__dict__, 'workers': 2}))
    np.testing.assert_array_equal(one.embeddings, two.embeddings)
    np.testing.assert_array_equal(one.valid, two.valid)
