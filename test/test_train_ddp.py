"""DDP smoke test: 2 CPU processes (gloo on 127.0.0.1) train a few steps under torchrun."""

import json
import os
import socket
import subprocess
import sys
import time

from model_fixtures import TRAIN_YAML, make_vigor_fixture

from rewag_ros.model import load_model


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def test_ddp_two_cpu_processes(tmp_path):
    """torch.distributed.run --nproc_per_node=2 runs `rewag train` unchanged, in < 60 s."""
    make_vigor_fixture(tmp_path / 'data')
    (tmp_path / 'cfg.yaml').write_text(TRAIN_YAML + 'steps_per_epoch: 2\n')
    env = dict(os.environ, GLOO_SOCKET_IFNAME='lo', OMP_NUM_THREADS='1',
               MASTER_ADDR='127.0.0.1')
    cmd = [sys.executable, '-m', 'torch.distributed.run', '--nnodes', '1',
           '--nproc_per_node', '2', '--master_addr', '127.0.0.1',
           '--master_port', str(_free_port()), '-m', 'rewag_ros.cli.main', 'train',
           '--data', str(tmp_path / 'data'), '--config', str(tmp_path / 'cfg.yaml'),
           '--out', str(tmp_path / 'run'), '--no-progress']
    t0 = time.monotonic()
    res = subprocess.run(cmd, check=False, env=env, capture_output=True, text=True, timeout=120)
    took = time.monotonic() - t0
    assert res.returncode == 0, res.stderr[-3000:]
    assert took < 60.0, f'DDP smoke test took {took:.1f} s'
    metrics = json.loads((tmp_path / 'run' / 'metrics.json').read_text())
    assert metrics['world_size'] == 2 and len(metrics['history']) == 2
    assert load_model(tmp_path / 'run' / 'model.safetensors').cfg.variant == 'rewag'
