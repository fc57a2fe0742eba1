"""
Compose README.md from ``doc/readme_head.md`` and the per-area notes in ``doc/*.md``.

Headings of the notes are demoted one level (outside code blocks) and their relative links are
re-rooted at ``doc/``. Run ``python doc/compose_readme.py`` after editing a note.
"""

import re
from pathlib import Path

DOC = Path(__file__).resolve().parent
SECTIONS = ('sim_world', 'sim_drive', 'model', 'filter', 'city', 'node')


def demoted(text: str) -> str:
    """Demote markdown headings outside fenced code, re-root relative links at doc/."""
    lines, code = [], False
    for ln in text.splitlines(keepends=True):
        if ln.startswith('```'):
            code = not code
        lines.append('#' + ln if not code and ln.startswith('#') else ln)
    out = ''.join(lines)
    out = re.sub(r'\]\((?!https?:|#|/)([^)]+)\)', lambda m: f'](doc/{m.group(1)})', out)
    return out if out.endswith('\n') else out + '\n'


def compose() -> str:
    """Return the README text."""
    parts = [(DOC / 'readme_head.md').read_text()]
    for name in SECTIONS:
        parts += [demoted((DOC / f'{name}.md').read_text()), '\n']
    return ''.join(parts).rstrip('\n') + '\n'


if __name__ == '__main__':
    (DOC.parent / 'README.md').write_text(compose())
