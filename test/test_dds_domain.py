"""`DomainLease`: ROS domain ids that two live runs on one machine cannot share."""

from __future__ import annotations

import subprocess
import sys

import pytest

from rewag_ros.base.errors import RewagError
from rewag_ros.nodes import dds_domain
from rewag_ros.nodes.dds_domain import DomainLease


def test_two_leases_differ_and_a_released_id_is_reused(tmp_path):
    """Concurrent leases get different ids; a released id is the next one handed out."""
    a, b = DomainLease(tmp_path), DomainLease(tmp_path)
    assert a.domain != b.domain
    assert dds_domain.FIRST <= min(a.domain, b.domain) <= max(a.domain, b.domain) <= \
        dds_domain.LAST
    first = a.domain
    a.release()
    a.release()                                   # idempotent
    with DomainLease(tmp_path) as c:
        assert c.domain == first
    b.release()


def test_another_process_holding_an_id_is_skipped(tmp_path):
    """The lock is per machine: an id leased by another process is not handed out here."""
    code = ('import sys, time; from rewag_ros.nodes.dds_domain import DomainLease; '
            f'lease = DomainLease({str(tmp_path)!r}); print(lease.domain, flush=True); '
            'sys.stdin.readline()')
    child = subprocess.Popen([sys.executable, '-c', code], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
    try:
        held = int(child.stdout.readline())
        with DomainLease(tmp_path) as mine:
            assert mine.domain != held
    finally:
        child.communicate('\n', timeout=30)
    with DomainLease(tmp_path) as after:          # the child exited: its id is free again
        assert after.domain == held


def test_exhaustion_says_what_to_do(tmp_path, monkeypatch):
    """When every id is held the error names the range and the lock folder."""
    monkeypatch.setattr(dds_domain, 'FIRST', 7)
    monkeypatch.setattr(dds_domain, 'LAST', 8)
    held = [DomainLease(tmp_path), DomainLease(tmp_path)]
    assert sorted(h.domain for h in held) == [7, 8]
    with pytest.raises(RewagError, match=rf'7\.\.8 are held.*{tmp_path}.*wait'):
        DomainLease(tmp_path)
    held[0].release()
    with DomainLease(tmp_path) as again:
        assert again.domain == held[0].domain
    held[1].release()
