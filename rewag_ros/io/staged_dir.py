"""`staged_dir`: write an output folder in a hidden sibling and rename it into place at the end."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def staged_dir(out: Path) -> Iterator[Path]:
    """
    Yield a fresh sibling folder of ``out``; on success it becomes ``out``.

    An empty ``out`` is replaced (callers refuse a non-empty one first). On any error the
    sibling is removed, so a failed write leaves nothing that a later step would read.
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f'.{out.name}.', dir=out.parent))
    try:
        yield tmp
        if out.exists():
            out.rmdir()
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
