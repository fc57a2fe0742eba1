"""Losses on hand-made cases, the VIGOR-layout loader, training with resume, eval-pairs."""

import json
import math
import os

import numpy as np
import pytest
import torch
from model_fixtures import CITY, TRAIN_YAML, make_vigor_fixture

from rewag_ros.base.errors import ConfigError, DataError
from rewag_ros.cli.main import main as rewag
from rewag_ros.model import ModelConfig, load_model
from rewag_ros.train.dataset import VigorPairs
from rewag_ros.train.loss import (
    LossConfig,
    pose_ranking,
    soft_margin_triplet,
    trinomial,
)
from rewag_ros.train.trainer import load_train_config
from rewag_ros.train.trainer import main as train_main


def sp(x):
    """Softplus."""
    return math.log1p(math.exp(x))


def test_soft_margin_triplet_hand_case():
    """Both directions, alpha = 10, d = 2 - 2 cos, off-diagonal negatives."""
    sim = torch.tensor([[0.2, 0.6], [0.1, 0.9]])
    mask = ~torch.eye(2, dtype=torch.bool)
    expect = (sp(8) + sp(-16)) / 2 + (sp(-2) + sp(-6)) / 2
    assert float(soft_margin_triplet(sim, mask, 10.0)) == pytest.approx(expect, rel=1e-5)
    # Masked pairs (e.g. a semi-positive tile) are not used as negatives.
    only = torch.tensor([[False, True], [False, False]])
    assert float(soft_margin_triplet(sim, only, 10.0)) == pytest.approx(sp(8) + sp(-6), rel=1e-5)


def test_trinomial_hand_case():
    """Positive above m_p, semi above m_semi, negatives below m_n (masked ones ignored)."""
    c = LossConfig(alpha_p=10, alpha_n=40, alpha_semi=10, m_p=0.8, m_n=0.4, m_semi=0.6)
    got = trinomial(torch.tensor([0.9]), torch.tensor([[0.5]]), torch.tensor([[0.9, 0.3]]),
                    torch.tensor([[False, True]]), c)
    expect = sp(-10 * 0.1) / 10 + sp(-10 * -0.1) / 10 + sp(40 * -0.1) / 40
    assert float(got) == pytest.approx(expect, rel=1e-5)


def test_pose_ranking_is_silent_for_identical_embeddings():
    """A variant that cannot see the perturbed pose gets zero gradient from pose negatives."""
    x = torch.tensor([0.3, 0.7], requires_grad=True)
    loss = pose_ranking(x * 1.0, x * 1.0, 10.0)
    loss.backward()
    assert float(loss.detach()) == pytest.approx(math.log(2))
    assert float(x.grad.abs().sum()) == 0.0


def test_loader_reads_vigor_layout(tmp_path):
    """Pixel offsets become the true metres; poses are normalised by half the tile size."""
    offsets = make_vigor_fixture(tmp_path)
    cfg = ModelConfig(sat_footprint_m=100.0)
    data = VigorPairs(tmp_path, 'same_area_balanced_train.txt', cfg, pano_width=128,
                      progress=False)
    assert len(data) == 18 and data.sats.shape[1:] == (128, 128, 3)
    for i, lab in enumerate(data.labels):
        assert np.allclose(data.offsets_m[i], offsets[lab.pano], atol=1e-3)
    b = data.batch(np.arange(6), np.random.default_rng(0))
    assert b.ground.shape == (6, 3, 96, 128) and b.sat_pos.shape == (6, 3, 128, 128)
    assert np.allclose(b.pose_pos[:, :2].numpy(), data.offsets_m[:6, 0] / 30.0, atol=1e-5)
    assert b.pose_pos[:, :2].abs().max() <= 1.0 + 1e-6
    assert torch.allclose(b.pose_pos[:, 2:].norm(dim=1), torch.ones(6))
    assert (b.tile_pos == b.containing[:, 0]).all()
    b2 = data.batch(np.arange(6), np.random.default_rng(0))
    assert torch.equal(b.ground, b2.ground) and torch.equal(b.pose_wrong, b2.pose_wrong)
    with pytest.raises(DataError, match='sat_footprint_m'):
        VigorPairs(tmp_path, 'same_area_balanced_train.txt', ModelConfig(sat_footprint_m=150.0),
                   pano_width=128, progress=False)
    with pytest.raises(DataError, match='no split file'):
        VigorPairs(tmp_path, 'nope.txt', cfg, progress=False)
    assert CITY in data.footprints


