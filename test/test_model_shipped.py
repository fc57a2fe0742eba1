"""The shipped weights: files, geometry, and pose-awareness on freshly simulated camera frames."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from rewag_ros.base.frames import bearing_deg_to_yaw
from rewag_ros.base.paths import share_dir
from rewag_ros.model import load_model
from rewag_ros.sim.world import World

MODELS = share_dir() / 'models'


def test_shipped_files_and_config():
    """Default (rewag) + ablations exist, fit in 25 MB and differ only in the variant."""
    files = {v: MODELS / f'rewag_{v}.safetensors' for v in ('default', 'heading_only', 'wag')}
    assert sum(f.stat().st_size for f in files.values()) <= 25 * 2**20
    models = {v: load_model(f) for v, f in files.items()}
    cfg = models['default'].cfg
    assert cfg.variant == 'rewag' and cfg.tile_size_m == 60.0 and cfg.sat_footprint_m == 120.0
    assert models['heading_only'].cfg.variant == 'heading_only'
    assert models['wag'].cfg.variant == 'wag'
    for v in ('heading_only', 'wag'):
        other = models[v].cfg
        assert {k: getattr(other, k) for k in ('backbone', 'sat_px', 'ground_w', 'ground_h')} \
            == {k: getattr(cfg, k) for k in ('backbone', 'sat_px', 'ground_w', 'ground_h')}
    assert (MODELS / 'rewag_default.yaml').is_file()


def test_shipped_fast_model_is_the_linear_head_on_pose_products_with_its_calibration():
    """rewag_fast: the default's geometry, linear head on pose products, calibrated for itself."""
    from rewag_ros.localization.calibration import find_calibration
    from rewag_ros.train.trainer import load_train_config
    fast, default = (load_model(MODELS / f'rewag_{v}.safetensors') for v in ('fast', 'default'))
    assert (fast.cfg.head, fast.cfg.pose_features, fast.cfg.variant) == ('linear', 'products',
                                                                         'rewag')
    assert {k: getattr(fast.cfg, k) for k in ('backbone', 'tile_size_m', 'sat_px', 'ground_w')} \
        == {k: getattr(default.cfg, k) for k in ('backbone', 'tile_size_m', 'sat_px', 'ground_w')}
    assert (MODELS / 'rewag_fast.safetensors').stat().st_size <= 25 * 2**20
    assert find_calibration(MODELS / 'rewag_fast.safetensors', fast.identity) is not None
    # its ablations: trained the same way, only the variant differs, each calibrated
    for v in ('heading_only', 'wag'):
        f = MODELS / f'rewag_fast_{v}.safetensors'
        m = load_model(f)
        assert m.cfg == dataclasses.replace(fast.cfg, variant=v)
        assert f.stat().st_size <= 25 * 2**20
        assert find_calibration(f, m.identity) is not None
    for stage in ('train', 'finetune'):
        recipe = load_train_config(MODELS / f'rewag_fast_{stage}.yaml')
        assert recipe.model.head == 'linear' and recipe.model.pose_features == 'products'


def test_shipped_warp_fields_are_the_default_and_its_heading_only_ablation():
    """Same field config, each read as it was trained; each under 25 MB."""
    from rewag_ros.base.config import load_config
    from rewag_ros.model.warp_field import load_field
    from rewag_ros.train.warp_field_trainer import DistillConfig
    fields = {v: MODELS / f'warp_field_{v}.safetensors' for v in ('default', 'heading_only')}
    assert all(f.stat().st_size <= 25 * 2**20 for f in fields.values())
    loaded = {v: load_field(f) for v, f in fields.items()}
    assert (loaded['default'].variant, loaded['heading_only'].variant) == ('rewag',
                                                                           'heading_only')
    assert loaded['default'].cfg == loaded['heading_only'].cfg
    recipes = {v: load_config(DistillConfig, f.with_suffix('.yaml')) for v, f in fields.items()}
    assert recipes['heading_only'].variant == 'heading_only'
    import dataclasses
    assert dataclasses.replace(recipes['heading_only'], variant='rewag') == recipes['default']


