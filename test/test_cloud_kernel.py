"""The compiled cloud loops: the same results as numpy's passes (cluster, motion) and fallbacks."""

import json
import subprocess
import sys

import numpy as np
import pytest

from rewag_ros.base.errors import GeometryError
from rewag_ros.base.frames import wrap_angle
from rewag_ros.localization import point_estimate
from rewag_ros.localization.cloud_kernel import cluster_weights, move
from rewag_ros.localization.point_estimate import DENSE_CELLS, point_weights


def _bincount_cluster(xy, w, cell_m):
    """Bin densely in numpy: one bincount over the bounding box's cell keys."""
    i = np.floor(xy[:, 0] / cell_m)
    j = np.floor(xy[:, 1] / cell_m)
    i -= i.min()
    j -= j.min()
    ny = int(j.max()) + 1
    k = int(np.argmax(np.bincount((i * ny + j).astype(np.int64), weights=w)))
    near = (np.abs(i - k // ny) <= 1) & (np.abs(j - k % ny) <= 1)
    return np.where(near, w, 0.0)


def _cloud(seed):
    g = np.random.default_rng(seed)
    n = int(g.integers(1, 3000))
    xy = g.normal(g.uniform(-5e3, 5e3, 2), [1.0, 20.0, 300.0, 2000.0][seed % 4], (n, 2))
    if seed % 3 == 0:                     # on a grid: many particles share cells, ties
        xy = np.round(xy / 20.0) * 20.0 + 5.0
    w = g.random(n) ** 4
    if seed % 5 == 0:
        w[g.random(n) < 0.5] = 0.0        # particles of -inf log-weight
        w[0] = max(w[0], 1e-3)
    if seed % 7 == 0:
        w[:] = 1.0                        # equal weights: the heaviest cell by count only
    return xy, w / w.sum()


@pytest.mark.parametrize('seed', range(120))
def test_compiled_cluster_equals_numpy_binning(seed, monkeypatch):
    xy, w = _cloud(seed)
    kept = cluster_weights(xy, w, 20.0, DENSE_CELLS)
    assert kept is not None
    ref = _bincount_cluster(xy, w, 20.0)
    assert np.array_equal(kept, ref)                 # same cell, same weights, bit for bit
    got = point_weights('cluster', xy, w, 20.0)
    monkeypatch.setattr(point_estimate, 'DENSE_CELLS', 0)     # every cloud through np.unique
    assert np.array_equal(point_weights('cluster', xy, w, 20.0), got)
    assert got.sum() == pytest.approx(1.0)


def test_far_particle_falls_back_to_the_occupied_cells():
    g = np.random.default_rng(3)
    xy = np.vstack([g.normal(100.0, 5.0, (500, 2)), [[1e9, -1e9]]])
    w = np.full(501, 1.0 / 501)
    assert cluster_weights(xy, w, 20.0, DENSE_CELLS) is None
    wp = point_weights('cluster', xy, w, 20.0)
    assert wp[-1] == 0.0 and wp.sum() == pytest.approx(1.0)
    assert np.linalg.norm(wp @ xy - 100.0) < 10.0    # the pose is the dense cluster's


def test_non_finite_positions_are_refused():
    xy = np.zeros((10, 2))
    xy[4, 1] = np.nan
    with pytest.raises(GeometryError, match='finite'):
        point_weights('cluster', xy, np.full(10, 0.1), 20.0)


@pytest.mark.parametrize('seed', range(12))
def test_compiled_motion_step_equals_numpy(seed):
    g = np.random.default_rng(seed)
    n = int(g.integers(1, 5000))
    xy = g.normal(0.0, 1e4, (n, 2))
    eps = (g.standard_normal(n) * 0.06).astype(np.float32)
    c, s = np.cos(eps), np.sin(eps)
    d = g.normal(0.0, 3.0, 2)
    heading = float(g.choice([np.pi - 1e-3, -np.pi, 0.3, 3 * np.pi]))
    noise = (g.standard_normal((n, 2)) * 0.1).astype(np.float32) if seed % 2 else \
        np.zeros((0, 2), np.float32)
    moved, headings = move(xy, c, s, d, noise, heading, eps)
    ref = np.empty_like(xy)
    ref[:, 0] = xy[:, 0] + c * d[0] - s * d[1]
    ref[:, 1] = xy[:, 1] + s * d[0] + c * d[1]
    if len(noise):
        ref += noise
    assert np.array_equal(moved, ref)
    assert np.array_equal(headings, wrap_angle(heading + eps.astype(np.float64)))
    assert np.all((headings >= -np.pi) & (headings < np.pi))


_FIRST_UPDATE = """
import json
import numpy as np
from rewag_ros.localization import cloud_kernel
from rewag_ros.localization.motion import MotionModel
from rewag_ros.localization.particle_filter import ParticleFilter
cloud_kernel.compile_kernel()
signatures = [len(loop.signatures) for loop in cloud_kernel._compiled()]
pf = ParticleFilter((0.0, 0.0, 500.0, 400.0), 2000, motion=MotionModel(0.02, 0.01),
                    resample_threshold=1.0, resampler='systematic', alpha_slow=0.0,
                    alpha_fast=0.0, roughening_m=0.0, converged_spread_m=60.0,
                    init_sampler='random', seed=0)
for distance in (0.0, 5.0):                        # the motion step without and with noise
    pf.predict(np.array([distance, 0.0]), distance, 0.3)
    assert pf.update(-np.sum((pf.xy - 250.0) ** 2, axis=1) / 2e4)
    pf.estimate()
print(json.dumps([signatures, [len(loop.signatures) for loop in cloud_kernel._compiled()]]))
"""


def test_compile_kernel_leaves_nothing_to_compile_in_an_update():
    # a fresh interpreter: the other tests here compile the loops for their own calls
    out = subprocess.run([sys.executable, '-c', _FIRST_UPDATE], capture_output=True, text=True,
                         timeout=300, check=True).stdout
    warmed, after = json.loads(out)
    assert warmed == after == [1, 1, 1]       # one signature per loop, none added by the update