def test_train_resume_and_eval_pairs(tmp_path):
    """Two-stage training writes every artifact; interrupted + --resume == uninterrupted."""
    make_vigor_fixture(tmp_path / 'data')
    (tmp_path / 'cfg.yaml').write_text(TRAIN_YAML)
    cfg = load_train_config(tmp_path / 'cfg.yaml')
    assert rewag(['train', '--data', str(tmp_path / 'data'), '--config',
                  str(tmp_path / 'cfg.yaml'), '--out', str(tmp_path / 'full'),
                  '--no-progress']) == 0
    run = tmp_path / 'full'
    for name in ('config.yaml', 'metrics.json', 'training_curve.png', 'model.safetensors',
                 'model.yaml', 'checkpoint/optim.safetensors'):
        assert (run / name).is_file(), name
    hist = json.loads((run / 'metrics.json').read_text())['history']
    assert [h['stage'] for h in hist] == ['triplet', 'trinomial']
    assert {'r@1', 'r@5', 'r@1%', 'hit_rate', 'pose_acc'} <= set(hist[0]['val'])
    train_main(cfg, tmp_path / 'data', tmp_path / 'part', progress=False, stop_after_epochs=1)
    assert not (tmp_path / 'part' / 'model.safetensors').exists()
    train_main(cfg, tmp_path / 'data', tmp_path / 'part', resume=True, progress=False)
    a = load_model(run / 'model.safetensors')
    b = load_model(tmp_path / 'part' / 'model.safetensors')
    assert a.identity == b.identity
    other = load_train_config(tmp_path / 'cfg.yaml', {'model': {'heads': 4}})
    with pytest.raises(ConfigError, match=r"--resume: .* different model config: heads: file "
                                          r"\d+ vs run 4"):
        train_main(other, tmp_path / 'data', tmp_path / 'part', resume=True, progress=False)
    assert rewag(['eval-pairs', '--weights', str(run / 'model.safetensors'), '--data',
                  str(tmp_path / 'data'), '--out', str(tmp_path / 'ev')]) == 0
    m = json.loads((tmp_path / 'ev' / 'metrics.json').read_text())
    assert m['queries'] == 6 and 0.0 <= m['r@1'] <= m['r@5'] <= 1.0
    assert m['trained_variant'] == 'rewag'
    assert (tmp_path / 'ev' / 'similarity_histogram.png').is_file()


def test_fine_tune_starts_from_init_weights(tmp_path, capsys):
    """--init-weights loads the file before epoch 1; a different model config is refused."""
    make_vigor_fixture(tmp_path / 'data')
    (tmp_path / 'cfg.yaml').write_text(TRAIN_YAML)
    base = ['train', '--data', str(tmp_path / 'data'), '--config', str(tmp_path / 'cfg.yaml'),
            '--no-progress']
    assert rewag(base + ['--out', str(tmp_path / 'a')]) == 0
    init = tmp_path / 'a' / 'model.safetensors'
    assert rewag(base + ['--out', str(tmp_path / 'zero'), '--epochs', '0', '0',
                         '--init-weights', str(init)]) == 0
    init_identity = load_model(init).identity
    assert load_model(tmp_path / 'zero' / 'model.safetensors').identity == init_identity
    assert load_train_config(tmp_path / 'zero' / 'config.yaml').init_weights == str(init)
    assert rewag(base + ['--out', str(tmp_path / 'ft'), '--init-weights', str(init)]) == 0
    assert load_model(tmp_path / 'ft' / 'model.safetensors').identity != init_identity
    capsys.readouterr()
    assert rewag(base + ['--out', str(tmp_path / 'bad'), '--variant', 'wag',
                         '--init-weights', str(init)]) != 0
    assert "different model config: variant: file 'rewag' vs run 'wag'" in \
        capsys.readouterr().err
    # the SAFA activation has the same parameters either way: a ReLU model fine-tunes into a
    # linear one, starting from the file's weights
    (tmp_path / 'lin.yaml').write_text(TRAIN_YAML.replace('model:\n', 'model:\n  head: linear\n'))
    lin_args = ['--config', str(tmp_path / 'lin.yaml'), '--no-progress', '--out',
                str(tmp_path / 'lin'), '--epochs', '0', '0', '--init-weights', str(init)]
    assert rewag(base[:3] + lin_args) == 0
    lin = load_model(tmp_path / 'lin' / 'model.safetensors')
    assert lin.cfg.head == 'linear'
    assert lin.state_dict().keys() == load_model(init).state_dict().keys()
    assert all(torch.equal(a, b) for a, b in zip(lin.state_dict().values(),
                                                 load_model(init).state_dict().values()))
    over = {'model': {'heads': 4}, 'init_weights': str(init)}
    cfg = load_train_config(tmp_path / 'cfg.yaml', over)
    with pytest.raises(ConfigError, match='heads'):
        train_main(cfg, tmp_path / 'data', tmp_path / 'bad2', progress=False)