@pytest.mark.parametrize('name', ['default', 'fast'])
def test_default_model_prefers_true_pose_on_unseen_world(name):
    """On a world never trained on, camera frames score higher with the true pose than shifted."""
    model = load_model(MODELS / f'rewag_{name}.safetensors')
    world = World.procedural(seed=77, size_km=0.5)
    a, b = world.road_network().segments()
    rng = np.random.default_rng(0)
    half, foot = model.cfg.tile_size_m / 2, model.cfg.sat_footprint_m / 2
    wins, n = 0, 16
    with torch.no_grad():
        for k, e in enumerate(rng.choice(len(a), n, replace=False)):
            x, y = a[e] + rng.uniform(0.2, 0.8) * (b[e] - a[e])
            off = rng.uniform(-0.8, 0.8, 2) * half               # camera offset in its tile
            cx, cy = x - off[0], y - off[1]
            cx = float(np.clip(cx, -250 + foot, 250 - foot))
            cy = float(np.clip(cy, -250 + foot, 250 - foot))
            off = np.array([x - cx, y - cy])
            yaw = float(bearing_deg_to_yaw(rng.uniform(0, 360)))
            img = world.render_ground(float(x), float(y), yaw, key=k)
            base = model.ground_base(model.prepare_ground(img, world.camera_matrix())[None])
            tile = world.render_satellite(cx - foot, cy - foot, cx + foot, cy + foot, 256)
            t = model.embed_satellite(model.prepare_satellite(tile)[None])
            ang = rng.uniform(0, 2 * math.pi)
            wrong = off + 30.0 * np.array([math.cos(ang), math.sin(ang)])
            poses = torch.tensor([[*(off / half), math.cos(yaw), math.sin(yaw)],
                                  [*(wrong / half), math.cos(yaw), math.sin(yaw)]],
                                 dtype=torch.float32)
            s = model.ground_similarity(base, poses, t, torch.zeros(2, dtype=torch.long))
            wins += int(s[0] > s[1])
    assert wins >= 11, f'true pose preferred in only {wins}/{n} frames'


def test_shipped_warp_field_finds_the_camera_among_shifted_poses_on_unseen_worlds():
    """Simulated camera frames: the tabulated field ranks the true pose first among 5."""
    from rewag_ros.model.field_table import FieldTable
    from rewag_ros.model.preprocess import ground_crop_uint8
    from rewag_ros.model.warp_field import field_image, load_field

    path = MODELS / 'warp_field_default.safetensors'
    assert path.stat().st_size <= 25 * 2**20 and (MODELS / 'warp_field_default.yaml').is_file()
    field = load_field(path)
    cfg = field.cfg
    assert cfg.color and cfg.dims == 112
    crop_cfg = cfg.view.crop_config()
    wins = n = 0
    with torch.no_grad():
        for seed in (77, 78):
            world = World.procedural(seed=seed, size_km=0.5)
            sat = world.render_satellite(-250, -250, 250, 250, round(500 / cfg.aerial_mpp))
            table = FieldTable(field, field_image(sat, cfg.aerial_mpp, cfg.aerial_mpp, True))
            a, b = world.road_network().segments()
            rng = np.random.default_rng(0)
            for k, e in enumerate(rng.choice(len(a), min(32, len(a)), replace=False)):
                x, y = np.clip(a[e] + rng.uniform(0.2, 0.8) * (b[e] - a[e]), -180, 180)
                bearing = rng.uniform(0, 360)
                img = world.render_ground(float(x), float(y),
                                          float(bearing_deg_to_yaw(bearing)), key=k)
                crop = ground_crop_uint8(img, world.camera_matrix(), crop_cfg)
                g = field.project(field.teacher_columns(crop[None]))[0]
                ang = rng.uniform(0, 2 * math.pi) + np.arange(4) * math.pi / 2
                h = math.radians(bearing)
                poses = np.array([[x, y, h]] + [[x + 30 * math.cos(t), y + 30 * math.sin(t), h]
                                                for t in ang], np.float32)
                s = table.scores(g, poses)
                wins += int(s[0] > s[1:].max())
                n += 1
    # chance is 1 in 5 (about 12 of 62): the field is measured at 27
    assert n == 62 and wins >= 21, f'true pose first in only {wins}/{n} frames'


def test_every_training_recipe_in_models_loads_and_the_vgg16_preset_builds_from_hed():
    """`rewag train --config models/*train*.yaml` resolves (unknown keys would be refused)."""
    from rewag_ros.cli.main import build_parser
    from rewag_ros.cli.train import resolve_config
    from rewag_ros.model.backbone import VGG16Backbone
    from rewag_ros.model.pretrained import read_hed_vgg16
    from rewag_ros.model.weights import build_model
    recipes = sorted((share_dir() / 'models').glob('rewag_*.yaml'))
    recipes = [p for p in recipes if 'train' in p.name or 'finetune' in p.name]
    assert {p.name for p in recipes} >= {'rewag_train.yaml', 'rewag_finetune.yaml',
                                         'rewag_lite0_train.yaml', 'rewag_vgg16_train.yaml'}
    parser = build_parser()
    cfgs = {p.name: resolve_config(parser.parse_args(['train', '--config', str(p), '--data',
                                                      'd', '--out', 'o'])) for p in recipes}
    vgg = cfgs['rewag_vgg16_train.yaml']
    assert vgg.model.backbone == 'vgg16' and vgg.model.pretrained and vgg.freeze_backbone
    assert vgg.model.heads == 8                                  # SAFA's 8 heads
    model = build_model(vgg.model)
    nets = [m for m in model.modules() if isinstance(m, VGG16Backbone)]
    hed = read_hed_vgg16(vgg.model.mean, vgg.model.std)
    conv = nets[0].state_dict()
    key = next(k for k in conv if k.endswith('weight'))          # conv1_1, from HED
    assert nets and torch.allclose(conv[key], hed[key].reshape(conv[key].shape).float())
