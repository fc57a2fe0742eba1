"""Pose-aware Siamese network: shapes, fast path == reference, variants, preprocessing."""

import math

import numpy as np
import pytest
import torch

from rewag_ros.base.errors import ConfigError, RegistryError, ShapeError
from rewag_ros.io.vigor import pano_column_of_bearing
from rewag_ros.model import (
    ModelConfig,
    build_model,
    canonical_intrinsics,
    panorama_crop,
)
from rewag_ros.model.backbone import build_backbone


@pytest.fixture(scope='module')
def model():
    """Build a random-init tiny network (eval mode)."""
    return build_model({'backbone': 'tiny', 'variant': 'rewag'}, seed=3)


def _poses(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    xy = torch.rand(n, 2, generator=g) * 2 - 1
    yaw = torch.rand(n, generator=g) * 2 * math.pi
    return torch.cat([xy, torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]], 1)


def _ground(model, b=1, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, 3, model.cfg.ground_h, model.cfg.ground_w, generator=g)


def test_shapes_and_dtypes(model):
    """Outputs have the documented shapes; wrong inputs raise ShapeError naming the problem."""
    cfg = model.cfg
    with torch.no_grad():
        base = model.ground_base(_ground(model, 2))
        assert base.shape == (2, cfg.channels, cfg.ground_h // 16, cfg.ground_w // 16)
        emb = model.ground_head(base[:1], _poses(7))
        assert emb.shape == (7, cfg.embedding_dim) and emb.dtype == torch.float32
        assert torch.allclose(emb.norm(dim=1), torch.ones(7), atol=1e-5)
        sat = model.embed_satellite(torch.randn(3, 3, cfg.sat_px, cfg.sat_px))
        assert sat.shape == (3, cfg.embedding_dim)
        with pytest.raises(ShapeError, match='ground_base'):
            model.ground_base(torch.randn(1, 3, 64, 64))
        with pytest.raises(ShapeError, match='float'):
            model.ground_base(torch.zeros(1, 3, cfg.ground_h, cfg.ground_w, dtype=torch.uint8))
        with pytest.raises(ShapeError, match=r'\(P, 4\)'):
            model.ground_head(base[:1], torch.zeros(5, 3))
        with pytest.raises(ShapeError, match='frames'):
            model.ground_head(base, _poses(5))
        with pytest.raises(ShapeError, match='embed_satellite'):
            model.embed_satellite(torch.randn(1, 3, 64, 64))
        with pytest.raises(ShapeError, match='tile_idx'):
            model.ground_similarity(base[:1], _poses(4), sat, torch.tensor([0, 1, 2, 3]))
        with pytest.raises(ShapeError, match='one frame'):
            model.ground_similarity(base, _poses(2), sat[:2])


def test_batched_equals_looped_equals_fast(model):
    """Head over P poses == P single calls == the fast exact path (1e-5)."""
    with torch.no_grad():
        base = model.ground_base(_ground(model))
        poses = _poses(300)
        ref = model.ground_head_reference(base, poses)
        looped = torch.cat([model.ground_head_reference(base, poses[i:i + 1])
                            for i in range(0, 300, 7)])
        fast = model.ground_head(base, poses)
        assert torch.allclose(looped, ref[::7], atol=1e-5)
        assert torch.allclose(fast, ref, atol=1e-5)
        # Paired frames: row i of a batch == that frame alone.
        imgs = _ground(model, 4, seed=1)
        paired = model.embed_ground(imgs, poses[:4])
        single = torch.cat([model.ground_head(model.ground_base(imgs[i:i + 1]), poses[i:i + 1])
                            for i in range(4)])
        assert torch.allclose(paired, single, atol=1e-5)


def test_ground_similarity_matches_cosine(model):
    """The filter's fast similarity equals the cosine of materialised embeddings (fp16 tiles)."""
    small = build_model({'head_chunk': 37}, seed=3)
    small.load_state_dict(model.state_dict())
    with torch.no_grad():
        base = model.ground_base(_ground(model))
        poses = _poses(500, seed=2)
        tiles = model.embed_satellite(torch.randn(9, 3, 128, 128)).half()
        idx = torch.randint(0, 9, (500,), generator=torch.Generator().manual_seed(0))
        emb = model.ground_head_reference(base, poses)
        t = tiles.float()[idx]
        expect = (emb * t).sum(1) / t.norm(dim=1)
        got = small.ground_similarity(base, poses, tiles, idx)
        got_np = small.ground_similarity(base, poses.numpy(), tiles.numpy(), idx.numpy())
        per_row = model.ground_similarity(base, poses, tiles[idx])
        assert got.shape == (500,)
        assert torch.allclose(got, expect, atol=1e-5)
        assert torch.allclose(got_np, expect, atol=1e-5)
        assert torch.allclose(per_row, expect, atol=1e-5)
        # a table with more rows than poses (a whole DB): only the rows in use are read
        db = torch.cat([tiles, torch.randn(600, tiles.shape[1]).half()])
        assert torch.allclose(small.ground_similarity(base, poses, db, idx), expect, atol=1e-5)


def test_variants_differ_only_in_pose_input(model):
    """heading_only / wag == rewag with the unused pose entries zeroed; same weights."""
    state = model.state_dict()
    ho = build_model({'variant': 'heading_only'})
    wag = build_model({'variant': 'wag'})
    ho.load_state_dict(state)
    wag.load_state_dict(state)
    poses = _poses(50, seed=4)
    with torch.no_grad():
        base = model.ground_base(_ground(model))
        r = model.ground_head(base, poses)
        h = ho.ground_head(base, poses)
        w = wag.ground_head(base, poses)
        zero_xy = poses.clone()
        zero_xy[:, :2] = 0
        assert torch.allclose(h, model.ground_head(base, zero_xy), atol=1e-6)
        assert torch.allclose(w, model.ground_head(base, torch.zeros_like(poses)), atol=1e-6)
        assert (r - h).abs().max() > 1e-3               # the offset matters for rewag
        assert torch.allclose(w, w[:1].expand_as(w), atol=1e-6)   # wag ignores the pose
        moved = poses.clone()
        moved[:, :2] += 0.5
        assert torch.allclose(ho.ground_head(base, moved), h, atol=1e-6)
        assert (model.ground_head(base, moved) - r).abs().max() > 1e-3


def test_gradient_reaches_both_branches(model):
    """A similarity loss back-propagates into both backbones and both SAFA heads."""
    m = build_model({}, seed=5).train()
    g = m.embed_ground(_ground(m, 2), _poses(2))
    s = m.embed_satellite(torch.randn(2, 3, 128, 128))
    (1 - (g * s).sum(1)).mean().backward()
    for name in ('ground_backbone', 'sat_backbone', 'ground_safa', 'sat_safa', 'ground_reduce',
                 'sat_reduce'):
        grads = [p.grad for p in getattr(m, name).parameters()]
        assert all(gr is not None for gr in grads), name
        assert sum(float(gr.abs().sum()) for gr in grads) > 0, name
    assert float(m.ground_safa.w1p.grad.abs().sum()) > 0      # the pose weights learn


def test_identity_changes_with_weights(model):
    """The identity string is the config hash plus the weights hash."""
    other = build_model({'backbone': 'tiny', 'variant': 'rewag'}, seed=4)
    assert model.identity.split('-')[0] == other.identity.split('-')[0]
    assert model.identity != other.identity
    assert build_model({'variant': 'wag'}, seed=3).identity.split('-')[0] != \
        model.identity.split('-')[0]


def test_config_and_registry_errors():
    """Unknown variant / backbone and bad sizes are rejected with the valid choices."""
    with pytest.raises(ConfigError, match='heading_only'):
        ModelConfig(variant='pose')
    with pytest.raises(ConfigError, match='multiple of 16'):
        ModelConfig(ground_w=100)
    with pytest.raises(RegistryError, match='efficientnet_lite0'):
        build_backbone('resnet')


def test_prepare_ground_maps_pinhole_to_canonical(model):
    """A vertical line at 20 deg right of the axis lands where the canonical K predicts."""
    cfg = model.cfg
    f, w, h = 400.0, 640, 480
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    img = np.zeros((h, w, 3), np.uint8)
    u = round(w / 2 + f * math.tan(math.radians(20)) - 0.5)
    img[:, u - 2:u + 3] = 255
    crop = model.prepare_ground(img, K)
    assert crop.shape == (3, cfg.ground_h, cfg.ground_w)
    row = crop[0, cfg.ground_h // 2].numpy()
    col = float(np.argmax(row)) + 0.5
    kn = canonical_intrinsics(cfg)
    assert col == pytest.approx(kn[0, 2] + kn[0, 0] * math.tan(math.radians(20)), abs=1.0)
    # K=None means "already has the canonical 90 deg FOV": equals an explicit centred K.
    f90 = w / 2 / math.tan(math.radians(cfg.ground_hfov_deg / 2))
    k90 = np.array([[f90, 0, w / 2], [0, f90, h / 2], [0, 0, 1.0]])
    assert torch.allclose(model.prepare_ground(img, None), model.prepare_ground(img, k90))
    with pytest.raises(ShapeError):
        model.prepare_ground(img[..., 0], K)
    sat = model.prepare_satellite(np.zeros((300, 300, 3), np.uint8))
    assert sat.shape == (3, cfg.sat_px, cfg.sat_px)


def test_panorama_crop_heading():
    """The crop at bearing b is centred on the panorama column of bearing b (VIGOR layout)."""
    cfg = ModelConfig()
    pano = np.zeros((256, 512, 3), np.uint8)
    col = round(float(pano_column_of_bearing(100.0, 512)))
    pano[:, col] = 255
    centred = panorama_crop(pano, 100.0, cfg)
    assert abs(int(np.argmax(centred[cfg.ground_h // 2, :, 0])) - cfg.ground_w // 2) <= 1
    left = panorama_crop(pano, 130.0, cfg)            # 30 deg to the left of the axis
    kn = canonical_intrinsics(cfg)
    expect = kn[0, 2] - kn[0, 0] * math.tan(math.radians(30))
    assert abs(np.argmax(left[cfg.ground_h // 2, :, 0]) + 0.5 - expect) <= 1.0


def _line_row(column: np.ndarray) -> float:
    """Intensity-weighted row centre (pixel-centre convention) of a bright line."""
    w = column.astype(float)
    return float(np.sum((np.arange(len(w)) + 0.5) * w) / w.sum())


def test_panorama_crop_of_a_pitched_camera():
    """Pitched down by p, the crop's centre row sees p below the horizon, its axis row p."""
    cfg = ModelConfig()
    h = 512
    pano = np.zeros((h, 2 * h, 3), np.uint8)
    row = round((0.5 + 10.0 / 180.0) * h - 0.5)        # 10 deg below the horizon
    pano[row - 2:row + 3] = 255                         # wider than a crop row's step
    level = panorama_crop(pano, 0.0, cfg)
    pitched = panorama_crop(pano, 0.0, cfg, pitch_deg=10.0)
    kn = canonical_intrinsics(cfg)
    mid = cfg.ground_w // 2
    # level: the line lies f tan(10 deg) below the centre row; pitched 10 deg down: on it
    want = kn[1, 2] + kn[1, 1] * math.tan(math.radians(10.0))
    assert abs(_line_row(level[:, mid, 0]) - want) <= 1.0
    assert abs(_line_row(pitched[:, mid, 0]) - kn[1, 2]) <= 1.0
    assert np.array_equal(panorama_crop(pano, 0.0, cfg, pitch_deg=0.0), level)
