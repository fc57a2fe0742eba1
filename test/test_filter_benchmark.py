"""`rewag bench filter` runs and reports the fast path against the per-particle baselines."""

import json

from rewag_ros.cli.main import main as rewag
from rewag_ros.model import ModelConfig, build_model, save_model


def test_bench_filter_smoke(tmp_path):
    weights = save_model(build_model(ModelConfig(backbone='tiny')), tmp_path / 'w.safetensors')
    out = tmp_path / 'bench.json'
    assert rewag(['bench', 'filter', '--weights', str(weights), '--particles', '3000',
                  '--grid', '32', '--repeats', '2', '--subset-head', '20', '--subset-full', '2',
                  '--out', str(out)]) == 0
    r = json.loads(out.read_text())
    assert r['particles'] == 3000 and r['db']['tiles'] == 32 * 32
    for case in ('spread_900m', 'converged_20m'):
        assert r['fast'][case]['update_ms'] > 0
    assert r['fast']['converged_20m']['unique_tiles'] < r['fast']['spread_900m']['unique_tiles']
    # The batched exact path must beat calling the head (and the whole net) per particle.
    assert r['ratio_head_per_particle_vs_fast'] > 1
    assert r['ratio_full_network_vs_fast'] > r['ratio_head_per_particle_vs_fast']
    assert r['float16_similarity_error']['max_abs'] < 5e-3
    assert r['target_ms'] == 10.0
    assert r['meets_target'] == {k: r['fast'][k]['update_ms'] <= 10.0 for k in r['fast']}
