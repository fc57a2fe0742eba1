"""Frozen-backbone training: cached features, heads only, resume, randomization seeded."""

import numpy as np
import pytest
import torch
from model_fixtures import make_vigor_fixture

from rewag_ros.base.errors import ConfigError
from rewag_ros.model import build_model, load_model
from rewag_ros.train.augment import RandomizationConfig, photometric, tilt
from rewag_ros.train.trainer import load_train_config
from rewag_ros.train.trainer import main as train_main

YAML = """\
model:
  backbone: efficientnet_lite0
  pretrained: true
  head: linear
  sat_footprint_m: 120.0
batch_size: 6
epochs_triplet: 1
epochs_trinomial: 1
pano_width: 128
max_val_pairs: 6
threads: 1
freeze_backbone: true
feature_headings: 2
"""


def test_frozen_backbone_training_resume_and_cache(tmp_path):
    """Heads train, backbones stay pretrained; interrupted + --resume == uninterrupted."""
    make_vigor_fixture(tmp_path / 'data')
    (tmp_path / 'cfg.yaml').write_text(YAML)
    cfg = load_train_config(tmp_path / 'cfg.yaml')
    cache = tmp_path / 'cache'
    w = train_main(cfg, tmp_path / 'data', tmp_path / 'full', progress=False, cache_dir=cache)
    for name in ('metrics.json', 'training_curve.png', 'model.yaml', 'config.yaml'):
        assert (tmp_path / 'full' / name).is_file(), name
    assert len(list(cache.glob('feat_ground_*.npy'))) == 1
    full = load_model(w)
    ref = build_model(cfg.model)
    for k, v in ref.ground_backbone.state_dict().items():
        assert torch.equal(v, full.ground_backbone.state_dict()[k]), k
    assert not torch.equal(ref.ground_reduce.weight, full.ground_reduce.weight)
    train_main(cfg, tmp_path / 'data', tmp_path / 'part', progress=False, cache_dir=cache,
               stop_after_epochs=1)
    part = train_main(cfg, tmp_path / 'data', tmp_path / 'part', progress=False,
                      cache_dir=cache, resume=True)
    assert load_model(part).identity == full.identity
    bad = load_train_config(tmp_path / 'cfg.yaml', {'model': {'pretrained': False}})
    with pytest.raises(ConfigError, match='needs model.pretrained: true'):
        train_main(bad, tmp_path / 'data', tmp_path / 'x', progress=False)


def test_randomization_is_seeded_and_bounded():
    """Same seed -> same image; the draws change the image; disabled = identity."""
    img = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    cfg = RandomizationConfig()
    a = photometric(tilt(img, 90.0, np.random.default_rng(5), cfg), np.random.default_rng(5),
                    cfg)
    b = photometric(tilt(img, 90.0, np.random.default_rng(5), cfg), np.random.default_rng(5),
                    cfg)
    assert a.shape == img.shape and a.dtype == np.uint8 and np.array_equal(a, b)
    assert not np.array_equal(a, img)
    off = RandomizationConfig(enabled=False)
    assert np.array_equal(photometric(img, np.random.default_rng(1), off), img)


def test_trainable_last_blocks(tmp_path):
    """trainable_blocks: 3 trains stage 5 on cached stage-4 features; earlier blocks stay."""
    make_vigor_fixture(tmp_path / 'data')
    (tmp_path / 'cfg.yaml').write_text(YAML.replace('epochs_trinomial: 1', 'epochs_trinomial: 0')
                                       + 'trainable_blocks: 3\n')
    cfg = load_train_config(tmp_path / 'cfg.yaml')
    model = load_model(train_main(cfg, tmp_path / 'data', tmp_path / 'run', progress=False))
    ref = build_model(cfg.model)
    blocks = len(ref.ground_backbone._blocks)
    for i in range(blocks):
        same = all(torch.equal(v, model.ground_backbone._blocks[i].state_dict()[k])
                   for k, v in ref.ground_backbone._blocks[i].state_dict().items())
        assert same == (i < blocks - 3), i
    bad = load_train_config(tmp_path / 'cfg.yaml', {'model': {'backbone': 'vgg16'}})
    with pytest.raises(ConfigError, match='trainable_blocks: 3 needs backbone efficientnet_lite0'):
        train_main(bad, tmp_path / 'data', tmp_path / 'x', progress=False)
