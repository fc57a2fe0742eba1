"""
README.md and the reference pages stay in sync with the code they describe.

- README.md is at most 300 lines;
- every ``rewag <subcommand>`` shown (in code blocks or inline code) exists in the CLI registry and
  every ``--flag`` after it is accepted by that subcommand's parser; the same for ``bag_player``
  flags, ``geolocalizer ... -p NAME:=...`` parameters and ``make <target>``;
- every node parameter named in a parameter or topic table, and every ``localizer.*`` name, is
  declared by the node; every ``~/name`` topic or service is created by the node;
- every relative link in README.md and doc/*.md resolves to a file (and a heading for ``#anchor``);
- no work-log words (rounds, sessions, issue numbers, times of day, machine load) and no machine
  paths in README.md, doc/*.md, config/*.yaml, models/*.yaml, and no table cell of 80+ words.
"""

from __future__ import annotations

import argparse
import functools
import itertools
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / 'README.md'
DOCS = sorted((ROOT / 'doc').glob('*.md'))
PROSE = [README, *DOCS]
CONFIGS = sorted((ROOT / 'config').glob('*.yaml')) + sorted((ROOT / 'models').glob('*.yaml'))

# Names the rclpy LifecycleNode creates itself.
LIFECYCLE_SERVICES = {'~/change_state', '~/get_state', '~/get_available_states',
                      '~/get_available_transitions', '~/get_transition_graph',
                      '~/transition_event'}
WORKLOG = [
    re.compile(r'(^|[^A-Za-z0-9_.])/(work|root)/'),
    re.compile(r'\b(round[- ]?[0-9]|session|issue [0-9]|issue item)', re.IGNORECASE),
    re.compile(r'\b[0-2]?[0-9]:[0-5][0-9] UTC\b'),
    re.compile(r'load average', re.IGNORECASE),
]
MAX_CELL_WORDS = 80
SHELL_PREFIX = {'do', 'then', 'else', 'time', 'exec', '$', '(', '{'}


def _fenced_and_inline(text: str) -> tuple[list[str], list[str]]:
    """Return (lines of fenced code blocks with continuations joined, inline code spans)."""
    blocks, prose, code = [], [], None
    for line in text.splitlines():
        if line.lstrip().startswith('```'):
            code = [] if code is None else blocks.extend(_join(code))
            continue
        (prose if code is None else code).append(line)
    inline = [m.group(1).replace('\n', ' ')
              for m in re.finditer(r'`([^`]+)`', '\n'.join(prose))]
    return blocks, inline


def _join(lines: list[str]) -> list[str]:
    out, cur = [], ''
    for line in lines:
        if line.rstrip().endswith('\\'):
            cur += line.rstrip()[:-1] + ' '
            continue
        out.append(cur + line)
        cur = ''
    return out + ([cur] if cur else [])


def _tokens(cmd: str) -> list[str]:
    cmd = re.sub(r'(^|\s)#.*$', '', cmd)           # shell comment
    try:
        return shlex.split(cmd)
    except ValueError:
        return cmd.split()


def _commands(text: str) -> list[list[str]]:
    blocks, inline = _fenced_and_inline(text)
    out = []
    for cmd in blocks + inline:
        for part in re.split(r'&&|;|\|\||\|', cmd):
            toks = _tokens(part)
            if toks:
                out.append(toks)
    return out


def _after(toks: list[str], prog: str) -> list[list[str]]:
    """Arguments of ``prog`` (or a path ending in ``/prog``) when the command runs it."""
    i = 0
    while i < len(toks) and (toks[i] in SHELL_PREFIX or re.fullmatch(r'[A-Z_]+=\S*', toks[i])):
        i += 1
    if i < len(toks) and (toks[i] == prog or toks[i].endswith('/' + prog)):
        return [toks[i + 1:]]
    return []


