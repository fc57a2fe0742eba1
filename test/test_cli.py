"""The ``rewag`` command: registry, help, errors; one config path (defaults < YAML < flags)."""

import dataclasses
import math
import subprocess
import sys
import types
import typing

import pytest
import yaml

from rewag_ros.base.config import field_range, from_dict, to_dict
from rewag_ros.base.errors import ConfigError
from rewag_ros.cli import db as db_cli
from rewag_ros.cli import demo as demo_cli
from rewag_ros.cli import eval as eval_cli
from rewag_ros.cli import sim as sim_cli
from rewag_ros.cli import train as train_cli
from rewag_ros.cli.main import COMMANDS, build_parser
from rewag_ros.cli.main import main as rewag


def test_help_lists_every_registered_command():
    """``rewag --help`` documents each subcommand of the registry."""
    out = subprocess.run([sys.executable, '-m', 'rewag_ros.cli.main', '--help'],
                         capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    for name in COMMANDS:
        assert name in out.stdout
    assert 'unavailable' not in out.stdout, out.stdout


def test_info_prints_share_dir(capsys):
    """``rewag info`` reports the share dir holding the node config."""
    assert rewag(['info']) == 0
    assert 'geolocalizer.yaml (present)' in capsys.readouterr().out


def test_a_closed_pipe_ends_the_command_without_a_traceback():
    """``rewag info | head -1``: the reader leaves early; no BrokenPipeError traceback."""
    code = ('import sys, time; time.sleep(2); '
            'from rewag_ros.cli.main import main; sys.exit(main(["info"]))')
    proc = subprocess.Popen([sys.executable, '-c', code],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()                  # before the command prints its first line
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert 'Traceback' not in err and 'BrokenPipe' not in err, err


def test_unknown_command_fails(capsys):
    """An unknown subcommand exits non-zero with argparse's message."""
    with pytest.raises(SystemExit) as exc:
        rewag(['frobnicate'])
    assert exc.value.code == 2 and 'invalid choice' in capsys.readouterr().err


# subcommand -> (its required arguments, the function resolving its config from the namespace)
SUBCOMMANDS = {
    'eval': (['eval', '--db', 'db', '--weights', 'w', '--bag', 'bag', '--out', 'o'],
             lambda ns: eval_cli.resolve_config(ns, 1)[0]),
    'db build': (['db', 'build', '--weights', 'w', '--world', 'x', '--out', 'o'],
                 db_cli.resolve_config),
    'db drivable': (['db', 'drivable', '--world', 'x', '--db', 'd'], db_cli.resolve_config),
    'sim world': (['sim', 'world', '--out', 'o'], sim_cli.resolve_config),
    'sim pairs': (['sim', 'pairs', '--world', 'x', '--out', 'o'], sim_cli.resolve_config),
    'sim drive': (['sim', 'drive', '--world', 'x', '--out', 'o'], sim_cli.resolve_config),
    'train': (['train', '--data', 'd', '--out', 'o'], train_cli.resolve_config),
}
# Values a generic change cannot guess (a choice that needs another field, a closed set).
CONSISTENT = {
    'LocalizerConfig': {'measurement_tiles': 4, 'alpha_slow': 0.05, 'alpha_fast': 0.5},
    'ModelConfig': {'backbone': 'vgg16', 'sat_px': 256, 'ground_w': 256, 'ground_h': 128,
                    'variant': 'wag', 'head': 'linear', 'pose_features': 'products'},
    'WorldConfig': {'size_km': 2.5},
    'DbBuildConfig': {'cover': 'inside', 'bands': [3, 2, 1], 'bounds': [0.0, 0.0, 90.0, 80.0]},
    'IdealPosteriorConfig': {'grid_phase': 'truth'},
    'PairsConfig': {'on_road_fraction': 0.5, 'test_fraction': 0.3},
    'EvalConfig': {'init': 'uniform'},
    'TrainConfig': {'device': 'cpu'},
}
# Fields left at their default: the only valid value (nothing else is implemented), or one that
# excludes another changed field (ideal_posterior needs init: offset; it has its own test).
ONLY_DEFAULT = {'RobotStyleConfig.camera_xyz_m', 'EvalConfig.ideal_posterior'}


def _unwrap(tp):
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0]
    return tp


def _other(value, tp, rng):
    """Return a valid value of type ``tp`` other than ``value`` (within ``rng`` if given)."""
    tp = _unwrap(tp)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Literal:
        return next(a for a in args if a != value)
    if tp is bool:
        return not value
    if tp in (int, float):
        lo, hi = (rng or (None, None))
        base = 1 if value is None else value
        for cand in (base + 1, base * 0.5 if tp is float else base - 1, lo, hi):
            if cand is not None and cand != value and (lo is None or cand >= lo) and \
                    (hi is None or cand <= hi) and not (isinstance(cand, float) and
                                                        math.isinf(cand)):
                return tp(cand)
        raise AssertionError(f'no other value for {value!r} in {rng}')
    if tp is str:
        return f'{value or ""}other'
    if origin in (tuple, list):
        if args and args[-1] is not Ellipsis:
            return [_other(v, a, None) for v, a in zip(value or [None] * len(args), args)]
        return [_other(None, args[0] if args else int, None) for _ in range(2)]
    if origin is dict or tp is dict:
        return {'other': 1}
    raise AssertionError(f'no rule for {tp}')


def non_default(cls, obj=None) -> dict:
    """Return a mapping with a changed, valid value for every leaf field of ``obj`` (a ``cls``)."""
    hints, obj, out = typing.get_type_hints(cls), cls() if obj is None else obj, {}
    for f in dataclasses.fields(cls):
        tp = _unwrap(hints[f.name])
        if f'{cls.__name__}.{f.name}' in ONLY_DEFAULT:
            continue
        if dataclasses.is_dataclass(tp):
            out[f.name] = non_default(tp, getattr(obj, f.name))
        else:
            out[f.name] = _other(getattr(obj, f.name), hints[f.name], field_range(f))
    out.update(CONSISTENT.get(cls.__name__, {}))
    return out


def _leaves(d, prefix=''):
    for k, v in d.items():
        if isinstance(v, dict) and v and k != 'camera':
            yield from _leaves(v, f'{prefix}{k}.')
        else:
            yield f'{prefix}{k}', v


def _parse(argv):
    return build_parser().parse_args(argv)


@pytest.mark.parametrize('name', sorted(SUBCOMMANDS))
def test_every_yaml_key_survives_the_cli(name, tmp_path):
    """A --config YAML changing every field comes out unchanged when no flag is given."""
    argv, resolve = SUBCOMMANDS[name]
    cls = type(resolve(_parse(argv)))
    data = non_default(cls)
    expected = to_dict(from_dict(cls, data))
    defaults = dict(_leaves(to_dict(cls())))
    kept = {name.split('.')[1] for name in ONLY_DEFAULT}
    same = [k for k, v in _leaves(expected) if defaults.get(k) == v and
            k.split('.')[-1] not in kept]
    assert not same, f'{cls.__name__}: the YAML must change every field, not {same}'
    path = tmp_path / 'config.yaml'
    path.write_text(yaml.safe_dump(data))
    got = resolve(_parse(argv + ['--config', str(path)]))
    assert to_dict(got) == expected


def test_a_given_flag_wins_and_a_flag_not_given_keeps_the_yaml(tmp_path):
    """`rewag eval`: the YAML's heading_source/seed survive; --particles given overrides it."""
    path = tmp_path / 'eval.yaml'
    path.write_text('heading_source: imu\nmax_updates: 7\ninit: uniform\n'
                    'localizer: {particles: 1234, seed: 5}\n')
    argv = SUBCOMMANDS['eval'][0] + ['--config', str(path)]
    cfg = eval_cli.resolve_config(_parse(argv + ['--particles', '99']), 1)[0]
    assert (cfg.localizer.particles, cfg.localizer.seed) == (99, 5)
    assert (cfg.heading_source, cfg.max_updates, cfg.init) == ('imu', 7, 'uniform')
    cfg = eval_cli.resolve_config(_parse(argv + ['--no-plots', '--init', 'pose']), 1)[0]
    assert not cfg.plots and cfg.init == 'pose' and cfg.localizer.particles == 1234
    cfg, inits = eval_cli.resolve_config(_parse(argv + ['--init-offset-m', '600',
                                                        '--init-std-m', '300']), 1)
    assert (cfg.init_offset_m, cfg.init_std_m, inits) == (600.0, 300.0, None)
    _, inits = eval_cli.resolve_config(_parse(argv + ['--init-offset-m', '600', '700']), 2)
    assert inits == [(600.0, 900.0), (700.0, 900.0)]
    with pytest.raises(ConfigError, match='init: uniform'):
        eval_cli.resolve_config(_parse(argv + ['--init-offset-m', '-1']), 1)
    db_yaml = tmp_path / 'db.yaml'
    db_yaml.write_text('batch_size: 8\nbounds: [0, 0, 100, 100]\ntile_size_m: 60.0\n')
    db_argv = SUBCOMMANDS['db build'][0] + ['--config', str(db_yaml)]
    assert db_cli.resolve_config(_parse(db_argv)).bounds == (0.0, 0.0, 100.0, 100.0)
    assert db_cli.resolve_config(_parse(db_argv + ['--batch-size', '4'])).batch_size == 4
    assert db_cli.resolve_config(_parse(db_argv)).batch_size == 8


def test_demo_and_train_flags_set_only_what_is_given():
    """`rewag demo` and `rewag train` start from their dataclass defaults, flags on top."""
    from rewag_ros.tools.demo import DemoConfig
    assert demo_cli.resolve_config(_parse(['demo'])) == DemoConfig()
    cfg = demo_cli.resolve_config(_parse(['demo', '--init-std-m', '300', '--particles', '500']))
    assert (cfg.init_std_m, cfg.particles, cfg.drive_seed) == (300.0, 500, 9001)
    cfg = train_cli.resolve_config(_parse(['train', '--data', 'd', '--out', 'o', '--epochs',
                                           '2', '1', '--variant', 'wag']))
    assert (cfg.epochs_triplet, cfg.epochs_trinomial, cfg.model.variant) == (2, 1, 'wag')


def test_demo_with_other_weights_builds_their_db_in_its_output(tmp_path):
    """`rewag demo --weights W` embeds the demo world with W under <out>/db, not in place."""
    import hashlib

    from rewag_ros.base.paths import default_paths
    from rewag_ros.maps.tile_db import TileDatabase
    from rewag_ros.model import load_model
    from rewag_ros.tools.demo import DemoConfig, prepare

    bundled = default_paths()['demo_db']

    def digest():
        return {f.name: hashlib.sha256(f.read_bytes()).hexdigest()
                for f in sorted(bundled.iterdir()) if f.is_file()}

    before = digest()
    fast = default_paths()['model'].with_name('rewag_fast.safetensors')
    weights, db_dir, _ = prepare(DemoConfig(weights=str(fast), drive_length_m=20.0), tmp_path)
    assert (weights, db_dir) == (fast, tmp_path / 'db')
    TileDatabase.open(db_dir, model=load_model(fast))          # embedded by the given weights
    assert digest() == before


def test_help_shows_the_field_defaults_and_descriptions(capsys):
    """Flag help comes from the config field: its description and its default."""
    with pytest.raises(SystemExit):
        rewag(['eval', '--help'])
    flat = ' '.join(capsys.readouterr().out.split())
    assert 'number of particles (30,000 in the paper) (default: 30000)' in flat
    assert '--init {uniform,offset,pose}' in flat and '(default: offset)' in flat
