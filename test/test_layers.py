"""
The package is layered: a module imports only from its own layer or the layers below it.

Every import statement of every module counts, including the ones inside functions (a lazy
import is still a dependency). ROS (rclpy, message packages) is imported only by ``nodes`` and
above, and every module below ``nodes`` really imports with ROS made unimportable.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / 'rewag_ros'

# lowest first; a module of layer i may import layers 0..i
LAYERS = ('base', 'io', 'model', 'train', 'localization', 'maps', 'evaluation', 'sim', 'nodes',
          'tools', 'cli')
ROS_FREE = LAYERS[:LAYERS.index('nodes')]
ROS_ROOTS = ('rclpy', 'std_msgs', 'sensor_msgs', 'nav_msgs', 'geometry_msgs', 'std_srvs',
             'diagnostic_msgs', 'rosgraph_msgs', 'builtin_interfaces', 'lifecycle_msgs',
             'tf2_ros', 'tf2_msgs', 'nav2_msgs')


def imported_modules(path: Path, root: Path = PACKAGE) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``path``, relative ones resolved."""
    tree = ast.parse(path.read_text(), str(path))
    here = ['rewag_ros', *path.relative_to(root).with_suffix('').parts]
    if here[-1] == '__init__':
        here = here[:-1] + ['__init__']
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[:-node.level]
                name = '.'.join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ''
            out.append((node.lineno, name))
            # `from rewag_ros import maps` names a package too
            out += [(node.lineno, f'{name}.{a.name}') for a in node.names
                    if name == 'rewag_ros' and not a.name.startswith('_')]
    return out


def layer_of(module: str) -> str | None:
    """Layer of ``rewag_ros.<layer>...`` (``None`` for the top-level package)."""
    parts = module.split('.')
    return parts[1] if len(parts) > 1 and parts[0] == 'rewag_ros' else None


def violations(root: Path = PACKAGE) -> list[str]:
    """Every upward (or unknown-layer) import and every ROS import below ``nodes``."""
    bad = []
    for path in sorted(root.rglob('*.py')):
        rel = path.relative_to(root)
        if len(rel.parts) == 1:          # rewag_ros/__init__.py
            continue
        own = rel.parts[0]
        if own not in LAYERS:
            bad.append(f'{rel}: package {own!r} is not in a layer {LAYERS}')
            continue
        for line, name in imported_modules(path, root):
            dep = layer_of(name)
            if dep is not None and (dep not in LAYERS or LAYERS.index(dep) > LAYERS.index(own)):
                bad.append(f'{rel}:{line}: {own} imports {name} (layer {dep!r} is above)')
            if own in ROS_FREE and name.split('.')[0] in ROS_ROOTS:
                bad.append(f'{rel}:{line}: {own} imports ROS ({name})')
    return bad


def test_every_import_goes_down():
    """No module imports a layer above its own (lazily or not), no ROS below ``nodes``."""
    assert violations() == []


def test_planted_upward_import_is_caught(tmp_path):
    """A lazy upward import planted in a copy of the tree is reported (the check really checks)."""
    import shutil
    copy = tmp_path / 'rewag_ros'
    shutil.copytree(PACKAGE, copy, ignore=shutil.ignore_patterns('__pycache__'))
    target = copy / 'localization' / 'measurement.py'
    target.write_text(target.read_text() + '\n\ndef _planted():\n'
                      '    from rewag_ros.nodes import conversions  # noqa\n')
    line = len(target.read_text().splitlines())
    want = (f"localization/measurement.py:{line}: localization imports rewag_ros.nodes "
            f"(layer 'nodes' is above)")
    assert violations(copy) == [want]


def test_modules_are_small():
    """One concept per module: every module of the package stays under 400 lines."""
    big = [f'{p.relative_to(PACKAGE)}: {n} lines' for p in sorted(PACKAGE.rglob('*.py'))
           if (n := len(p.read_text().splitlines())) >= 400]
    assert not big, big


def test_argparse_only_in_cli():
    """Command-line parsing lives in the CLI layer (and the nodes' own entry points)."""
    allowed = {'cli', 'nodes', 'tools'}
    bad = [f'{p.relative_to(PACKAGE)}' for p in PACKAGE.rglob('*.py')
           if len(p.relative_to(PACKAGE).parts) > 1
           and p.relative_to(PACKAGE).parts[0] not in allowed
           and any(n == 'argparse' for _, n in imported_modules(p))]
    assert bad == []


BLOCK_ROS = r'''
import importlib, pkgutil, sys

class BlockROS:
    """Meta-path finder making rclpy and ROS message packages unimportable."""
    BLOCKED = {roots}

    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in self.BLOCKED:
            raise ImportError(f'{name} blocked by test')
        return None

sys.meta_path.insert(0, BlockROS())
import rewag_ros.{pkg} as pkg
names = [m.name for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.')]
for name in names:
    importlib.import_module(name)
loaded = sorted(m for m in sys.modules if m.split('.')[0] in BlockROS.BLOCKED)
assert not loaded, loaded
print(len(names) + 1)
'''.replace('{roots}', repr(ROS_ROOTS))


@pytest.mark.parametrize('pkg', ROS_FREE)
def test_imports_without_rclpy(pkg):
    """Every module of the layer imports while rclpy and message packages are unimportable."""
    out = subprocess.run([sys.executable, '-c', BLOCK_ROS.replace('{pkg}', pkg)],
                         capture_output=True, text=True, timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    assert int(out.stdout.split()[-1]) >= 1


def test_block_is_effective():
    """The blocker really blocks rclpy (so the test above proves something)."""
    code = BLOCK_ROS.split('import rewag_ros')[0] + 'import rclpy\n'
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60, check=False)
    assert out.returncode != 0 and 'blocked by test' in out.stderr
