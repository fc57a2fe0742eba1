"""Run metrics on hand-made trajectories."""

import numpy as np
import pytest

from rewag_ros.base.errors import ShapeError
from rewag_ros.evaluation.metrics import (
    convergence_step,
    position_errors,
    run_metrics,
    summarize_timings,
)


def test_errors_and_convergence_on_hand_made_run():
    truth = np.array([[0, 0], [10, 0], [20, 0], [30, 0]], float)
    est = truth + np.array([[300, 400], [30, 40], [0, -6], [3, 4]], float)
    spread = np.array([900.0, 70.0, 59.0, 20.0])
    m = run_metrics(est, truth, spread, threshold_m=60.0)
    assert m.error_m == [500.0, 50.0, 6.0, 5.0]
    assert m.steps == 4 and m.final_error_m == 5.0 and m.final_std_m == 20.0
    assert m.mean_error_m == pytest.approx(561 / 4)
    assert m.converged_step == 3  # third update is the first with spread < 60
    assert m.mean_error_after_convergence_m == pytest.approx(5.5)
    assert m.localized and m.localized_step == 2     # error < 60 from update 2 to the end
    assert not m.wrong_lock and m.wrong_lock_updates == 0
    d = m.to_dict()
    assert d['converged_step'] == 3 and d['std_m'][0] == 900.0 and d['localized_step'] == 2
    assert d['wrong_lock'] is False


def test_lock_onto_a_wrong_place_is_converged_but_not_localized():
    truth = np.zeros((4, 2))
    est = np.array([[900, 0], [600, 0], [640, 0], [20, 0]], float)
    m = run_metrics(est, truth, [500.0, 8.0, 5.0, 5.0], threshold_m=60.0)
    assert m.converged_step == 2              # spread small at update 2 ...
    assert m.localized_step == 4              # ... but only right from update 4
    assert m.localized
    assert m.wrong_lock and m.wrong_lock_updates == 2   # updates 2 and 3: tight and 600 m off
    wrong = run_metrics(est[:3], truth[:3], [500.0, 8.0, 5.0], threshold_m=60.0)
    assert wrong.converged_step == 2 and not wrong.localized and wrong.localized_step is None
    assert wrong.wrong_lock


def test_localized_step_needs_the_error_to_stay_low_to_the_end():
    truth = np.zeros((5, 2))
    est = np.array([[900, 0], [10, 0], [300, 0], [10, 0], [5, 0]], float)
    m = run_metrics(est, truth, [500.0, 300.0, 200.0, 100.0, 80.0], threshold_m=60.0)
    assert m.localized_step == 4              # not 2: the error left 60 m at update 3
    assert m.converged_step is None and not m.wrong_lock   # a wide cloud is no wrong lock


def test_never_converged_is_none():
    assert convergence_step([100.0, 90.0, 61.0], 60.0) is None
    m = run_metrics(np.zeros((2, 2)), np.ones((2, 2)), [80.0, 70.0], 60.0)
    assert m.converged_step is None and m.mean_error_after_convergence_m is None
    assert m.final_error_m == pytest.approx(np.sqrt(2))


def test_shapes_checked_and_timings():
    with pytest.raises(ShapeError):
        position_errors(np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(ShapeError):
        run_metrics(np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(2), 60.0)
    t = summarize_timings([0.010, 0.020, 0.030])
    assert t['median_ms'] == pytest.approx(20.0) and t['max_ms'] == pytest.approx(30.0)
    assert position_errors([[3.0, 4.0]], [[0.0, 0.0]])[0] == 5.0