@functools.cache
def _rewag_parser() -> argparse.ArgumentParser:
    from rewag_ros.cli.main import build_parser
    return build_parser()


def _subparsers(p: argparse.ArgumentParser) -> dict:
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices
    return {}


def _flags(args: list[str]) -> list[str]:
    return [a.split('=', 1)[0].strip('[]') for a in args if a.startswith('--')]


def _readme() -> str:
    return README.read_text()


def test_readme_is_at_most_300_lines():
    n = len(_readme().splitlines())
    assert n <= 300, f'README.md has {n} lines (at most 300)'


def test_composed_readme_sources_are_gone():
    assert not (ROOT / 'doc' / 'compose_readme.py').exists()
    assert not (ROOT / 'doc' / 'readme_head.md').exists()


@pytest.mark.parametrize('path', PROSE, ids=lambda p: p.name)
def test_rewag_commands_and_flags_exist(path):
    from rewag_ros.cli.main import COMMANDS
    parser, bad = _rewag_parser(), []
    for toks in _commands(path.read_text()):
        for args in _after(toks, 'rewag'):
            p, used = parser, []
            while args and _subparsers(p) and not args[0].startswith('-'):
                word = args[0]
                if word not in _subparsers(p):
                    if re.fullmatch(r'[a-z][a-z-]*', word):
                        bad.append(f'rewag {" ".join(used + [word])}: no such subcommand')
                    break
                p, used, args = _subparsers(p)[word], used + [word], args[1:]
            if used and used[0] not in COMMANDS:
                bad.append(f'rewag {used[0]}: not in COMMANDS')
            for flag in _flags(args):
                if flag not in p._option_string_actions:
                    bad.append(f'rewag {" ".join(used)}: unknown flag {flag}')
    assert not bad, f'{path.name}: ' + '; '.join(sorted(set(bad)))


@pytest.mark.parametrize('path', PROSE, ids=lambda p: p.name)
def test_bag_player_flags_exist(path):
    from rewag_ros.nodes.bag_player import add_arguments
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    bad = [f'bag_player: unknown flag {f}'
           for toks in _commands(path.read_text()) for args in _after(toks, 'bag_player')
           for f in _flags(args[:args.index('--ros-args')] if '--ros-args' in args else args)
           if f not in parser._option_string_actions]
    assert not bad, f'{path.name}: ' + '; '.join(sorted(set(bad)))


@functools.cache
def _param_names() -> set[str]:
    from rewag_ros.nodes.parameters import geolocalizer_specs, localizer_config_class
    return {s.name for s in geolocalizer_specs(localizer_config_class())}


@functools.cache
def _param_defaults() -> dict:
    from rewag_ros.nodes.parameters import geolocalizer_specs, localizer_config_class
    return {s.name: s.default for s in geolocalizer_specs(localizer_config_class())}


def _tables(text: str) -> list[list[list[str]]]:
    """Markdown tables as lists of rows of cells (header first, separator row dropped)."""
    tables, cur = [], []
    for line in text.splitlines() + ['']:
        if line.strip().startswith('|'):
            cells = [c.strip() for c in line.strip().strip('|').split('|')]
            if not all(re.fullmatch(r':?-+:?', c) for c in cells if c):
                cur.append(cells)
        elif cur:
            tables.append(cur)
            cur = []
    return tables


def _code_names(cell: str) -> list[str]:
    return re.findall(r'`([^`]+)`', cell)


