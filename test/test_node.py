"""geolocalizer in its own process over loopback DDS: lifecycle, initialpose, services, params."""

from __future__ import annotations

import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from ros_helpers import (
    Listener,
    diag_values,
    private_domain,
    start_geolocalizer,
)
from sensor_msgs.msg import Image
from std_msgs.msg import Float64
from std_srvs.srv import Empty

from rewag_ros.nodes import conversions as cv
from rewag_ros.nodes.geolocalizer import POSE_QOS


def _cloud(listener) -> np.ndarray:
    msg = listener.got['/geolocalizer/particles'][-1][1]
    return np.array([[p.position.x, p.position.y] for p in msg.poses])


def test_initialpose_reinitialize_and_nomotion_update(tmp_path, request, tiny_assets):
    """An initialpose re-seeds; reinitialize spreads; request_nomotion_update runs one update."""
    weights, db = tiny_assets
    domain = private_domain()
    lis = Listener(domain)
    node = start_geolocalizer(domain, tmp_path, {
        'weights_path': str(weights), 'db_path': str(db), 'localizer.particles': 2000,
        'max_published_particles': 400, 'diagnostics_period_s': 0.2,
        'particle_cloud_type': 'pose_array'})
    try:
        lis.subscribe(DiagnosticArray, '/diagnostics')
        lis.subscribe(PoseArray, '/geolocalizer/particles', qos_profile_sensor_data)
        lis.subscribe(PoseWithCovarianceStamped, '/geolocalizer/pose', POSE_QOS)
        init = lis.publisher(PoseWithCovarianceStamped, '/initialpose')
        img = lis.publisher(Image, '/camera/image_raw')
        odom = lis.publisher(Odometry, '/odom')
        compass = lis.publisher(Float64, '/compass/bearing_deg')
        assert lis.spin_until(lambda: diag_values(lis).get('state') == 'active', 30), \
            node.output()
        d = diag_values(lis)
        assert d['frames_used'] == '0'

        # --- initialpose: a Gaussian around (420, 150) with 5 m std
        lis.spin_until(lambda: init.get_subscription_count() > 0, 10)
        n0 = len(lis.got['/geolocalizer/particles'])
        init.publish(cv.initialpose_msg(420.0, 150.0, 0.0, np.eye(2) * 25.0, 0.1))
        # the cloud published at activation can still arrive after n0 was read (best effort,
        # a loaded machine): wait for the re-seeded cloud, not for any newer one
        lis.spin_until(lambda: len(lis.got['/geolocalizer/particles']) > n0 and np.allclose(
            _cloud(lis).mean(axis=0), [420.0, 150.0], atol=2.0), 10)
        assert lis.spin_until(lambda: len(lis.got['/geolocalizer/particles']) > n0, 10)
        cloud = _cloud(lis)
        assert len(cloud) == 400
        np.testing.assert_allclose(cloud.mean(axis=0), [420.0, 150.0], atol=2.0)
        assert 3.5 < cloud.std(axis=0).mean() < 6.5

        # --- reinitialize_global_localization: uniform over the 600 m square (std ~173 m)
        n0 = len(lis.got['/geolocalizer/particles'])
        assert lis.call(Empty, '/geolocalizer/reinitialize_global_localization') is not None
        assert lis.spin_until(lambda: len(lis.got['/geolocalizer/particles']) > n0, 10)
        cloud = _cloud(lis)
        assert np.all(cloud.std(axis=0) > 120.0), cloud.std(axis=0)
        assert cloud.min() >= 0.0 and cloud.max() <= 600.0

        # --- first frame: heading + odometry, then an image -> first update runs
        frame = cv.image_to_msg(np.full((96, 128, 3), 120, np.uint8), cv.sec_to_stamp(1.0))
        lis.spin_until(lambda: odom.get_subscription_count() > 0
                       and compass.get_subscription_count() > 0
                       and img.get_subscription_count() > 0, 10)
        compass.publish(Float64(data=45.0))
        odom.publish(cv.odometry_msg(1.0, 0.0, 0.0, 0.0))
        lis.spin_for(0.3)
        img.publish(frame)
        assert lis.spin_until(lambda: len(lis.got['/geolocalizer/pose']) >= 1, 15), \
            node.output()
        pose = lis.got['/geolocalizer/pose'][-1][1]
        assert cv.stamp_to_sec(pose.header.stamp) == 1.0
        assert pose.header.frame_id == 'map'
        c = np.asarray(pose.pose.covariance).reshape(6, 6)
        assert c[0, 0] > 0 and c[1, 1] > 0
        # compass bearing 45 deg (north-east) = ENU yaw 45 deg
        mean, _ = cv.pose_covariance_from_msg(pose)
        assert mean[2] == pytest.approx(np.pi / 4, abs=0.05)
        assert 0.0 < c[5, 5] < 0.05

        # --- a second frame without motion: no update
        frame.header.stamp = cv.sec_to_stamp(2.0)
        img.publish(frame)
        lis.spin_for(1.0)
        assert len(lis.got['/geolocalizer/pose']) == 1

        # --- request_nomotion_update: one update on the newest frame
        assert lis.call(Empty, '/geolocalizer/request_nomotion_update') is not None
        assert lis.spin_until(lambda: len(lis.got['/geolocalizer/pose']) >= 2, 15)
        assert cv.stamp_to_sec(lis.got['/geolocalizer/pose'][-1][1].header.stamp) == 2.0
        assert lis.spin_until(lambda: diag_values(lis).get('nomotion_updates') == '1', 5)
        d = diag_values(lis)
        assert d['frames_used'] == '2' and d['reinitializations'] == '2', d
    finally:
        code = node.stop()
        lis.close()
    assert code == 0, node.output()
    assert 'Traceback' not in node.output()


