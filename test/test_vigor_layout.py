"""The VIGOR layout helpers: names, split lines, offsets and panorama columns."""

import numpy as np
import pytest

from rewag_ros.base.errors import DataError
from rewag_ros.io.vigor import (
    VIGOR_MPP_640,
    DatasetInfo,
    PairLabel,
    delta_px_to_offset_m,
    offset_m_to_delta_px,
    pano_bearing_of_column,
    pano_column_of_bearing,
    pano_name,
    parse_pano_name,
    parse_satellite_name,
    read_split,
    satellite_name,
    write_split,
)

REAL_LINE = ('-0AaBbCc,41.88,-87.63,.jpg satellite_41.8801_-87.6302.png 12.5 -3.25 '
             'satellite_41.8804_-87.6302.png 300.5 -3.25 satellite_41.8801_-87.6305.png '
             '12.5 310.0 satellite_41.8804_-87.6305.png 300.5 310.0')


def test_names_round_trip():
    """Panorama and satellite names carry their coordinates exactly as VIGOR spells them."""
    name = pano_name('sim000042', 60.1234567, 24.9876543)
    assert name.endswith(',.jpg') and name.count(',') == 3
    pid, lat, lon = parse_pano_name(name)
    assert pid == 'sim000042'
    assert (lat, lon) == (pytest.approx(60.1234567), pytest.approx(24.9876543))
    assert parse_satellite_name(satellite_name(-33.5, 151.25)) == (-33.5, 151.25)
    assert parse_pano_name('-0AaBbCc,41.88,-87.63,.jpg') == ('-0AaBbCc', 41.88, -87.63)
    with pytest.raises(DataError):
        parse_pano_name('foo.jpg')
    with pytest.raises(DataError):
        pano_name('a,b', 0, 0)


def test_split_line_round_trip(tmp_path):
    """A real-format split line parses and formats back; files round-trip."""
    label = PairLabel.from_line(REAL_LINE)
    assert label.sats[0] == 'satellite_41.8801_-87.6302.png'
    assert np.allclose(label.deltas_px[2], [12.5, 310.0])
    again = PairLabel.from_line(label.to_line())
    assert again.sats == label.sats and np.allclose(again.deltas_px, label.deltas_px)
    path = write_split(tmp_path / 'splits' / 'Chicago' / 'same_area_balanced_train.txt',
                       [label, again])
    assert len(read_split(path)) == 2
    (tmp_path / 'bad.txt').write_text(REAL_LINE + '\nonly three fields\n')
    with pytest.raises(DataError, match='bad.txt:2'):
        read_split(tmp_path / 'bad.txt')


def test_offsets_and_columns():
    """VIGOR deltas are (-north, -east) pixels; panorama centre column faces north."""
    d = offset_m_to_delta_px([[3.0, 4.0]], 0.5)
    assert np.allclose(d, [[-8.0, -6.0]])
    assert np.allclose(delta_px_to_offset_m(d, 0.5), [[3.0, 4.0]])
    w = 512
    assert pano_bearing_of_column(w / 2 - 0.5, w) == pytest.approx(0.0)
    assert pano_bearing_of_column(3 * w / 4 - 0.5, w) == pytest.approx(90.0)
    us = np.arange(w)
    assert np.allclose(pano_column_of_bearing(pano_bearing_of_column(us, w), w), us)


def test_dataset_info(tmp_path):
    """Real VIGOR falls back to the per-city resolutions; synthetic info round-trips."""
    info = DatasetInfo.read(tmp_path)
    assert info.mpp == VIGOR_MPP_640 and info.footprint_m('Chicago') == pytest.approx(71.20768)
    DatasetInfo({'Sim1': 0.25}, {'Sim1': 256}, 'rewag_sim').write(tmp_path, {'seed': 1})
    info = DatasetInfo.read(tmp_path)
    assert info.footprint_m('Sim1') == 64.0 and info.source == 'rewag_sim'
