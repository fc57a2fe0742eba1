"""The ReLU head's compiled similarity path: exact against the materialising head."""

import pytest
import torch
from model_fixtures import random_poses, reference_cosine

from rewag_ros.base.errors import ShapeError
from rewag_ros.model import ModelConfig, build_model
from rewag_ros.model.relu_kernel import relu_cosine


@pytest.mark.parametrize('features', ['raw', 'products'])
@pytest.mark.parametrize('variant', ['rewag', 'heading_only', 'wag'])
@pytest.mark.parametrize('tiles', [12, 5000])      # 5000 > P: only the rows in use are read
def test_relu_head_similarity_is_exact(variant, features, tiles):
    """ground_similarity (compiled path) == cosine of the reference embeddings, any chunking."""
    m = build_model(ModelConfig(variant=variant, pose_features=features), seed=3)
    base = torch.randn(1, 16, 6, 8)
    poses = random_poses(3001)
    idx = torch.randint(0, tiles, (3001,), generator=torch.Generator().manual_seed(1))
    tiles = torch.randn(tiles, m.cfg.embedding_dim).half()
    fast = m.ground_similarity(base, poses, tiles, idx)
    ref = reference_cosine(m, base, poses, tiles, idx)
    assert float((fast - ref).abs().max()) < 1e-5
    x, pre = m.pose_input(poses), m.ground_safa.precompute(base)
    for chunk in (1, 1000, 4096):                  # the last chunk shorter, or one chunk
        got = relu_cosine(x, pre, tiles.float()[idx], torch.arange(3001), chunk)
        assert float((got - ref).abs().max()) < 1e-5, chunk


def test_relu_kernel_refuses_bad_shapes():
    """Wrong shapes or out-of-range rows are named, not read out of bounds."""
    m = build_model(ModelConfig(), seed=0)
    pre = m.ground_safa.precompute(torch.randn(1, 16, 6, 8))
    x = m.pose_input(random_poses(10))
    tiles = torch.randn(3, 128)
    assert relu_cosine(x[:0], pre, tiles, torch.zeros(0, dtype=torch.long)).shape == (0,)
    with pytest.raises(ShapeError, match='relu_cosine: expected'):
        relu_cosine(x[:, :3], pre, tiles, torch.zeros(10, dtype=torch.long))
    with pytest.raises(ShapeError, match='relu_cosine: expected'):
        relu_cosine(x, pre, tiles[:, :64], torch.zeros(10, dtype=torch.long))
    with pytest.raises(ShapeError, match=r'out of range of tiles \(3 rows\)'):
        relu_cosine(x, pre, tiles, torch.full((10,), 3, dtype=torch.long))


def test_units_no_pose_can_switch_on_are_dropped_exactly():
    """With the headings held together most heads lose units, and the cosines do not change."""
    from rewag_ros.model.relu_kernel import _live_units
    m = build_model(ModelConfig(), seed=4)
    base = torch.randn(1, 16, 6, 8)
    poses = random_poses(2000)
    yaw = 0.4 + 0.05 * torch.randn(2000, generator=torch.Generator().manual_seed(2))
    poses[:, 2], poses[:, 3] = yaw.cos(), yaw.sin()
    idx = torch.randint(0, 7, (2000,), generator=torch.Generator().manual_seed(3))
    tiles = torch.randn(7, m.cfg.embedding_dim)
    x, pre = m.pose_input(poses).numpy(), m.ground_safa.precompute(base)
    u, w1p, at = (t.detach().numpy() for t in pre[:3])
    u, w1p, at, keep = _live_units(x, u, w1p, at)
    assert keep < m.ground_safa.hid and at.shape == (8, keep, 16) and w1p.shape == (4, 8 * keep)
    ref = reference_cosine(m, base, poses, tiles, idx)
    assert float((m.ground_similarity(base, poses, tiles, idx) - ref).abs().max()) < 1e-5
    x[5, 0] = float('nan')                         # no finite box: nothing is dropped
    assert _live_units(x, *(t.detach().numpy() for t in pre[:3]))[3] == 24
