"""Field maps: a warp field tabulated over a tile DB, stored with it, scored by the Localizer."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from test_filter_localizer import StripeSource, stripe_model_and_db

from rewag_ros.base.errors import ConfigError, DatabaseError
from rewag_ros.localization.localizer import Localizer, LocalizerConfig
from rewag_ros.maps.field_map import (
    FILE_NAME,
    FieldMap,
    FieldMapConfig,
    _mb_per_km2,
    _render,
    open_field,
)
from rewag_ros.model.backbone import build_backbone
from rewag_ros.model.field_ground import FieldGround, field_identity, is_field_file
from rewag_ros.model.field_table import FieldTable, FieldTableConfig
from rewag_ros.model.warp_field import (
    WarpField,
    WarpFieldConfig,
    field_image,
    save_field,
)

TABLE = FieldTableConfig(rows=3, norm_headings=8)


class PixelStripes(StripeSource):
    """`StripeSource` sampled at pixel centres, so a window renders the same in any blocks."""

    def render_satellite(self, xmin, ymin, xmax, ymax, px):
        """Render a north-up window."""
        step = (xmax - xmin) / px
        x, y = np.meshgrid(xmin + (np.arange(px) + 0.5) * step,
                           ymax - (np.arange(px) + 0.5) * step)
        v = 127 + 100 * np.sin(x / 13.0) + 20 * np.cos(y / 7.0)
        return np.stack([v, 255 - v, (x + y) % 255], -1).clip(0, 255).astype(np.uint8)


@pytest.fixture(scope='module')
def setup(tmp_path_factory):
    """Build a stripe DB, a small random colour field (saved) and its field map."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp('fieldmap')
    model, db = stripe_model_and_db(root / 'db')
    torch.manual_seed(0)
    field = WarpField(WarpFieldConfig(hidden=16, dims=8), build_backbone('efficientnet_lite0',
                                                                         pretrained=True)).eval()
    weights = save_field(field, root / 'field.safetensors')
    fmap = FieldMap.build(field, PixelStripes(), db.bounds, FieldMapConfig(table=TABLE))
    fmap.save(db.path, FieldMapConfig(table=TABLE))
    return field, weights, db, fmap, model


def _cloud(n=400, seed=0):
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(0, 240, n), rng.uniform(0, 180, n)], rng.uniform(-np.pi, np.pi, n)


def test_map_frame_poses_are_the_fields_poses_of_the_covering_square(setup):
    field, _, _, fmap, _ = setup
    # the DB is 240 x 180 m: the map is the 240 m square around its centre (120, 90)
    assert fmap.table.side == 480 and np.allclose(fmap.centre, (120.0, 90.0))
    poses = fmap.field_poses(np.array([[120.0, 90.0], [130.0, 80.0]]), np.array([np.pi / 2, 0]))
    # ENU yaw pi/2 (facing north) is compass heading 0; yaw 0 (east) is heading pi/2
    assert np.allclose(poses, [[0.0, 0.0, 0.0], [10.0, -10.0, np.pi / 2]], atol=1e-6)
    # the same table built directly on the square's image scores the same
    square = PixelStripes().render_satellite(0.0, -30.0, 240.0, 210.0, 480)
    # rendered in blocks (a simulator world renders a bounded window), seamlessly
    assert np.array_equal(_render(PixelStripes(), 0.0, 210.0, 0.5, 480, block=128), square)
    direct = FieldTable(field, field_image(square, 0.5, 0.5, True), TABLE)
    xy, yaw = _cloud()
    g = torch.from_numpy(np.random.default_rng(1).normal(size=(16, 8)).astype(np.float32))
    want = direct.scores(g, fmap.field_poses(xy, yaw)).numpy()
    assert np.allclose(fmap.similarity(g, xy, yaw), want, atol=1e-5)
    # headings count modulo a turn: ENU yaw -pi/2 (south) is compass heading pi
    south = np.c_[xy - fmap.centre, np.full(len(xy), np.pi)]
    assert np.allclose(fmap.similarity(g, xy, -np.pi / 2), direct.scores(g, south).numpy(),
                       atol=1e-5)
    out = fmap.similarity(g, np.array([[-1.0, 5.0], [5.0, 181.0], [5.0, 5.0]]), 0.0)
    assert np.isnan(out[:2]).all() and np.isfinite(out[2])     # outside the DB's bounds: NaN


