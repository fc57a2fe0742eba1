"""
ROS parameters of the geolocalizer, declared FROM the config dataclasses (one source of truth).

`GeolocalizerConfig` holds the node-only settings (topics, frames, heading source, publishing);
the filter settings are the fields of `rewag_ros.localization.localizer.LocalizerConfig`,
declared under the ``localizer.`` prefix (YAML: a nested ``localizer:`` mapping). Each field
becomes one parameter whose type follows the annotation (bool/int/float/str/Literal/tuple) and
whose descriptor carries the description and range declared on the field
(`rewag_ros.base.config.param`).
`rewag_ros.nodes.parameter_docs` renders the same specs as ``config/geolocalizer.yaml`` and the
table in ``doc/node.md``.

Bad values never crash the node at start-up: a value rclpy refuses at declaration (wrong type,
out of range) is recorded, the default is declared in its place, and `read_parameters` (called at
*configure*) raises `ConfigError` listing every problem, so the lifecycle transition fails with a
clear message. A later ``ros2 param set`` of a fixed value clears the error.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass
from typing import Any, Literal

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rcl_interfaces.msg import ParameterType as PT
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from rewag_ros.base.config import field_range, from_dict, param
from rewag_ros.base.errors import ConfigError

LOCALIZER_PREFIX = 'localizer'


_f = param   # a field with its description and range (`rewag_ros.base.config.param`)


@dataclass(frozen=True)
class GeolocalizerConfig:
    """Node-only settings of the ``geolocalizer`` (the filter's are in `LocalizerConfig`)."""

    autostart: bool = _f(True, 'configure and activate on start-up (no lifecycle manager needed)')
    weights_path: str = _f('', 'model weights (.safetensors), or a warp field whose field map the '
                           'DB holds (`rewag db field`); empty: the shipped warp field if the '
                           'DB holds a field map, else the shipped default network')
    db_path: str = _f('', 'tile database directory; empty: the bundled demo database')
    heading_source: Literal['imu', 'compass', 'magnetometer'] = _f(
        'compass', "heading from 'imu' (Imu orientation, ENU yaw), 'compass' (Float64 bearing) "
                   "or 'magnetometer' (MagneticField in base_link, with the declination)")
    compass_units: Literal['deg', 'rad'] = _f('deg', "compass bearing units: 'deg' or 'rad'")
    magnetic_declination_rad: float = _f(
        0.0, 'east-positive magnetic declination: true = magnetic bearing + this (rad)',
        (-math.pi, math.pi))
    use_camera_info: bool = _f(True, 'use camera_info intrinsics to map images to the crop')
    image_topic: str = _f('camera/image_raw', 'sensor_msgs/Image input (sensor-data QoS)')
    camera_info_topic: str = _f('camera/camera_info', 'sensor_msgs/CameraInfo input')
    odom_topic: str = _f('odom', 'nav_msgs/Odometry input (odom -> base_link)')
    imu_topic: str = _f('imu/data', "sensor_msgs/Imu input (heading_source 'imu')")
    compass_topic: str = _f('compass/bearing_deg',
                            "std_msgs/Float64 bearing input (heading_source 'compass')")
    initialpose_topic: str = _f('initialpose', 'PoseWithCovarianceStamped: re-seed the filter')
    global_frame_id: str = _f('map', 'frame of ~/pose and ~/particles')
    odom_frame_id: str = _f('odom', 'odometry frame (for the map -> odom transform)')
    base_frame_id: str = _f('base_link', 'robot base frame')
    max_published_particles: int = _f(500, 'particles published on ~/particles (decimated)',
                                      (0, 100000))
    publish_fix: bool = _f(True, 'publish ~/fix (NavSatFix) when the tile DB is georeferenced')
    tf_broadcast: bool = _f(True, 'broadcast map -> odom on /tf (tf2_msgs/TFMessage, REP-105)')
    transform_tolerance: float = _f(
        1.0, 'post-date map -> odom by this much: how long it stays valid (s, as AMCL)',
        (0.0, 3600.0))
    particle_cloud_type: Literal['nav2', 'pose_array'] = _f(
        'nav2', "~/particles as 'nav2' (nav2_msgs/ParticleCloud, with weights, as AMCL) or "
                "'pose_array' (geometry_msgs/PoseArray)")
    diagnostics_period_s: float = _f(1.0, 'period of /diagnostics (s)', (0.05, 60.0))
    warn_throttle_s: float = _f(5.0, 'minimum time between two warnings of one kind (s)',
                                (0.0, 3600.0))
    torch_threads: int = _f(
        1, 'torch CPU threads for the network (1 is fastest on a small, busy CPU)',
        (1, 256))
    odom_wait_s: float = _f(
        0.5, 'a frame waits up to this long (wall-clock s) for odometry stamped at or after it, '
             'so its update moves the particles all the way to it; 0 measures it at once',
        (0.0, 10.0))
    time_jump_tolerance_s: float = _f(
        0.5, 'a stamp this much older than the previous one is a time jump (reset baseline)',
        (0.0, 3600.0))
    # --- real-robot inputs: compressed images, camera mounting, magnetometer, start-up failure
    image_transport: Literal['raw', 'compressed'] = _f(
        'raw', "'raw' (sensor_msgs/Image on image_topic) or 'compressed' (JPEG/PNG "
               "sensor_msgs/CompressedImage on <image_topic>/compressed)")
    camera_yaw_rad: float = _f(
        0.0, 'camera mounting yaw on base_link, CCW positive (rad; /tf_static overrides it)',
        (-math.pi, math.pi))
    camera_yaw_from_tf: bool = _f(
        True, 'take the mounting yaw from the base_frame_id -> image frame transform on '
              'tf_static_topic when one arrives (needs the tf2_msgs package)')
    tf_static_topic: str = _f('/tf_static', 'tf2_msgs/TFMessage static transforms input')
    magnetometer_topic: str = _f(
        'imu/mag', "sensor_msgs/MagneticField input, tesla (heading_source 'magnetometer')")
    tilt_compensation: bool = _f(
        True, "level the magnetic field with the newest Imu orientation on imu_topic "
              "(heading_source 'magnetometer')")
    exit_on_configure_failure: bool = _f(
        True, 'with autostart: exit with status 1 after a failed configure (else stay up in '
              'the error state, waiting for a lifecycle transition)')

    def __post_init__(self):
        """Cross-field checks (types and ranges are checked when reading the parameters)."""
        for name in ('image_topic', 'odom_topic', 'global_frame_id'):
            if not getattr(self, name):
                raise ConfigError(f'{name} must not be empty')


ARRAY_TYPES = (PT.PARAMETER_DOUBLE_ARRAY, PT.PARAMETER_INTEGER_ARRAY,
               PT.PARAMETER_STRING_ARRAY, PT.PARAMETER_BOOL_ARRAY)


@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: its dotted name, default, ROS type and the dataclass path."""

    name: str
    default: Any
    ptype: int
    descriptor: ParameterDescriptor
    path: tuple[str, ...]
    optional: bool = False


def _unwrap_optional(tp) -> tuple[Any, bool]:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def _ros_type(tp) -> int:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is bool:
        return PT.PARAMETER_BOOL
    if tp is int:
        return PT.PARAMETER_INTEGER
    if tp is float:
        return PT.PARAMETER_DOUBLE
    if tp is str or origin is Literal or getattr(tp, '__name__', '') in ('Path', 'PurePath'):
        return PT.PARAMETER_STRING
    if origin in (tuple, list):
        item = args[0] if args else float
        if all(a in (item, Ellipsis) for a in args):
            return {float: PT.PARAMETER_DOUBLE_ARRAY, int: PT.PARAMETER_INTEGER_ARRAY,
                    str: PT.PARAMETER_STRING_ARRAY, bool: PT.PARAMETER_BOOL_ARRAY}[item]
    raise ConfigError(f'cannot map type {tp} to a ROS parameter')


def _ros_default(value, ptype: int, optional: bool):
    """
    Dataclass default -> a value rclpy accepts for ``ptype``.

    An unset optional (None) becomes '' for strings, NaN for doubles, and an *uninitialised*
    parameter of the right type otherwise (YAML ``[]`` also leaves an array uninitialised).
    """
    if value is None:
        if ptype == PT.PARAMETER_STRING:
            return ''
        if ptype == PT.PARAMETER_DOUBLE:
            return math.nan
        return Parameter.Type(ptype)
    if ptype == PT.PARAMETER_DOUBLE_ARRAY:
        return [float(v) for v in value]
    if ptype in (PT.PARAMETER_INTEGER_ARRAY, PT.PARAMETER_STRING_ARRAY,
                 PT.PARAMETER_BOOL_ARRAY):
        return list(value)
    if ptype == PT.PARAMETER_STRING:
        return str(value)
    if ptype == PT.PARAMETER_DOUBLE:
        return float(value)
    return value


def specs_for(cls, prefix: str = '') -> list[ParamSpec]:
    """One `ParamSpec` per (nested) field of the dataclass ``cls``, names joined with dots."""
    hints = typing.get_type_hints(cls, include_extras=False)
    defaults = cls()
    out = []
    for f in dataclasses.fields(cls):
        name = f'{prefix}.{f.name}' if prefix else f.name
        tp, optional = _unwrap_optional(hints[f.name])
        value = getattr(defaults, f.name)
        if dataclasses.is_dataclass(tp):
            out += specs_for(tp, name)
            continue
        ptype = _ros_type(tp)
        text, rng = f.metadata.get('description'), field_range(f)
        text = text or f'{cls.__name__}.{f.name}'
        if typing.get_origin(tp) is Literal:
            text += f" (one of {', '.join(map(str, typing.get_args(tp)))})"
        if optional:
            text += ' (empty/NaN: unset)'
        d = ParameterDescriptor(name=name, type=ptype, description=text)
        if rng is not None and not optional and None not in rng:   # open end: no range
            if ptype == PT.PARAMETER_INTEGER:
                d.integer_range = [IntegerRange(from_value=int(rng[0]), to_value=int(rng[1]))]
            elif ptype == PT.PARAMETER_DOUBLE:
                d.floating_point_range = [FloatingPointRange(from_value=float(rng[0]),
                                                             to_value=float(rng[1]))]
        out.append(ParamSpec(name, _ros_default(value, ptype, optional), ptype, d,
                             tuple(name.split('.')), optional))
    return out


def _type_hint(spec: ParamSpec) -> str:
    if spec.ptype == PT.PARAMETER_DOUBLE:
        return ' (a double: write e.g. 5.0, not 5)'
    if spec.ptype == PT.PARAMETER_DOUBLE_ARRAY:
        return ' (a list of doubles: write e.g. [1.0, 2.0])'
    return ''


class NodeParameters:
    """Declares the specs on a node at construction; `read` validates them at configure."""

    def __init__(self, node: Node, specs: list[ParamSpec]):
        self.node, self.specs = node, specs
        self.errors: dict[str, str] = {}
        for s in specs:
            try:
                node.declare_parameter(s.name, s.default, s.descriptor)
            except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
                self.errors[s.name] = f'{exc}{_type_hint(s)}'
                node.declare_parameter(s.name, s.default, s.descriptor, ignore_override=True)
        node.add_on_set_parameters_callback(self._on_set)

    def _on_set(self, params):
        for p in params:  # rclpy already enforced type and range; this value is valid
            self.errors.pop(p.name, None)
        return SetParametersResult(successful=True)

    @staticmethod
    def _selected(spec: ParamSpec, root: str | None) -> bool:
        return len(spec.path) == 1 if root is None else spec.path[0] == root

    def values(self, root: str | None = None) -> dict:
        """Nested dict of the current values: top-level fields, or those under ``root``."""
        out: dict = {}
        for s in self.specs:
            try:
                v = self.node.get_parameter(s.name).value
            except ParameterUninitializedException:
                v = None
            if s.optional and (v == '' or v == [] or (isinstance(v, float) and math.isnan(v))):
                v = None
            if not self._selected(s, root):
                continue
            path = s.path if root is None else s.path[1:]
            d = out
            for key in path[:-1]:
                d = d.setdefault(key, {})
            d[path[-1]] = v
        return out

    def read(self, cls, root: str | None = None, exclude: tuple[str, ...] = ()):
        """Build ``cls`` from the parameters; `ConfigError` lists every invalid value."""
        names = {s.name for s in self.specs if self._selected(s, root)}
        errs = [f'{k}: {v}' for k, v in sorted(self.errors.items()) if k in names]
        vals = self.values(root)
        for key in exclude:
            vals.pop(key, None)
        try:
            cfg = from_dict(cls, vals)
        except ConfigError as exc:
            errs.append(str(exc))
            cfg = None
        if errs:
            where = f'{root}.*' if root else 'node'
            raise ConfigError(f'invalid {where} parameter(s): ' + '; '.join(errs))
        return cfg


def localizer_config_class():
    """Return the core `LocalizerConfig` class (imported lazily)."""
    from rewag_ros.localization.localizer import LocalizerConfig
    return LocalizerConfig


def geolocalizer_specs(localizer_cls=None) -> list[ParamSpec]:
    """All parameter specs of the node: node fields + ``localizer.*`` fields."""
    specs = specs_for(GeolocalizerConfig)
    if localizer_cls is not None:
        specs += specs_for(localizer_cls, LOCALIZER_PREFIX)
    return specs


def params_yaml_dict(specs: list[ParamSpec], overrides: dict | None = None,
                     node_name: str = 'geolocalizer') -> dict:
    """
    ``{node_name: {'ros__parameters': {...}}}`` of the spec defaults + dotted ``overrides``.

    Values are in their ROS form (unset optionals as ''/[]), ready for ``--params-file``.
    """
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - {s.name for s in specs})
    if unknown:
        raise ConfigError(f'unknown parameter(s) {unknown}')
    params: dict = {}
    for s in specs:
        d = params
        for key in s.path[:-1]:
            d = d.setdefault(key, {})
        value = overrides.get(s.name, s.default)
        if isinstance(value, Parameter.Type):   # uninitialised optional
            if s.ptype not in ARRAY_TYPES:
                continue
            value = []
        d[s.path[-1]] = value
    return {node_name: {'ros__parameters': params}}


def render_params_yaml(specs: list[ParamSpec], overrides: dict | None = None,
                       node_name: str = 'geolocalizer', header: str = '') -> str:
    """Render a commented ``--params-file`` YAML (each parameter after its description)."""
    import textwrap

    import yaml

    tree = params_yaml_dict(specs, overrides, node_name)[node_name]['ros__parameters']
    docs = {s.name: s.descriptor.description for s in specs}
    lines = [f'# {h}' if h else '#' for h in header.splitlines()]
    lines += [f'{node_name}:', '  ros__parameters:']

    def emit(d: dict, prefix: str, indent: int) -> None:
        pad = ' ' * indent
        for key, value in d.items():
            name = f'{prefix}{key}'
            if isinstance(value, dict):
                lines.append(f'{pad}{key}:')
                emit(value, f'{name}.', indent + 2)
                continue
            if name in docs:
                lines.extend(textwrap.wrap(docs[name], 99, initial_indent=f'{pad}# ',
                                           subsequent_indent=f'{pad}#   '))
            text = yaml.safe_dump({key: value}, default_flow_style=True, width=1000).strip()
            lines.append(pad + text[1:-1].strip())
    emit(tree, '', 4)
    return '\n'.join(lines) + '\n'