def test_loader_reads_real_vigor_without_info_file(tmp_path):
    """Real VIGOR (no rewag_dataset.yaml): 640 px tiles at the city's m/px, same code path."""
    import cv2

    from rewag_ros.io.vigor import (
        VIGOR_MPP_640,
        PairLabel,
        offset_m_to_delta_px,
        pano_name,
        satellite_name,
        write_split,
    )
    city, mpp = 'Chicago', VIGOR_MPP_640['Chicago']
    (tmp_path / city / 'panorama').mkdir(parents=True)
    (tmp_path / city / 'satellite').mkdir(parents=True)
    rng = np.random.default_rng(1)
    sats = [satellite_name(41.88 + i * 1e-4, -87.63) for i in range(4)]
    for s in sats:
        cv2.imwrite(str(tmp_path / city / 'satellite' / s),
                    rng.integers(0, 255, (640, 640, 3), dtype=np.uint8))
    off = np.array([[5.0, -7.0], [-30.0, -7.0], [5.0, 29.0], [-30.0, 29.0]])
    labels = []
    for k in range(2):
        name = pano_name(f'real{k}', 41.88, -87.63)
        cv2.imwrite(str(tmp_path / city / 'panorama' / name),
                    rng.integers(0, 255, (512, 1024, 3), dtype=np.uint8))
        labels.append(PairLabel(name, tuple(sats), offset_m_to_delta_px(off, mpp)))
    write_split(tmp_path / 'splits' / city / 'same_area_balanced_test.txt', labels)
    cfg = ModelConfig(tile_size_m=36.0, sat_footprint_m=70.0)
    data = VigorPairs(tmp_path, 'same_area_balanced_test.txt', cfg, pano_width=256,
                      progress=False, all_tiles=True)
    assert data.footprints[city] == pytest.approx(640 * mpp)
    assert np.allclose(data.offsets_m[0], off, atol=1e-3)
    b = data.batch(np.array([0, 1]), np.random.default_rng(0))
    assert np.allclose(b.pose_pos[:, :2].numpy(), off[0] / 18.0, atol=1e-5)
    assert data.sats.shape == (4, 128, 128, 3)


def test_loader_cache_is_shared_and_identical(tmp_path):
    """A cache dir gives byte-identical images, read-only maps, and one file per content."""
    data_dir, cache = tmp_path / 'data', tmp_path / 'cache'
    make_vigor_fixture(data_dir)
    cfg = ModelConfig(sat_footprint_m=100.0)
    split = 'same_area_balanced_train.txt'
    plain = VigorPairs(data_dir, split, cfg, pano_width=128, progress=False)
    first = VigorPairs(data_dir, split, cfg, pano_width=128, progress=False, cache_dir=cache)
    files = sorted(p.name for p in cache.glob('*.npy'))
    assert len(files) == 2 and not list(cache.glob('*partial*'))
    stamps = {p: p.stat().st_mtime_ns for p in cache.glob('*.npy')}
    again = VigorPairs(data_dir, split, cfg, pano_width=128, progress=False, cache_dir=cache)
    assert {p: p.stat().st_mtime_ns for p in cache.glob('*.npy')} == stamps   # reused
    for d in (first, again):
        assert np.array_equal(d.panos, plain.panos) and np.array_equal(d.sats, plain.sats)
        assert not d.panos.flags.writeable
    b, b_plain = (d.batch(np.arange(6), np.random.default_rng(3), augment=True)
                  for d in (again, plain))
    assert torch.equal(b.ground, b_plain.ground) and torch.equal(b.sat_pos, b_plain.sat_pos)
    VigorPairs(data_dir, split, cfg, pano_width=64, progress=False, cache_dir=cache)
    assert len(list(cache.glob('panos_*.npy'))) == 2      # other size: other key, not reused
    pano = data_dir / CITY / 'panorama' / first.labels[0].pano
    st = pano.stat()
    os.utime(pano, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))   # rewritten later: not reused
    VigorPairs(data_dir, split, cfg, pano_width=128, progress=False, cache_dir=cache)
    assert len(list(cache.glob('panos_*.npy'))) == 3