def test_a_stored_map_loads_with_the_same_scores_and_refuses_what_does_not_fit(setup, tmp_path):
    field, _, db, fmap, _ = setup
    assert not list(db.path.glob('*.partial'))
    loaded = FieldMap.load(db.path, db.bounds, field_identity(field))
    xy, yaw = _cloud(seed=2)
    g = torch.randn(16, 8, generator=torch.Generator().manual_seed(3))
    assert np.array_equal(loaded.similarity(g, xy, yaw), fmap.similarity(g, xy, yaw))
    assert (db.path / 'field_map.yaml').is_file()
    with pytest.raises(DatabaseError, match='rebuilt since.*rewag db field'):
        FieldMap.load(db.path, (0.0, 0.0, 300.0, 180.0))
    with pytest.raises(DatabaseError, match='not with the weights in use'):
        FieldMap.load(db.path, db.bounds, 'warp-field-0000')
    with pytest.raises(DatabaseError, match='has no field map.*rewag db field'):
        FieldMap.load(tmp_path)
    (tmp_path / FILE_NAME).write_bytes(b'\x00' * 64)
    with pytest.raises(DatabaseError, match='not a readable safetensors'):
        FieldMap.load(tmp_path)
    with pytest.raises(ConfigError, match='max_side_m'):
        FieldMap.build(field, StripeSource(), db.bounds, FieldMapConfig(max_side_m=100.0))


def test_the_localizer_scores_each_particle_at_its_own_pose_through_the_map(setup):
    field, weights, db, fmap, _ = setup
    assert is_field_file(weights) and not is_field_file(db.path / 'db.yaml')
    ground, db2, fmap2 = open_field(weights, db.path)
    loc = Localizer(LocalizerConfig(particles=300, measurement_sigma=0.2), ground, db2,
                    field_map=fmap2)
    loc.set_heading(0.0, 0.3)
    frame = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    base = loc.ground_base(frame, None)
    assert tuple(base.shape) == (1, 16, 8)
    xy, yaw = loc.particles.copy(), loc.headings.copy()
    ll = loc.log_likelihood(base)
    s = fmap.similarity(base[0], xy, yaw)
    assert np.allclose(ll, -(1 - s) ** 2 / (2 * 0.2 ** 2))
    at = loc.similarity_at(base, xy[:5], 0.3)
    assert np.allclose(at, fmap.similarity(base[0], xy[:5], 0.3))
    est = loc.update(frame, None, 1.0)
    assert np.isfinite(est.mean).all() and loc.last_timing['similarity_s'] > 0
    # the same frame through the field's own ground side
    crop = ground.prepare_ground(frame, None)
    assert crop.shape == (192, 256, 3)
    assert torch.allclose(base, field.project(field.teacher_columns(crop[None])))
    with pytest.raises(ConfigError, match='field map was built with'):
        bad = FieldGround(field)
        bad.identity = 'warp-field-other'
        Localizer(LocalizerConfig(particles=10), bad, db2, field_map=fmap2)
    with pytest.raises(ConfigError, match='measurement_tiles: 1'):
        Localizer(LocalizerConfig(particles=10, measurement_tiles=4), ground, db2,
                  field_map=fmap2)
    with pytest.raises(ConfigError, match="variant 'rewag' requested"):
        Localizer(LocalizerConfig(particles=10, variant='rewag'), ground, db2, field_map=fmap2)


def test_node_factory_builds_a_field_localizer_from_field_weights(setup):
    from rewag_ros.nodes.localizer_factory import build_localizer
    from rewag_ros.nodes.parameters import GeolocalizerConfig
    _, weights, db, _, _ = setup
    loc, geo = build_localizer(GeolocalizerConfig(weights_path=str(weights),
                                                  db_path=str(db.path)),
                               LocalizerConfig(particles=50))
    assert loc.field_map is not None and loc.model.variant == 'field'
    assert geo is not None and math.isclose(loc.model.cfg.ground_hfov_deg, 90.0)


MODELS = Path(__file__).resolve().parents[1] / 'models'
FIELD = MODELS / 'warp_field_default.safetensors'


@pytest.fixture(scope='module')
def sim_scene(tmp_path_factory):
    """Build an unseen 500 m world, its DB (+ road map, + field map) and a 600 m drive."""
    from rewag_ros.cli.main import main as rewag
    from rewag_ros.sim.drive import DriveConfig
    from rewag_ros.sim.drive import main as drive_main
    from rewag_ros.sim.world import World

    root = tmp_path_factory.mktemp('fieldsim')
    World.procedural(seed=7321, size_km=0.5).save(root / 'world')
    drive_main(DriveConfig(seed=2, length_m=600.0, contact_sheet=False), root / 'world',
               root / 'bag')
    world, db = str(root / 'world'), str(root / 'db')
    assert rewag(['db', 'build', '--weights', str(MODELS / 'rewag_default.safetensors'),
                  '--world', world, '--out', db]) == 0
    assert rewag(['db', 'drivable', '--world', world, '--db', db]) == 0
    assert rewag(['db', 'field', '--weights', str(FIELD), '--db', db, '--world', world]) == 0
    return root


