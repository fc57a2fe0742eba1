"""``db build`` on bad or unusual imagery: atomic writes, upsampling, bands, origins, mosaics."""

import multiprocessing
from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.enums import Resampling
from test_imagery_refusals import (
    SPACENET,
    corrupt_block_tiff,
    spacenet_halves,
    truncated_copy,
)

from rewag_ros.base.errors import ConfigError, DatabaseError, ImageryError
from rewag_ros.cli.main import main as rewag
from rewag_ros.maps.tile_db import TileDatabase
from rewag_ros.maps.tile_db_builder import (
    DbBuildConfig,
    build,
    open_imagery,
    rendered_blocks,
)
from rewag_ros.model import ModelConfig, build_model, save_model

QUIET = DbBuildConfig(show_progress=False, bounds=(-90.0, -90.0, 90.0, 90.0))


@pytest.fixture(scope='module')
def model():
    return build_model(ModelConfig(backbone='tiny'), seed=0)


@pytest.fixture(scope='module')
def weights(tmp_path_factory, model):
    return save_model(model, tmp_path_factory.mktemp('w') / 'tiny.safetensors')


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith('.'))


@pytest.mark.parametrize('workers', [1, 2])
def test_read_error_mid_build_leaves_nothing(tmp_path, model, workers):
    bad = corrupt_block_tiff(tmp_path / 'bad.tif')
    cfg = DbBuildConfig(show_progress=False, workers=workers, block_tiles=1)
    with open_imagery([bad], cfg) as src, \
            pytest.raises(ImageryError, match=r'bad\.tif.*truncated or corrupt'):
        build(src, model, tmp_path / 'db', cfg)
    assert not (tmp_path / 'db').exists() and _leftovers(tmp_path) == []


def test_failed_rebuild_keeps_the_good_database(tmp_path, model, monkeypatch):
    out = tmp_path / 'db'
    with open_imagery([SPACENET], QUIET) as src:
        good = build(src, model, out, QUIET)
    before = np.array(good.embeddings)
    (out / 'drivable.npz').write_bytes(b'road prior')    # kept by a rebuild of the same area
    bad = corrupt_block_tiff(tmp_path / 'bad.tif')
    with open_imagery([bad], QUIET) as src, pytest.raises(ImageryError):
        build(src, model, out, DbBuildConfig(show_progress=False))
    again = TileDatabase.open(out, model=model)
    np.testing.assert_array_equal(again.embeddings, before)
    assert _leftovers(tmp_path) == []
    with open_imagery([SPACENET], QUIET) as src:           # a successful rebuild replaces it
        build(src, model, out, QUIET)
    assert (out / 'drivable.npz').read_bytes() == b'road prior' and _leftovers(tmp_path) == []
    # A folder holding anything else is never replaced.
    (tmp_path / 'notes').mkdir()
    (tmp_path / 'notes' / 'todo.txt').write_text('mine')
    with open_imagery([SPACENET], QUIET) as src, pytest.raises(DatabaseError, match='todo.txt'):
        build(src, model, tmp_path / 'notes', QUIET)
    assert (tmp_path / 'notes' / 'todo.txt').read_text() == 'mine'
    monkeypatch.chdir(out)                 # nor the folder the process runs in
    with open_imagery([SPACENET], QUIET) as src, pytest.raises(DatabaseError, match='current'):
        build(src, model, Path('.'), QUIET)
    TileDatabase.open(out, model=model)


