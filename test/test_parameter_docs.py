"""The node YAML and the doc/node.md parameter table are generated from the config fields."""

from __future__ import annotations

import dataclasses

import pytest
import yaml
from conftest import REPO_ROOT

from rewag_ros.base.errors import ConfigError
from rewag_ros.localization.localizer import LocalizerConfig
from rewag_ros.nodes import parameter_docs as docs
from rewag_ros.nodes.parameters import GeolocalizerConfig


def test_committed_files_match_the_fields():
    """config/geolocalizer.yaml and the doc/node.md table are what the fields generate."""
    assert docs.stale(REPO_ROOT) == [], 'stale generated files: run rewag params --write'


def test_every_field_is_documented_once_from_its_metadata():
    """Each field is one table row and one YAML entry, with the field's own description."""
    table = docs.table_markdown(docs.node_specs())
    fields = [(f'localizer.{f.name}', f) for f in dataclasses.fields(LocalizerConfig)]
    fields += [(f.name, f) for f in dataclasses.fields(GeolocalizerConfig)]
    for name, f in fields:
        rows = [r for r in table.splitlines() if r.startswith(f'| `{name}` |')]
        assert len(rows) == 1, name
        assert f.metadata['description'] and f.metadata['description'] in rows[0], name
    row = next(r for r in table.splitlines() if '`localizer.resample_threshold`' in r)
    assert '| double | `0.1` | [0, 1] |' in row
    params = yaml.safe_load(docs.yaml_text(docs.node_specs()))['geolocalizer']['ros__parameters']
    assert params['localizer']['resample_threshold'] == LocalizerConfig().resample_threshold


def test_a_changed_field_makes_the_files_stale(tmp_path, monkeypatch):
    """Editing a field's description without regenerating is caught; --write fixes it."""
    for rel in (docs.YAML_FILE, docs.DOC_FILE):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text((REPO_ROOT / rel).read_text())
    assert docs.stale(tmp_path) == []
    specs = docs.node_specs()
    i = next(k for k, s in enumerate(specs) if s.name == 'localizer.measurement_sigma')
    specs[i].descriptor.description = 'a new description'
    monkeypatch.setattr(docs, 'node_specs', lambda: specs)
    assert sorted(docs.stale(tmp_path)) == sorted([tmp_path / docs.YAML_FILE,
                                                   tmp_path / docs.DOC_FILE])
    docs.write(tmp_path)
    assert docs.stale(tmp_path) == []
    assert 'a new description' in (tmp_path / docs.DOC_FILE).read_text()
    prose = (REPO_ROOT / docs.DOC_FILE).read_text().split(docs.BEGIN)[0]
    assert (tmp_path / docs.DOC_FILE).read_text().startswith(prose)   # prose kept


def test_missing_markers_are_an_error():
    """A doc without the markers says which markers it needs."""
    with pytest.raises(ConfigError, match='parameters:begin'):
        docs.doc_text('# no table here\n', docs.node_specs())
