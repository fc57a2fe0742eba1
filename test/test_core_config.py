"""The frozen-dataclass config system and the error hierarchy."""

from dataclasses import FrozenInstanceError, dataclass, field
from typing import Literal

import pytest

from rewag_ros.base.config import (
    config_hash,
    dump_config,
    from_dict,
    load_config,
    replace,
    to_dict,
)
from rewag_ros.base.errors import ConfigError, RegistryError, RewagError, check_registry


@dataclass(frozen=True)
class Noise:
    """A nested section."""

    odom_frac: float = 0.02
    heading_frac: float = 0.01


@dataclass(frozen=True)
class Cfg:
    """A top-level config."""

    particles: int = 30000
    variant: Literal['rewag', 'wag', 'heading_only'] = 'rewag'
    noise: Noise = field(default_factory=Noise)
    sizes: tuple[int, int] = (128, 128)
    name: str | None = None


def test_defaults_and_partial_nested_override():
    """Partial nested overrides merge onto defaults; ints become floats where annotated."""
    cfg = from_dict(Cfg, {'noise': {'odom_frac': 0}, 'sizes': [64, 96]})
    assert cfg.noise == Noise(odom_frac=0.0, heading_frac=0.01)
    assert isinstance(cfg.noise.odom_frac, float) and cfg.sizes == (64, 96)
    assert cfg.particles == 30000
    with pytest.raises(FrozenInstanceError):
        cfg.particles = 3


def test_unknown_keys_list_valid_ones():
    """Unknown keys are rejected with the valid choices, nested ones with their path."""
    with pytest.raises(ConfigError, match=r"unknown key\(s\) \['particels'\].*valid keys: "
                                          r"\['name', 'noise', 'particles', 'sizes', 'variant'\]"):
        from_dict(Cfg, {'particels': 10})
    with pytest.raises(ConfigError, match='noise.*odom'):
        from_dict(Cfg, {'noise': {'odom': 1.0}})


@pytest.mark.parametrize('bad', [{'particles': 'many'}, {'particles': 1.5}, {'variant': 'x'},
                                 {'sizes': [1]}, {'noise': 3}, {'particles': True}])
def test_wrong_types_are_rejected(bad):
    """Type mismatches raise ConfigError naming the key."""
    with pytest.raises(ConfigError, match=next(iter(bad))):
        from_dict(Cfg, bad)


def test_yaml_round_trip(tmp_path):
    """dump_config writes the resolved config; load_config reads it back identically."""
    cfg = from_dict(Cfg, {'variant': 'wag', 'name': 'x'})
    path = dump_config(cfg, tmp_path / 'a' / 'config.yaml')
    assert load_config(Cfg, path) == cfg
    assert to_dict(load_config(Cfg, path)) == to_dict(cfg)
    assert config_hash(cfg) == config_hash(load_config(Cfg, path))
    assert config_hash(cfg) != config_hash(replace(cfg, particles=10))
    (tmp_path / 'sect.yaml').write_text('filter:\n  particles: 5\n')
    assert load_config(Cfg, tmp_path / 'sect.yaml', section='filter').particles == 5
    with pytest.raises(ConfigError, match='does not exist'):
        load_config(Cfg, tmp_path / 'missing.yaml')
    (tmp_path / 'bad.yaml').write_text('a: [1,\n')
    with pytest.raises(ConfigError, match='not valid YAML'):
        load_config(Cfg, tmp_path / 'bad.yaml')


def test_registry_lookup_lists_choices():
    """Registry errors list the valid names and are RewagErrors."""
    reg = {'vgg16': 1, 'tiny': 2}
    assert check_registry(reg, 'tiny', 'backbone') == 2
    with pytest.raises(RegistryError,
                       match="unknown backbone 'resnet'; valid choices: tiny, vgg16"):
        check_registry(reg, 'resnet', 'backbone')
    assert issubclass(RegistryError, RewagError)