def test_cli_truncated_geotiff_is_one_line(tmp_path, weights, capsys):
    cut = truncated_copy(SPACENET, tmp_path / 'cut.tif')
    out = tmp_path / 'db'
    rc = rewag(['db', 'build', '--weights', str(weights), '--imagery', str(cut),
                '--out', str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and err[-1].startswith('rewag db: error: ')
    assert 'cut.tif is truncated' in err[-1]
    assert not any('Traceback' in line for line in err)
    assert not out.exists() and _leftovers(tmp_path) == []


def _coarse(tmp_path: Path, factor: int) -> Path:
    """Write SpaceNet averaged down ``factor`` times (0.5 m/px -> 0.5 * factor m/px)."""
    out = tmp_path / f'coarse{factor}.tif'
    with rasterio.open(SPACENET) as ds:
        h, w = ds.height // factor, ds.width // factor
        data = ds.read(out_shape=(1, h, w), resampling=Resampling.average)
        prof = ds.profile | {'width': w, 'height': h,
                             'transform': ds.transform * ds.transform.scale(factor)}
        with rasterio.open(out, 'w', **prof) as o:
            o.write(data)
    return out


def test_upsampling_past_2x_is_refused_unless_allowed(tmp_path, model, capsys):
    cfg = DbBuildConfig(show_progress=False, bounds=(-60.0, -60.0, 60.0, 60.0))
    with open_imagery([_coarse(tmp_path, 3)], cfg) as src:     # 1.5 m/px: 1.6x, accepted
        build(src, model, tmp_path / 'ok', cfg)
    assert 'warning' not in capsys.readouterr().err
    with open_imagery([_coarse(tmp_path, 5)], cfg) as src:     # 2.5 m/px: 2.7x
        with pytest.raises(DatabaseError, match=r'coarse5\.tif has 2\.50 m/px but the model '
                                                r'sees 0\.938 m/px.*2\.7x.*--allow-upsample'):
            build(src, model, tmp_path / 'up', cfg)
        assert not (tmp_path / 'up').exists()
        allowed = DbBuildConfig(**{**cfg.__dict__, 'allow_upsample': True})
        db = build(src, model, tmp_path / 'up', allowed)
    assert db.num_tiles == 4
    assert 'warning: ' in capsys.readouterr().err


def test_cli_bands_and_info(tmp_path, weights, capsys):
    path = tmp_path / 'bgrn.tif'
    rng = np.random.default_rng(1)
    with rasterio.open(SPACENET) as ds:
        pan = ds.read(1).astype(np.float64)
        prof = ds.profile | {'count': 4}
    bands = np.stack([pan * s for s in (0.8, 1.0, 1.2, 0.5)]) + rng.normal(0, 5, (4, 900, 900))
    with rasterio.open(path, 'w', **prof) as o:
        o.write(np.clip(bands, 1, 65535).astype(np.uint16))
    args = ['db', 'build', '--weights', str(weights), '--imagery', str(path),
            '--bounds', '-60', '-60', '60', '60']
    assert rewag(args + ['--out', str(tmp_path / 'default')]) == 0
    assert 'bands 1, 2, 3 (gray, undefined, undefined) of 4' in capsys.readouterr().err
    assert rewag(args + ['--bands', '3,2,1', '--out', str(tmp_path / 'bgr')]) == 0
    assert rewag(['db', 'info', str(tmp_path / 'bgr')]) == 0
    out = capsys.readouterr().out
    assert 'bands: 3, 2, 1 (undefined, undefined, gray) of 4 (gray, undefined, undefined, ' \
           'undefined)' in out
    a = TileDatabase.open(tmp_path / 'default').embeddings
    b = TileDatabase.open(tmp_path / 'bgr').embeddings
    assert not np.array_equal(a, b)
    assert rewag(args + ['--bands', '5,1,1', '--out', str(tmp_path / 'x')]) == 1
    assert 'bgrn.tif has 4 band(s)' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        rewag(args + ['--bands', 'red', '--out', str(tmp_path / 'x')])
    with pytest.raises(ConfigError):
        DbBuildConfig(bands=(1, 2))


def test_cli_far_origin_is_refused(tmp_path, weights, capsys):
    rc = rewag(['db', 'build', '--weights', str(weights), '--imagery', str(SPACENET),
                '--origin', '0', '0', '--out', str(tmp_path / 'db')])
    assert rc == 1 and 'out of scale (limit 0.1 %)' in capsys.readouterr().err
    assert not (tmp_path / 'db').exists()


def test_mosaic_of_halves_builds_the_same_tiles(tmp_path, model, weights, capsys):
    with open_imagery([SPACENET], QUIET) as src:
        whole = build(src, model, tmp_path / 'whole', QUIET)
    halves = spacenet_halves(tmp_path)
    rc = rewag(['db', 'build', '--weights', str(weights), '--imagery', *map(str, halves),
                '--bounds', '-90', '-90', '90', '90', '--out', str(tmp_path / 'halves')])
    assert rc == 0
    # a GeoTIFF database: the command that adds the real-imagery field map is printed
    from rewag_ros.base.paths import default_paths
    assert (f"rewag db field --weights {default_paths()['field']} --db {tmp_path / 'halves'} "
            f'--imagery {" ".join(map(str, halves))}') in capsys.readouterr().out
    mosaic = TileDatabase.open(tmp_path / 'halves')
    assert mosaic.grid == whole.grid and mosaic.geo_origin == whole.geo_origin
    np.testing.assert_array_equal(mosaic.embeddings, whole.embeddings)
    np.testing.assert_array_equal(mosaic.valid, whole.valid)
    np.testing.assert_array_equal(mosaic.overview()[0], whole.overview()[0])
    assert mosaic.meta['source']['type'] == 'geotiff_mosaic'
    assert [Path(p).name for p in mosaic.meta['source']['paths']] == ['west.tif', 'east.tif']


def test_render_workers_keep_order_and_stop_cleanly():
    """Forked rendering yields the one-process blocks in order; an early stop reaps the workers."""
    jobs = [((x, -60.0, x + 30.0, -30.0), 32) for x in np.arange(-90.0, 60.0, 15.0)]   # 10 boxes
    with open_imagery([SPACENET], QUIET) as src:
        one = [img for img, _ in rendered_blocks(src, jobs, 1)]
        two = [img for img, _ in rendered_blocks(src, jobs, 2)]
        assert len(two) == len(jobs) and all(np.array_equal(a, b) for a, b in zip(one, two))
        assert len({a.tobytes() for a in one}) == len(jobs)      # the boxes differ: order checked
        it = rendered_blocks(src, jobs, 2)
        next(it)
        it.close()                        # the consumer stops: pending jobs cancelled, none killed
    assert multiprocessing.active_children() == []
