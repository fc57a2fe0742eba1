"""
Generated parameter documentation: ``config/geolocalizer.yaml`` and the table in ``doc/node.md``.

Both are rendered from the node's parameter specs, i.e. from the fields of `GeolocalizerConfig`
and `LocalizerConfig` (`rewag_ros.base.config.param`: default, range, description), so each is
written once. ``rewag params --write`` (or ``make params``) regenerates both files after a field
changes; ``rewag params --check`` lists the files that differ from what the fields generate (the
staleness test runs it). In ``doc/node.md`` only the lines between `BEGIN` and `END` are
generated; the prose around them is hand-written.
"""

from __future__ import annotations

import math
from pathlib import Path

from rcl_interfaces.msg import ParameterType as PT

from rewag_ros.base.errors import ConfigError
from rewag_ros.nodes.parameters import (
    ParamSpec,
    geolocalizer_specs,
    localizer_config_class,
    render_params_yaml,
)

BEGIN = '<!-- parameters:begin -->'
END = '<!-- parameters:end -->'
YAML_FILE = Path('config') / 'geolocalizer.yaml'
DOC_FILE = Path('doc') / 'node.md'
YAML_HEADER = ('Parameters of the rewag_ros geolocalizer node:\n'
               '  geolocalizer --ros-args --params-file config/geolocalizer.yaml\n'
               '(ros2 run rewag_ros geolocalizer ... on a colcon install). Generated from the '
               'fields of\nGeolocalizerConfig and LocalizerConfig by `rewag params --write`; '
               'doc/node.md has the table.')
TYPE_NAMES = {PT.PARAMETER_BOOL: 'bool', PT.PARAMETER_INTEGER: 'int',
              PT.PARAMETER_DOUBLE: 'double', PT.PARAMETER_STRING: 'string',
              PT.PARAMETER_DOUBLE_ARRAY: 'double[]', PT.PARAMETER_INTEGER_ARRAY: 'int[]',
              PT.PARAMETER_STRING_ARRAY: 'string[]', PT.PARAMETER_BOOL_ARRAY: 'bool[]'}


def node_specs() -> list[ParamSpec]:
    """Every parameter of the geolocalizer: node fields, then ``localizer.*``."""
    return geolocalizer_specs(localizer_config_class())


def _default(spec: ParamSpec) -> str:
    v = spec.default
    if spec.optional and (not isinstance(v, (bool, int, float, str, list))
                          or v == '' or (isinstance(v, float) and math.isnan(v))):
        return 'unset'
    if isinstance(v, bool):
        return f'`{str(v).lower()}`'
    if isinstance(v, str):
        return f'`{v}`' if v else "`''`"
    return f'`{v}`'


def _range(spec: ParamSpec) -> str:
    d = spec.descriptor
    for r in list(d.integer_range) + list(d.floating_point_range):
        return f'[{r.from_value:g}, {r.to_value:g}]'
    return ''


def _description(spec: ParamSpec) -> str:
    return spec.descriptor.description.replace('|', '\\|')


def table_markdown(specs: list[ParamSpec]) -> str:
    """Render the parameter table (one row per parameter) as Markdown."""
    rows = ['| parameter | type | default | range | description |',
            '| --- | --- | --- | --- | --- |']
    rows += [f'| `{s.name}` | {TYPE_NAMES[s.ptype]} | {_default(s)} | {_range(s)} | '
             f'{_description(s)} |' for s in specs]
    return '\n'.join(rows) + '\n'


def yaml_text(specs: list[ParamSpec]) -> str:
    """Render the commented ``--params-file`` YAML of the defaults."""
    return render_params_yaml(specs, header=YAML_HEADER)


def doc_text(current: str, specs: list[ParamSpec], where: str = str(DOC_FILE)) -> str:
    """Return ``current`` with the lines between `BEGIN` and `END` replaced by the table."""
    if current.count(BEGIN) != 1 or current.count(END) != 1 or \
            current.index(BEGIN) > current.index(END):
        raise ConfigError(f'{where} must hold the markers {BEGIN} and {END} once each, in this '
                          f'order, around the generated parameter table')
    head, rest = current.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f'{head}{BEGIN}\n{table_markdown(specs)}{END}{tail}'


def generated(root: str | Path) -> dict[Path, str]:
    """
    Return ``{path: text}`` of every generated file under the source tree ``root``.

    An installed share directory has no ``doc/``: there only the YAML is generated.
    """
    root, specs = Path(root), node_specs()
    out = {root / YAML_FILE: yaml_text(specs)}
    doc = root / DOC_FILE
    if doc.is_file():
        out[doc] = doc_text(doc.read_text(), specs, str(doc))
    return out


def stale(root: str | Path) -> list[Path]:
    """Return the generated files under ``root`` whose text differs from the fields'."""
    return [p for p, text in generated(root).items()
            if not p.is_file() or p.read_text() != text]


def write(root: str | Path) -> list[Path]:
    """Regenerate the files under ``root``; return the ones that changed."""
    changed = stale(root)
    for path, text in generated(root).items():
        if path in changed:
            path.write_text(text)
    return changed


__all__ = ['BEGIN', 'END', 'doc_text', 'generated', 'node_specs', 'stale', 'table_markdown',
           'write', 'yaml_text']