def test_array_cache_concurrent_processes_decode_once(tmp_path):
    """Processes racing for one cache file wait on the lock; the array is filled once."""
    import multiprocessing

    from rewag_ros.train.array_cache import cached_array
    log = tmp_path / 'fills.txt'

    ctx = multiprocessing.get_context('fork')
    procs = [ctx.Process(target=_fill_in_child, args=(tmp_path / 'c', log)) for _ in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0, 0, 0]
    assert log.read_text().count('fill') == 1
    arr = cached_array(tmp_path / 'c', 'x', 'k', (4, 5), _never_fill)
    assert np.array_equal(arr, np.arange(20, dtype=np.uint8).reshape(4, 5))


def _fill_in_child(cache, log):
    import time

    from rewag_ros.train.array_cache import cached_array

    def fill(out):
        with open(log, 'a') as f:
            f.write('fill\n')
        time.sleep(0.5)              # long enough for the other processes to hit the lock
        out[:] = np.arange(20, dtype=np.uint8).reshape(4, 5)

    arr = cached_array(cache, 'x', 'k', (4, 5), fill)
    assert arr[3, 4] == 19


def _never_fill(out):
    raise AssertionError('the cached file should have been reused')


def test_a_frozen_ground_backbone_stays_as_built_while_the_rest_trains(tmp_path):
    """freeze_ground_backbone: the ground backbone (weights and batch statistics) is untouched."""
    from rewag_ros.model.weights import build_model
    make_vigor_fixture(tmp_path / 'data')
    (tmp_path / 'cfg.yaml').write_text(TRAIN_YAML + 'freeze_ground_backbone: true\n')
    cfg = load_train_config(tmp_path / 'cfg.yaml')
    weights = train_main(cfg, tmp_path / 'data', tmp_path / 'run', progress=False)
    trained, fresh = load_model(weights), build_model(cfg.model, seed=cfg.seed)
    for part, same in (('ground_backbone', True), ('sat_backbone', False),
                       ('ground_safa', False)):
        a, b = getattr(trained, part).state_dict(), getattr(fresh, part).state_dict()
        equal = all(torch.equal(a[k], b[k]) for k in a)
        assert equal == same, part


def test_the_satellite_branch_can_have_its_own_backbone():
    """sat_backbone: another registry backbone, its own reduce conv; '' keeps the identity."""
    from rewag_ros.base.errors import RegistryError
    from rewag_ros.model.weights import build_model
    cfg = ModelConfig(backbone='efficientnet_lite0', sat_backbone='tiny')
    m = build_model(cfg, seed=0).eval()
    assert m.ground_reduce.in_channels == 112 and m.sat_reduce.in_channels == 64
    with torch.no_grad():
        t = m.embed_satellite(torch.rand(2, 3, cfg.sat_px, cfg.sat_px))
        g = m.ground_head(m.ground_base(torch.rand(1, 3, cfg.ground_h, cfg.ground_w)),
                          torch.tensor([[0.1, -0.2, 1.0, 0.0]]))
    assert t.shape == (2, cfg.heads * cfg.channels) and g.shape == (1, t.shape[1])
    plain = build_model(ModelConfig(), seed=0)
    same = build_model(ModelConfig(sat_backbone=''), seed=0)
    assert plain.identity == same.identity
    with pytest.raises(RegistryError, match='tiny'):
        build_model(ModelConfig(sat_backbone='resnet'), seed=0)
    both = load_train_config(None, {'freeze_backbone': True, 'model': {'sat_backbone': 'tiny'}})
    with pytest.raises(ConfigError, match='freeze_ground_backbone instead'):
        train_main(both, 'no-data-read-before-the-check', 'no-out', progress=False)
