"""The versions of a training aerial the warp field reads, and what its teacher warps."""

import numpy as np
import pytest
import torch

from rewag_ros.base.config import from_dict
from rewag_ros.base.errors import ConfigError, RegistryError
from rewag_ros.train.aerial_versions import (
    AerialVersions,
    aerial_version,
    dihedral,
    fixed_version,
    random_version,
    teacher_view,
)
from rewag_ros.train.augment import RandomizationConfig
from rewag_ros.train.warp_field_trainer import (
    DistillConfig,
    WarpFieldTrainer,
    teacher_samples,
)


def _aerial(side=96, seed=0, rgb=True):
    rng = np.random.default_rng(seed)
    g = np.kron(rng.integers(0, 255, (side // 8, side // 8)), np.ones((8, 8))).astype(np.uint8)
    return np.stack([g, 255 - g, g // 2], axis=2) if rgb else g


RANDOM = AerialVersions(appearance='random', count=4)


def test_the_fixed_versions_are_the_three_gain_gamma_pairs():
    img = _aerial(rgb=False)
    assert np.array_equal(fixed_version(img, 0), img)
    want = np.clip(255.0 * (img / 255.0) ** 1.2 * 0.8, 0, 255).astype(np.uint8)
    assert np.array_equal(fixed_version(img, 1), want)
    assert np.array_equal(aerial_version(img, (0, 0, 0), 2, AerialVersions()),
                          fixed_version(img, 2))


@pytest.mark.parametrize('rgb', [True, False])
def test_a_random_version_is_seeded_keeps_the_image_format_and_differs_per_version(rgb):
    img = _aerial(rgb=rgb)
    a = aerial_version(img, (0, 1, 2), 1, RANDOM)
    assert a.shape == img.shape and a.dtype == np.uint8
    assert np.array_equal(a, aerial_version(img, (0, 1, 2), 1, RANDOM))      # same key: same
    for other in [aerial_version(img, (0, 1, 2), 2, RANDOM),                 # another version
                  aerial_version(img, (0, 1, 3), 1, RANDOM),                 # orientation
                  aerial_version(img, (5, 1, 2), 1, RANDOM)]:                # seed
        assert np.abs(other.astype(int) - a).mean() > 1.0
    assert np.abs(a.astype(int) - img).mean() > 1.0                          # it is altered


def test_nothing_random_switched_on_leaves_the_aerial_as_it_is():
    off = AerialVersions(appearance='random', coarsen=(1.0, 1.0),
                         randomization=RandomizationConfig(enabled=False))
    img = _aerial()
    assert np.array_equal(random_version(img, np.random.default_rng(0), off), img)


def test_a_coarser_sensor_loses_the_finest_detail():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (96, 96), np.uint8)                     # detail at every pixel
    coarse = AerialVersions(appearance='random', coarsen=(2.0, 2.0),
                            randomization=RandomizationConfig(enabled=False))
    out = random_version(img, rng, coarse).astype(float)
    detail = np.abs(np.diff(img.astype(float), axis=1)).mean()
    assert np.abs(np.diff(out, axis=1)).mean() < 0.6 * detail


def test_the_clean_teacher_warps_the_unaltered_aerial():
    img = dihedral(_aerial())[3]
    clean = AerialVersions(appearance='random', teacher='clean')
    assert teacher_view(img, (0, 0, 3), 2, clean) is img
    assert np.array_equal(teacher_view(img, (0, 0, 3), 2, RANDOM),
                          aerial_version(img, (0, 0, 3), 2, RANDOM))


def test_bad_version_settings_are_refused_with_the_valid_choices():
    with pytest.raises(ConfigError, match='at most|there are 3'):
        AerialVersions(count=4)
    with pytest.raises(ConfigError, match='coarsen'):
        AerialVersions(appearance='random', coarsen=(2.0, 1.0))
    with pytest.raises(ConfigError, match="'fixed'"):
        from_dict(DistillConfig, {'versions': {'appearance': 'sunny'}})
    with pytest.raises(ConfigError, match='unknown|valid'):
        from_dict(DistillConfig, {'versions': {'haze': 0.3}})
    cfg = from_dict(DistillConfig, {'versions': {'appearance': 'random', 'teacher': 'clean',
                                                 'count': 5, 'coarsen': [1.0, 1.5]}})
    assert cfg.versions.count == 5 and cfg.versions.coarsen == (1.0, 1.5)


class _MeanTeacher:
    """Stands in for the view-warp teacher: every column is the view's mean grey level."""

    @staticmethod
    def teacher_columns(views):
        m = torch.from_numpy(np.asarray(views, np.float32).mean((1, 2, 3)))
        return m[:, None, None].expand(-1, 112, 16).clone()


def test_the_teacher_targets_follow_the_version_or_stay_clean():
    img = _aerial(side=160)

    def targets(**versions):
        cfg = DistillConfig(versions=AerialVersions(**versions), samples=64, margin_m=10.0,
                            seed=1)
        return teacher_samples(_MeanTeacher(), [img], cfg, progress=False)
    recs, clean = targets(appearance='random', teacher='clean')
    recs_v, seen = targets(appearance='random', teacher='version')
    assert np.array_equal(recs, recs_v)                    # the same poses either way
    assert set(np.unique(recs[:, 0]).astype(int)) <= set(range(8 * 3))
    # clean: what the field reads does not reach the targets
    assert np.array_equal(clean, targets(appearance='fixed', teacher='clean')[1])
    assert np.abs(clean.astype(float) - seen).mean() > 1.0


def test_versions_enter_the_teacher_cache_key_only_when_changed(tmp_path):
    trainer = WarpFieldTrainer(DistillConfig(samples=64, margin_m=10.0), None, progress=False)
    trainer.model = _MeanTeacher()
    img = [_aerial(side=160)]
    cache = tmp_path / 't.npz'
    trainer._samples(img, cache)
    key = np.load(cache)['key']
    other = WarpFieldTrainer(DistillConfig(samples=64, margin_m=10.0,
                                           versions=AerialVersions(appearance='random')),
                             None, progress=False)
    other.model = _MeanTeacher()
    other._samples(img, cache)
    assert not np.array_equal(np.load(cache)['key'], key)


def test_the_cli_trains_on_random_versions_and_shows_them(tmp_path):
    import rasterio
    from rasterio.transform import from_origin

    from rewag_ros.cli.main import main as rewag
    path = tmp_path / 'rgb.tif'
    prof = {'driver': 'GTiff', 'width': 170, 'height': 170, 'count': 3, 'dtype': 'uint8',
            'crs': 'EPSG:32616', 'transform': from_origin(740000.0, 3740000.0, 0.5, 0.5)}
    with rasterio.open(path, 'w', **prof) as ds:
        ds.write(_aerial(side=170).transpose(2, 0, 1))
    (tmp_path / 'r.yaml').write_text('batch: 16\nfield:\n  hidden: 16\n  color: true\n'
                                     'versions:\n  appearance: random\n  teacher: clean\n'
                                     '  count: 2\n')
    out = tmp_path / 'wf.safetensors'
    assert rewag(['warp-field', 'train', '--imagery', str(path), '--config',
                  str(tmp_path / 'r.yaml'), '--samples', '64', '--epochs', '1',
                  '--out', str(out)]) == 0
    saved = out.with_suffix('.yaml').read_text()
    assert 'appearance: random' in saved and 'teacher: clean' in saved
    assert out.with_suffix('.versions.png').stat().st_size > 10_000


def test_a_version_setting_built_in_code_is_checked_against_its_registry():
    with pytest.raises(RegistryError, match="valid choices: fixed, random"):
        AerialVersions(appearance='sunny')
    with pytest.raises(RegistryError, match="valid choices: clean, version"):
        AerialVersions(teacher='noisy')
