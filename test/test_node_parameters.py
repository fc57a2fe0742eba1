"""Parameters are declared from the config dataclasses, with descriptors; bad values rejected."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import pytest
import rclpy
import yaml
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter
from ros_helpers import REPO, private_domain

from rewag_ros.base.config import param
from rewag_ros.base.errors import ConfigError
from rewag_ros.nodes.parameters import (
    GeolocalizerConfig,
    NodeParameters,
    geolocalizer_specs,
    params_yaml_dict,
    render_params_yaml,
    specs_for,
)


@dataclass(frozen=True)
class _Inner:
    sigma: float = 0.1
    mode: Literal['a', 'b'] = 'a'


@dataclass(frozen=True)
class _Cfg:
    count: int = param(10, 'how many', (1, 100))
    mean: tuple[float, float] = (1.0, 2.0)
    name: str | None = None
    inner: _Inner = _Inner()


@pytest.fixture
def ctx(request):
    """Give the test a private rclpy context on its own domain."""
    c = rclpy.Context()
    rclpy.init(context=c, domain_id=private_domain())
    yield c
    rclpy.try_shutdown(context=c)


def _node(ctx, overrides):
    return rclpy.create_node('params_test', context=ctx, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()])


def test_specs_follow_the_dataclass():
    """Each (nested) field becomes one typed parameter with a description and range."""
    specs = {s.name: s for s in specs_for(_Cfg, 'loc')}
    assert set(specs) == {'loc.count', 'loc.mean', 'loc.name', 'loc.inner.sigma',
                          'loc.inner.mode'}
    assert specs['loc.count'].ptype == ParameterType.PARAMETER_INTEGER
    assert specs['loc.count'].descriptor.integer_range[0].to_value == 100
    assert specs['loc.count'].descriptor.description == 'how many'
    assert specs['loc.mean'].ptype == ParameterType.PARAMETER_DOUBLE_ARRAY
    assert specs['loc.name'].default == '' and specs['loc.name'].optional
    assert 'one of a, b' in specs['loc.inner.mode'].descriptor.description
    node_specs = {s.name: s for s in geolocalizer_specs()}
    assert set(node_specs) == {f.name for f in dataclasses.fields(GeolocalizerConfig)}
    for s in node_specs.values():
        assert len(s.descriptor.description) > 10, s.name


def test_values_round_trip_through_rclpy(ctx):
    """Overrides reach the dataclass; unset optionals come back as None."""
    node = _node(ctx, {'loc.count': 42, 'loc.inner.mode': 'b', 'loc.mean': [3.0, 4.0]})
    try:
        params = NodeParameters(node, specs_for(_Cfg, 'loc'))
        cfg = params.read(_Cfg, root='loc')
        assert cfg == _Cfg(count=42, mean=(3.0, 4.0), name=None, inner=_Inner(mode='b'))
    finally:
        node.destroy_node()


@pytest.mark.parametrize('overrides, match', [
    ({'loc.count': 1000}, 'out of range'),             # rclpy range check
    ({'loc.count': 'ten'}, 'loc.count'),               # wrong type
    ({'loc.inner.sigma': 1}, 'write e.g. 5.0'),        # int for a double
    ({'loc.inner.mode': 'c'}, "'c' is not one of"),    # Literal choice
    ({'loc.mean': [1.0]}, 'expected 2 items'),         # tuple length
])
def test_bad_values_rejected_with_clear_message(ctx, overrides, match):
    """Declaration never raises; read() (at configure) raises ConfigError naming the problem."""
    node = _node(ctx, overrides)
    try:
        params = NodeParameters(node, specs_for(_Cfg, 'loc'))
        with pytest.raises(ConfigError, match=match):
            params.read(_Cfg, root='loc')
    finally:
        node.destroy_node()


def test_fixing_a_bad_value_at_runtime_clears_the_error(ctx):
    """After `ros2 param set` of a valid value, configure can succeed."""
    node = _node(ctx, {'loc.count': 1000})
    try:
        params = NodeParameters(node, specs_for(_Cfg, 'loc'))
        with pytest.raises(ConfigError):
            params.read(_Cfg, root='loc')
        assert not node.set_parameters([Parameter('loc.count', value=500)])[0].successful
        assert node.set_parameters([Parameter('loc.count', value=50)])[0].successful
        assert params.read(_Cfg, root='loc').count == 50
    finally:
        node.destroy_node()


def test_shipped_yaml_lists_every_parameter():
    """config/geolocalizer.yaml has exactly the declared parameters with valid defaults."""
    data = yaml.safe_load((REPO / 'config' / 'geolocalizer.yaml').read_text())
    params = data['geolocalizer']['ros__parameters']
    try:
        from rewag_ros.nodes.parameters import localizer_config_class
        loc_cls = localizer_config_class()
    except ImportError:
        loc_cls = None

    def flat(d, prefix=''):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flat(v, f'{prefix}{k}.')
            else:
                yield f'{prefix}{k}'
    want = {s.name for s in geolocalizer_specs(loc_cls)}
    assert set(flat(params)) == want
    expected = params_yaml_dict(geolocalizer_specs(loc_cls))['geolocalizer']['ros__parameters']
    assert set(flat(expected)) == want
    # the shipped values are the dataclass defaults (one source of truth with `rewag eval`);
    # after a default changes: rewag params --write
    rendered = yaml.safe_load(render_params_yaml(geolocalizer_specs(loc_cls)))
    assert yaml.safe_dump(data) == yaml.safe_dump(rendered), \
        'config/geolocalizer.yaml is stale: run rewag params --write'


def test_demo_passes_a_city_config_to_the_node_as_parameters(tmp_path):
    """`rewag demo --config` turns a localizer: YAML into declared localizer.* parameters."""
    from rewag_ros.nodes.parameters import geolocalizer_specs, localizer_config_class
    from rewag_ros.tools.demo import localizer_overrides
    got = localizer_overrides(str(REPO / 'config' / 'road_prior.yaml'))
    assert got == {'localizer.road_prior': 'always'}
    declared = {s.name for s in geolocalizer_specs(localizer_config_class())}
    assert set(got) <= declared
    assert localizer_overrides('') == {}
    other = tmp_path / 'other.yaml'
    other.write_text('init_offset_m: 600.0\nlocalizer:\n  seed: 3\n')
    with pytest.raises(ConfigError, match=r"only the localizer: section.*'init_offset_m'"):
        localizer_overrides(str(other))
    typo = tmp_path / 'typo.yaml'
    typo.write_text('localizer:\n  init_samplr: sobol\n')
    with pytest.raises(ConfigError, match='init_samplr'):
        localizer_overrides(str(typo))
