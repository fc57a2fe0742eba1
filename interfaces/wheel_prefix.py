"""
Point the ROS wheels' CMake exports at this Python instead of the wheel build machine's.

The rosidl ``*__rosidl_generator_pyExport.cmake`` files of the PyPI message wheels name the
include directories of the Python and numpy they were built with (``/opt/python/cp311-cp311``).
A package that generates Python bindings against them needs the directories of the Python that
runs this script. Run it with the venv's Python; running it again changes nothing.
"""

import sys
import sysconfig
from pathlib import Path

import numpy

BUILD_PREFIX = '/opt/python/cp311-cp311'


def replacements() -> dict[str, str]:
    """Build-machine directory -> the same directory of this interpreter."""
    ver = f'python{sys.version_info.major}.{sys.version_info.minor}'
    return {
        f'{BUILD_PREFIX}/lib/{ver}/site-packages/numpy/_core/include': numpy.get_include(),
        f'{BUILD_PREFIX}/include/{ver}': sysconfig.get_paths()['include'],
    }


def patch(prefix: Path) -> int:
    """Rewrite every ``share/**/cmake/*Export.cmake`` under ``prefix``; return files changed."""
    changed = 0
    for path in sorted(prefix.glob('share/**/cmake/*Export.cmake')):
        text = path.read_text()
        if BUILD_PREFIX not in text:
            continue
        for old, new in replacements().items():
            text = text.replace(old, new)
        if BUILD_PREFIX in text:
            line = next(ln for ln in text.splitlines() if BUILD_PREFIX in ln)
            sys.exit(f'{path}: unknown build-machine path left after patching: {line.strip()}')
        path.write_text(text)
        changed += 1
    return changed


if __name__ == '__main__':
    n = patch(Path(sys.prefix))
    print(f'wheel_prefix: {n} CMake export file(s) now use {sys.executable}')