def test_unset_weights_take_the_shipped_field_where_the_db_holds_a_field_map(sim_scene, setup):
    from rewag_ros.model.warp_field import load_field
    from rewag_ros.nodes.localizer_factory import build_localizer, resolve_paths
    from rewag_ros.nodes.parameters import GeolocalizerConfig
    db = sim_scene / 'db'
    assert resolve_paths('', str(db))[0].name == 'warp_field_default.safetensors'
    loc, _ = build_localizer(GeolocalizerConfig(db_path=str(db)), LocalizerConfig(particles=50))
    assert loc.field_map is not None and loc.model.identity == field_identity(load_field(FIELD))
    # a database without a field map (the bundled demo one): the shipped network
    weights, demo = resolve_paths('', '')
    assert weights.name == 'rewag_default.safetensors' and not (demo / FILE_NAME).exists()
    # a map built with another field: refused, saying which weights to set
    _, _, other, _, _ = setup
    with pytest.raises(DatabaseError, match='weights_path is unset .* Set weights_path to the '
                                            'field that built the map'):
        build_localizer(GeolocalizerConfig(db_path=str(other.path)),
                        LocalizerConfig(particles=50))


def test_the_shipped_field_localizes_a_drive_on_an_unseen_world_from_a_uniform_start(sim_scene):
    """End to end through the CLI: db build, db drivable, db field, sim drive, eval."""
    import json

    from rewag_ros.cli.main import main as rewag
    root = sim_scene
    # no --weights: as the node, the shipped field, since the database holds its map
    assert rewag(['eval', '--db', str(root / 'db'), '--bag', str(root / 'bag'), '--init',
                  'uniform', '--out', str(root / 'ev')]) == 0
    m = json.loads((root / 'ev' / 'metrics.json').read_text())
    assert m['variant'] == 'field' and m['road_prior'] and m['steps'] == 61
    assert Path(m['weights']).resolve() == FIELD.resolve()
    # the default mode check ran while the cloud had several places, and only then
    places = m['mode_check_places']
    assert len(places) == 61 and 0 < sum(p > 0 for p in places) < 61
    assert all(p in (0, 2, 3, 4) for p in places) and places[-1] == 0, places
    assert m['timings']['mode_check']['median_ms'] > 0
    assert (m['sigma'], m['sigma_source']) == (0.4, 'uncalibrated')   # the field's own default
    # measured: localized after 19 updates over the whole 540 m square, final error 6.7 m, a
    # mode check in 47 of the 61 updates (without the check: after 14, 6.9 m)
    assert m['localized'] and m['localized_step'] <= 40 and m['final_error_m'] < 15.0, m


def test_calibrate_fits_a_warp_field_on_drives_and_eval_uses_it(sim_scene, tmp_path, capsys):
    import json
    import shutil

    from rewag_ros.cli.main import main as rewag
    from rewag_ros.localization.calibration import Calibration, calibration_path
    from rewag_ros.model.warp_field import load_field
    root = sim_scene
    weights = Path(shutil.copy(FIELD, tmp_path / 'field.safetensors'))
    db, bag = str(root / 'db'), str(root / 'bag')
    assert rewag(['calibrate', '--weights', str(weights), '--data', str(root),
                  '--bag', bag, '--db', db]) != 0
    assert 'calibrated on --bag drives alone' in capsys.readouterr().err
    assert rewag(['calibrate', '--weights', str(weights)]) != 0
    assert 'give --bag' in capsys.readouterr().err
    assert rewag(['calibrate', '--weights', str(weights), '--bag', bag, '--db', db]) == 0
    cal = Calibration.load(calibration_path(weights))
    assert cal.model_identity == field_identity(load_field(weights))
    # the field scores its true pose above near (15-45 m) and far (150-900 m) wrong poses
    assert 0 < cal.sigma < 1 and cal.true_mean > cal.near_mean > cal.far_mean
    assert 0 < cal.looks_per_update <= 1 and '--near-offset-m' in cal.command
    assert calibration_path(weights).with_suffix('.png').is_file()
    assert rewag(['eval', '--weights', str(weights), '--db', db, '--bag', bag,
                  '--init', 'pose', '--out', str(tmp_path / 'ev')]) == 0
    m = json.loads((tmp_path / 'ev' / 'metrics.json').read_text())
    assert m['sigma_source'].startswith('calibration') and m['calibration'] is not None