def test_bad_parameters_fail_configure_clearly(tmp_path, request, tiny_assets):
    """Bad values fail configure naming each; fixed at runtime, the node configures."""
    weights, db = tiny_assets
    domain = private_domain()
    lis = Listener(domain)
    node = start_geolocalizer(domain, tmp_path, {
        'weights_path': str(weights), 'db_path': str(db), 'localizer.particles': 0,
        'magnetic_declination_rad': 'east', 'diagnostics_period_s': 0.2,
        'exit_on_configure_failure': False})
    try:
        lis.subscribe(DiagnosticArray, '/diagnostics')
        assert lis.spin_until(lambda: diag_values(lis).get('state') == 'error', 30), \
            node.output()
        out = node.output()
        assert 'configure failed' in out
        assert 'magnetic_declination_rad' in out and 'localizer.particles' in out, out
        assert node.p.poll() is None      # still running, reporting the error
        # fix both values at runtime (`ros2 param set`), then configure + activate
        req = SetParameters.Request(parameters=[
            Parameter('magnetic_declination_rad', value=0.1).to_parameter_msg(),
            Parameter('localizer.particles', value=500).to_parameter_msg()])
        res = lis.call(SetParameters, '/geolocalizer/set_parameters', request=req)
        assert res is not None and all(r.successful for r in res.results), res
        for tid in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
            req = ChangeState.Request(transition=Transition(id=tid))
            res = lis.call(ChangeState, '/geolocalizer/change_state', request=req)
            assert res is not None and res.success, node.output()
        assert lis.spin_until(lambda: diag_values(lis).get('state') == 'active', 10)
    finally:
        node.stop()
        lis.close()


def test_autostart_configure_failure_exits_nonzero(tmp_path, tiny_assets):
    """A missing weights file: one clear error line, then exit status 1 within 10 s."""
    _, db = tiny_assets
    t0 = time.monotonic()
    node = start_geolocalizer(private_domain(), tmp_path, {
        'weights_path': str(tmp_path / 'missing.safetensors'), 'db_path': str(db)})
    try:
        code = node.wait(timeout=10.0)
    finally:
        node.stop()
    out = node.output()
    assert code == 1 and time.monotonic() - t0 < 10.0, out
    errors = [line for line in out.splitlines() if 'ERROR' in line]
    assert len(errors) == 1 and 'configure failed' in errors[0], out
    assert 'missing.safetensors' in errors[0] and 'Traceback' not in out, out


def test_road_prior_parameter_and_off_road_initialpose_warning(tmp_path, request, tiny_assets):
    """With road_prior: always the cloud starts on the roads; an off-road pose is kept, logged."""
    import shutil

    from rewag_ros.maps.drivable import DrivableConfig, from_segments

    weights, db = tiny_assets
    db_copy = tmp_path / 'db_roads'
    shutil.copytree(db, db_copy)
    # one 20 m wide east-west road at y = 300 across the 600 m square
    from_segments(np.array([[0.0, 300.0]]), np.array([[600.0, 300.0]]), np.array([10.0]),
                  (0.0, 0.0, 600.0, 600.0), DrivableConfig(mpp=1.0, margin_m=0.0)).save(db_copy)
    domain = private_domain()
    lis = Listener(domain)
    node = start_geolocalizer(domain, tmp_path, {
        'weights_path': str(weights), 'db_path': str(db_copy), 'localizer.particles': 2000,
        'localizer.road_prior': 'always', 'max_published_particles': 400,
        'particle_cloud_type': 'pose_array'})
    try:
        lis.subscribe(PoseArray, '/geolocalizer/particles', qos_profile_sensor_data)
        init = lis.publisher(PoseWithCovarianceStamped, '/initialpose')
        assert lis.call(Empty, '/geolocalizer/reinitialize_global_localization',
                        timeout=30.0) is not None, node.output()
        assert lis.spin_until(lambda: len(lis.got['/geolocalizer/particles']) > 0, 10)
        cloud = _cloud(lis)
        assert np.all(np.abs(cloud[:, 1] - 300.0) <= 11.0), cloud[:, 1].min()
        assert cloud[:, 0].std() > 120.0                       # uniform along the road
        lis.spin_until(lambda: init.get_subscription_count() > 0, 10)
        n0 = len(lis.got['/geolocalizer/particles'])
        init.publish(cv.initialpose_msg(100.0, 500.0, 0.0, np.eye(2) * 4.0, 0.1))
        # a cloud of the earlier re-initialisation may still arrive first: wait for this one
        assert lis.spin_until(lambda: len(lis.got['/geolocalizer/particles']) > n0 and np.allclose(
            _cloud(lis).mean(axis=0), [100.0, 500.0], atol=1.0), 10), _cloud(lis).mean(axis=0)
        assert lis.spin_until(lambda: 'could not be placed on the drivable map'
                              in node.output(), 5), node.output()
    finally:
        code = node.stop()
        lis.close()
    assert code == 0, node.output()
    assert 'Traceback' not in node.output()
