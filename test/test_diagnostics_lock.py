"""/diagnostics carries the lock state of the estimate (global_search | tracking | lost)."""

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus

from rewag_ros.localization.particle_filter import Estimate
from rewag_ros.nodes.diagnostics import Health, values_of


def _estimate(state, converged, spread):
    return Estimate(mean=np.zeros(2), cov=np.eye(2) * spread ** 2 / 2, yaw=0.0,
                    spread_m=spread, converged=converged, ess=100.0, n_particles=1000,
                    state=state)


def test_diagnostics_report_the_localization_state():
    h = Health()
    h.state = 'active'
    for state, converged, level in (('global_search', False, DiagnosticStatus.WARN),
                                    ('tracking', True, DiagnosticStatus.OK),
                                    ('lost', False, DiagnosticStatus.WARN)):
        h.updated(0.01, 0.01, _estimate(state, converged, 5.0 if converged else 300.0), False)
        msg = h.to_msg(Time(), 'test')
        values = values_of(msg)
        assert values['localization'] == state
        assert values['converged'] == ('true' if converged else 'false')
        assert msg.status[0].level == level
        if not converged:
            assert state in msg.status[0].message