def test_db_field_from_a_real_geotiff_lines_up_with_the_imagery(tmp_path, capsys):
    """`rewag db field --imagery`: the map is the GeoTIFF's square in the DB's own frame."""
    from test_tile_db import SPACENET

    from rewag_ros.cli.main import main as rewag
    from rewag_ros.io.imagery import GeoRaster
    from rewag_ros.maps.tile_db import TileDatabase
    from rewag_ros.model import ModelConfig, build_model, save_model
    from rewag_ros.model.warp_field import load_field
    tiny = save_model(build_model(ModelConfig(backbone='tiny'), seed=0),
                      tmp_path / 't.safetensors')
    db = tmp_path / 'atl'
    assert rewag(['db', 'build', '--weights', str(tiny), '--imagery', str(SPACENET),
                  '--out', str(db)]) == 0
    assert rewag(['db', 'info', str(db)]) == 0
    assert 'field map: none (add one' in capsys.readouterr().out
    assert rewag(['db', 'field', '--weights', str(FIELD), '--db', str(db), '--imagery',
                  str(SPACENET)]) == 0
    assert rewag(['db', 'info', str(db)]) == 0
    info = capsys.readouterr().out
    assert f'field map: {field_identity(load_field(FIELD))}, 960 px square' in info
    assert 'with imagery (mode check)' in info
    field = load_field(FIELD)
    fmap = FieldMap.load(db, TileDatabase.open(db).bounds, field_identity(field))
    xmin, ymin, xmax, ymax = fmap.bounds
    half = fmap.table.side * 0.5 / 2
    cx, cy = fmap.centre
    with GeoRaster(SPACENET, origin=TileDatabase.open(db).geo_origin) as src:
        square = src.render_satellite(cx - half, cy - half, cx + half, cy + half,
                                      fmap.table.side)
    direct = FieldTable(field, field_image(square, 0.5, 0.5, True))
    rng = np.random.default_rng(0)
    xy = np.c_[rng.uniform(xmin, xmax, 300), rng.uniform(ymin, ymax, 300)]
    yaw = rng.uniform(-np.pi, np.pi, 300)
    g = torch.randn(16, 112, generator=torch.Generator().manual_seed(0))
    want = direct.scores(g, fmap.field_poses(xy, yaw)).numpy()
    # the map renders in 512 px blocks: the GeoTIFF's resampling differs from one window's by
    # one grey level on 0.2 % of the pixels
    assert np.allclose(fmap.similarity(g, xy, yaw), want, atol=1e-3)
    assert np.corrcoef(fmap.similarity(g, xy, yaw), want)[0, 1] > 0.999
    # --aerial-precision: the map is tabulated, and says it is, in that arithmetic
    assert rewag(['db', 'field', '--weights', str(FIELD), '--db', str(db), '--imagery',
                  str(SPACENET), '--aerial-precision', 'float32']) == 0
    assert yaml.safe_load((db / 'field_map.yaml').read_text())['table']['aerial_precision'] \
        == 'float32'
    fmap = FieldMap.load(db, TileDatabase.open(db).bounds, field_identity(field))
    exact = FieldTable(field, field_image(square, 0.5, 0.5, True),
                       FieldTableConfig(aerial_precision='float32'))
    assert np.allclose(fmap.similarity(g, xy, yaw),
                       exact.scores(g, fmap.field_poses(xy, yaw)).numpy(), atol=1e-3)


def test_a_field_map_on_a_basis_is_stored_and_loaded_with_it(setup, tmp_path, capsys):
    import shutil

    from rewag_ros.cli.main import main as rewag
    field, _, db, _, _ = setup
    small = tmp_path / 'db'
    shutil.copytree(db.path, small)
    cfg = FieldMapConfig(table=FieldTableConfig(rows=3, norm_headings=8, basis_dims=3))
    fmap = FieldMap.build(field, PixelStripes(), db.bounds, cfg)
    fmap.save(small, cfg)
    loaded = FieldMap.load(small, db.bounds, field_identity(field))
    assert loaded.table.z.shape[-1] == 3 and torch.equal(loaded.table.basis, fmap.table.basis)
    xy, yaw = _cloud(seed=4)
    g = torch.randn(16, 8, generator=torch.Generator().manual_seed(5))
    assert np.array_equal(loaded.similarity(g, xy, yaw), fmap.similarity(g, xy, yaw))
    assert rewag(['db', 'info', str(small)]) == 0
    assert 'on a 3-dim basis, with imagery' in capsys.readouterr().out
    # the size a refusal names follows the basis: 145 MB per km² at 112 dims, 8 directions
    assert _mb_per_km2(field, cfg) == pytest.approx(145 * 3 / 112)
    assert _mb_per_km2(field, FieldMapConfig()) == pytest.approx(145 * 8 / 112)