@pytest.mark.parametrize('path', PROSE, ids=lambda p: p.name)
def test_node_parameters_named_exist(path):
    text, names, bad = path.read_text(), _param_names(), []
    for table in _tables(text):
        head = [h.lower() for h in table[0]]
        cols = [i for i, h in enumerate(head) if h.startswith('parameter')]
        for row in table[1:]:
            for i in cols:
                for name in _code_names(row[i]) if i < len(row) else []:
                    for part in re.split(r'\s*/\s*', name):
                        full = part if part in names else f'localizer.{part}'
                        if full not in names:
                            bad.append(name)
    for span in re.findall(r'`([^`]+)`', text):
        for name in re.findall(r'(?<![\w./])(localizer\.(?!py\b)[a-z_]+)', span):
            if name not in names:
                bad.append(name)
    for toks in _commands(text):
        for args in _after(toks, 'geolocalizer'):
            for a, b in itertools.pairwise(args):
                if a == '-p' and b.split(':=')[0] not in names:
                    bad.append(b.split(':=')[0])
    assert not bad, f'{path.name}: undeclared parameter(s) {sorted(set(bad))}'


def test_readme_topic_table_matches_the_parameter_defaults():
    defaults, seen = _param_defaults(), 0
    for table in _tables(_readme()):
        head = [h.lower() for h in table[0]]
        if head[:2] != ['topic', 'parameter']:
            continue
        for row in table[1:]:
            topic, param = _code_names(row[0])[0], _code_names(row[1])[0]
            assert defaults.get(param) == topic, (param, topic)
            seen += 1
    assert seen >= 5


@pytest.mark.parametrize('path', PROSE, ids=lambda p: p.name)
def test_node_topics_and_services_named_exist(path):
    src = '\n'.join(p.read_text() for p in (ROOT / 'rewag_ros' / 'nodes').glob('*.py'))
    names = set(re.findall(r'`(~/[a-z_]+)`', path.read_text())) - LIFECYCLE_SERVICES
    bad = [n for n in sorted(names) if f"'{n}'" not in src and f'"{n}"' not in src]
    assert not bad, f'{path.name}: not created by the node: {bad}'


def test_make_targets_exist():
    makefile = (ROOT / 'Makefile').read_text()
    targets = set(re.findall(r'^([A-Za-z][\w-]*):', makefile, re.MULTILINE))
    bad = {args[0] for toks in _commands(_readme()) for args in _after(toks, 'make')
           if args and not args[0].startswith('-') and args[0] not in targets}
    assert not bad, f'make targets not in the Makefile: {sorted(bad)}'


def _slug(heading: str) -> str:
    text = re.sub(r'[`*_]', '', heading.strip().lower())
    return re.sub(r'[^a-z0-9 -]', '', text).replace(' ', '-')


def _anchors(path: Path) -> set[str]:
    return {_slug(m.group(1)) for m in re.finditer(r'^#+\s+(.*)$', path.read_text(), re.MULTILINE)}


@pytest.mark.parametrize('path', PROSE, ids=lambda p: p.name)
def test_relative_links_resolve(path):
    bad = []
    text = re.sub(r'```.*?```', '', path.read_text(), flags=re.DOTALL)
    for target in re.findall(r'\]\(([^)\s]+)\)', text):
        if re.match(r'[a-z]+:', target):
            continue
        file, _, anchor = target.partition('#')
        dest = (path.parent / file) if file else path
        if not dest.exists() or (anchor and dest.suffix == '.md'
                                 and anchor not in _anchors(dest)):
            bad.append(target)
    assert not bad, f'{path.name}: broken links {bad}'


@pytest.mark.parametrize('path', PROSE + CONFIGS, ids=lambda p: p.name)
def test_no_work_log_or_machine_paths(path):
    bad = [f'{i}: {line.strip()[:100]}'
           for i, line in enumerate(path.read_text().splitlines(), 1)
           if any(p.search(line) for p in WORKLOG)]
    assert not bad, f'{path.relative_to(ROOT)}:\n' + '\n'.join(bad)


@pytest.mark.parametrize('path', PROSE, ids=lambda p: p.name)
def test_table_cells_are_short(path):
    long = [cell[:60] + '…' for table in _tables(path.read_text()) for row in table
            for cell in row if len(cell.split()) >= MAX_CELL_WORDS]
    assert not long, f'{path.name}: table cells of {MAX_CELL_WORDS}+ words: {long}'
