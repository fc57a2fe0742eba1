"""The linear SAFA head: embedding affine in the pose, exact O(1)-per-pose similarity."""

import numpy as np
import pytest
import torch
from model_fixtures import random_poses, reference_cosine

from rewag_ros.base.errors import ConfigError, ShapeError
from rewag_ros.model import ModelConfig, build_model, load_model
from rewag_ros.model.affine_kernel import affine_cosine
from rewag_ros.model.siamese import pose_features


@pytest.mark.parametrize('features', ['raw', 'products', 'harmonics'])
@pytest.mark.parametrize('variant', ['rewag', 'heading_only', 'wag'])
@pytest.mark.parametrize('tiles', [12, 5000])      # 5000 > P: only the rows in use are read
def test_linear_head_fast_similarity_is_exact(variant, features, tiles):
    """ground_similarity (affine path) == cosine of the reference embeddings with the tiles."""
    m = build_model(ModelConfig(head='linear', variant=variant, pose_features=features), seed=3)
    base = torch.randn(1, 16, 6, 8)
    poses = random_poses(3000)
    idx = torch.randint(0, tiles, (3000,))
    tiles = torch.randn(tiles, m.cfg.embedding_dim).half()
    fast = m.ground_similarity(base, poses, tiles, idx)
    ref = reference_cosine(m, base, poses, tiles, idx)
    assert float((fast - ref).abs().max()) < 1e-5


def test_affine_kernel_matches_the_quadratic_form_and_refuses_bad_shapes():
    """The compiled loop == (a + x.b) / sqrt([1, x] G [1, x]^T) in numpy; bad input is named."""
    rng = np.random.default_rng(0)
    poses = random_poses(1001).numpy()
    idx = rng.integers(0, 7, 1001)
    for features, mask in (('products', [1, 1, 1, 1]), ('products', [0, 0, 1, 1]),
                           ('harmonics', [1, 1, 1, 1]), ('harmonics', [0, 0, 1, 1]),
                           ('harmonics', [0, 0, 0, 0]), ('raw', [1, 1, 1, 1])):   # raw last
        mask = np.array(mask, np.float32)
        x = pose_features(torch.from_numpy(poses * mask), features).numpy()
        f = x.shape[1]
        ej = rng.standard_normal((f + 1, 128)).astype(np.float32)
        ab = rng.standard_normal((7, f + 1)).astype(np.float32)
        x1 = np.c_[np.ones(1001, np.float32), x]
        gram = ej @ ej.T
        ref = (ab[idx] * x1).sum(1) / np.sqrt(((x1 @ gram) * x1).sum(1))
        got = affine_cosine(poses, mask, features, idx, ab, gram)
        np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)
    assert affine_cosine(poses[:0], mask, 'raw', idx[:0], ab, gram).shape == (0,)
    with pytest.raises(ShapeError, match='affine_cosine: expected'):
        affine_cosine(poses, mask, 'products', idx, ab, gram)     # raw-sized ab and gram
    with pytest.raises(ShapeError, match='out of range'):
        affine_cosine(poses, mask, 'raw', idx + 7, ab, gram)
    with pytest.raises(ShapeError, match=r"unknown; valid: \['harmonics', 'products', 'raw'\]"):
        affine_cosine(poses, mask, 'cubic', idx, ab, gram)


def test_linear_head_embedding_is_affine_in_pose():
    """Un-normalised e(p): e(a p1 + (1-a) p2) = a e(p1) + (1-a) e(p2); with ReLU it is not."""
    for head, affine in (('linear', True), ('relu', False)):
        m = build_model(ModelConfig(head=head), seed=1)
        pre = m.ground_safa.precompute(torch.randn(1, 16, 6, 8))
        p1, p2 = random_poses(200, 1), random_poses(200, 2)
        e = [m.ground_safa.fast_unnormalised(pre, p).detach()
             for p in (0.3 * p1 + 0.7 * p2, p1, p2)]
        gap = float((e[0] - 0.3 * e[1] - 0.7 * e[2]).abs().max())
        assert (gap < 1e-4) == affine, (head, gap)


def test_pose_products_see_the_camera_frame_and_keep_the_variant_masks():
    """'products' feeds 10 numbers; the masked entries stay masked for heading_only and wag."""
    poses = random_poses(50)
    moved = poses.clone()
    moved[:, :2] = -moved[:, :2]                      # same headings, other offsets
    turned = poses.clone()
    turned[:, 2:] = -turned[:, 2:]                    # same offsets, other headings
    out = {}
    for variant in ('rewag', 'heading_only', 'wag'):
        m = build_model(ModelConfig(head='linear', variant=variant, pose_features='products'),
                        seed=2)
        assert m.ground_safa.w1p.shape[-1] == 10
        f = m.pose_input(poses)
        assert f.shape == (50, 10)
        out[variant] = [torch.equal(f, m.pose_input(x)) for x in (moved, turned)]
    dx, dy, c, s = poses.unbind(1)
    m = build_model(ModelConfig(pose_features='products'), seed=2)
    assert torch.allclose(m.pose_input(poses)[:, 4:8], torch.stack([dx * c, dx * s, dy * c,
                                                                    dy * s], 1))
    assert torch.allclose(m.pose_input(poses)[:, 8], torch.cos(2 * torch.atan2(s, c)),
                          atol=1e-5)
    assert out == {'rewag': [False, False], 'heading_only': [True, False], 'wag': [True, True]}
    with pytest.raises(ConfigError, match=r"pose_features 'x' unknown; valid: \['raw', "
                                          r"'products', 'harmonics'\]"):
        ModelConfig(pose_features='x')


def test_pose_harmonics_are_the_heading_multiples_and_keep_the_variant_masks():
    """'harmonics' adds cos, sin of 3 psi and 4 psi and the offsets times cos, sin of 2 psi."""
    poses = random_poses(50)
    dx, dy, c, s = poses.unbind(1)
    psi = torch.atan2(s, c)
    f = pose_features(poses, 'harmonics')
    assert f.shape == (50, 18)
    assert torch.equal(f[:, :10], pose_features(poses, 'products'))
    want = torch.stack([torch.cos(3 * psi), torch.sin(3 * psi), torch.cos(4 * psi),
                        torch.sin(4 * psi), dx * torch.cos(2 * psi), dx * torch.sin(2 * psi),
                        dy * torch.cos(2 * psi), dy * torch.sin(2 * psi)], 1)
    assert torch.allclose(f[:, 10:], want, atol=1e-5)
    for variant, zero in (('heading_only', [0, 1, 4, 5, 6, 7, 14, 15, 16, 17]),
                          ('wag', list(range(18)))):
        m = build_model(ModelConfig(head='linear', variant=variant, pose_features='harmonics'),
                        seed=2)
        assert m.ground_safa.w1p.shape[-1] == 18
        x = m.pose_input(poses)
        assert torch.equal(x[:, zero], torch.zeros(50, len(zero)))
        assert bool((x[:, [j for j in range(18) if j not in zero]] != 0).all())


def test_head_field_default_keeps_old_identity_and_rejects_unknown():
    """Shipped (relu) weights keep their identity; an unknown head lists the valid ones."""
    m = load_model('models/rewag_wag.safetensors')
    assert m.cfg.head == 'relu' and len(m.identity) == 33
    with pytest.raises(ConfigError, match=r"head 'gelu' unknown; valid: \['relu', 'linear'\]"):
        ModelConfig(head='gelu')
    assert np.isfinite(float(m.ground_similarity(torch.zeros(1, 16, 6, 8), random_poses(4),
                                                 torch.ones(4, 128)).sum()))
