"""
``geolocalizer``: lifecycle node running the ReWAG particle filter on live camera + odometry.

A thin adapter over `rewag_ros.localization.localizer.Localizer` (the same update code path as
``rewag eval``): subscription callbacks validate and convert messages (`conversions`) and hand
them to one worker thread (`scheduler.Mailbox`), which applies odometry/heading, runs a filter
update on the NEWEST frame once the robot moved ``localizer.update_min_d`` / turned
``localizer.update_min_a`` (or on ``~/request_nomotion_update``) and publishes ``~/pose``,
``~/particles`` and ``~/fix``. Callbacks never wait for an update. ``/diagnostics`` reports rates,
latency, ESS, spread and every rejected input by kind and reason. Topics, parameters and services
are documented in ``doc/node.md``.

Lifecycle: *configure* reads and validates the parameters, loads the weights and the tile DB
and creates the ROS interfaces; *activate* starts processing. ``autostart`` (default true) walks
the node to *active* by itself.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import (
    DurabilityPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from sensor_msgs.msg import CameraInfo, Image, Imu, NavSatFix
from std_msgs.msg import Float64
from std_srvs.srv import Empty

from rewag_ros.base.errors import ConfigError, RewagError
from rewag_ros.nodes import conversions as cv
from rewag_ros.nodes.diagnostics import Health, Throttle
from rewag_ros.nodes.localizer_factory import build_localizer
from rewag_ros.nodes.parameters import (
    LOCALIZER_PREFIX,
    GeolocalizerConfig,
    NodeParameters,
    geolocalizer_specs,
    localizer_config_class,
)
from rewag_ros.nodes.scheduler import Frame, Mailbox

try:  # map -> odom is only broadcast where tf2_ros exists (not on the PyPI-only install)
    from tf2_ros import TransformBroadcaster
except ImportError:  # pragma: no cover - depends on the installation
    TransformBroadcaster = None

POSE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
INPUT_QOS = QoSProfile(depth=100)


class Geolocalizer(LifecycleNode):
    """The geolocalizer lifecycle node (see the module docstring)."""

    def __init__(self, node_name: str = 'geolocalizer', **kwargs):
        super().__init__(node_name, **kwargs)
        self.health = Health()
        try:
            loc_cls = localizer_config_class()
        except ImportError as exc:
            loc_cls, self._loc_import_error = None, str(exc)
        self._loc_cls = loc_cls
        self.params = NodeParameters(self, geolocalizer_specs(loc_cls))
        self.cfg: GeolocalizerConfig | None = None
        self.localizer = None
        self.geo = None                 # LocalTangentPlane of a georeferenced DB
        self._active = False
        self._have_heading = False
        self._last_odom_t: float | None = None
        self._last_image_t: float | None = None
        self._K: np.ndarray | None = None
        self._K_size: tuple[int, int] | None = None
        self._entities: list = []
        self._odom_pose: tuple[float, float, float] | None = None   # newest applied (x, y, yaw)
        self._tf = None
        self._worker: threading.Thread | None = None
        self._mail: Mailbox | None = None
        self._throttle = Throttle(self.get_parameter('warn_throttle_s').value)
        self._cb_inputs = MutuallyExclusiveCallbackGroup()
        self._cb_misc = MutuallyExclusiveCallbackGroup()
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        period = float(self.get_parameter('diagnostics_period_s').value)
        self._diag_timer = self.create_timer(period, self._publish_diagnostics,
                                             callback_group=self._cb_misc)
        if self.get_parameter('autostart').value:
            self.trigger_configure()
            if self.health.state == 'inactive':
                self.trigger_activate()

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Validate parameters, load weights + tile DB, create the ROS interfaces."""
        try:
            if self._loc_cls is None:
                raise ConfigError('rewag_ros.localization.localizer is not importable: '
                                  f'{self._loc_import_error}')
            errors, cfg, loc_cfg = [], None, None
            try:
                cfg = self.params.read(GeolocalizerConfig)
            except ConfigError as exc:
                errors.append(str(exc))
            try:
                loc_cfg = self.params.read(self._loc_cls, root=LOCALIZER_PREFIX)
            except ConfigError as exc:
                errors.append(str(exc))
            if errors:
                raise ConfigError(' | '.join(errors))
            t0 = time.monotonic()
            self.localizer, self.geo = build_localizer(cfg, loc_cfg)
            self.get_logger().info(f'loaded model + tile DB in {time.monotonic() - t0:.1f} s; '
                                   f'{self.localizer.estimate().n_particles} particles')
        except Exception as exc:  # noqa: BLE001 - a corrupt file must not kill the node
            msg = str(exc) if isinstance(exc, RewagError) else f'{type(exc).__name__}: {exc}'
            self.health.state, self.health.message = 'error', msg
            self.get_logger().error(f'configure failed: {msg}')
            return TransitionCallbackReturn.FAILURE
        self.cfg = cfg
        self._throttle = Throttle(cfg.warn_throttle_s)
        self._mail = Mailbox()
        self._make_interfaces(cfg)
        self._worker = threading.Thread(target=self._work, name='geolocalizer-filter',
                                        daemon=True)
        self._worker.start()
        self.health.state = 'inactive'
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Start processing inputs."""
        ret = super().on_activate(state)
        self._active = True
        self.health.state = 'active'
        self._publish_cloud(cv.sec_to_stamp(self._last_image_t or 0.0))
        return ret

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop processing (inputs are counted as rejected 'inactive')."""
        self._active = False
        self.health.state = 'inactive'
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Release the filter, the model and the ROS interfaces."""
        self._teardown()
        self.health.state = 'unconfigured'
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the worker and release everything."""
        self._teardown()
        self.health.state = 'finalized'
        return super().on_shutdown(state)

    def _teardown(self) -> None:
        self._active = False
        if self._mail is not None:
            self._mail.stop()
        if self._worker is not None:
            self._worker.join(timeout=30.0)
        for kind, ent in self._entities:
            getattr(self, f'destroy_{kind}')(ent)
        self._entities, self._worker, self._mail, self.localizer = [], None, None, None

    def _make_interfaces(self, cfg: GeolocalizerConfig) -> None:
        def sub(msg_type, topic, cb, qos=INPUT_QOS):
            s = self.create_subscription(msg_type, topic, cb, qos,
                                         callback_group=self._cb_inputs)
            self._entities.append(('subscription', s))

        sub(Image, cfg.image_topic, self._on_image, qos_profile_sensor_data)
        if cfg.use_camera_info:
            sub(CameraInfo, cfg.camera_info_topic, self._on_camera_info, qos_profile_sensor_data)
        sub(Odometry, cfg.odom_topic, self._on_odom)
        if cfg.heading_source == 'imu':
            sub(Imu, cfg.imu_topic, self._on_imu)
        else:
            sub(Float64, cfg.compass_topic, self._on_compass)
        sub(PoseWithCovarianceStamped, cfg.initialpose_topic, self._on_initialpose)
        self._pose_pub = self.create_lifecycle_publisher(PoseWithCovarianceStamped, '~/pose',
                                                         POSE_QOS)
        self._cloud_pub = self.create_lifecycle_publisher(PoseArray, '~/particles',
                                                          qos_profile_sensor_data)
        self._fix_pub = self.create_lifecycle_publisher(NavSatFix, '~/fix', 10)
        for p in (self._pose_pub, self._cloud_pub, self._fix_pub):
            self._entities.append(('lifecycle_publisher', p))
        for name, cb in (('~/reinitialize_global_localization', self._srv_reinit),
                         ('~/request_nomotion_update', self._srv_nomotion)):
            self._entities.append(('service', self.create_service(
                Empty, name, cb, callback_group=self._cb_misc)))
        self._tf = None
        if cfg.tf_broadcast and TransformBroadcaster is not None:
            self._tf = TransformBroadcaster(self)
        elif cfg.tf_broadcast:
            self.get_logger().info('tf2_ros is not installed: map -> odom is not broadcast '
                                   '(use ~/pose)')

    # ------------------------------------------------------------------ input callbacks
    def _reject(self, kind: str, reason: str, detail: str = '') -> None:
        n = self.health.reject(kind, reason)
        if self._throttle.ready(f'{kind}.{reason}'):
            self.get_logger().warning(f'rejected {kind} ({reason}, {n} so far): {detail}')

    def _accept(self, kind: str) -> bool:
        self.health.receive(kind)
        if not self._active:
            self._reject(kind, 'inactive', 'node is not active')
            return False
        return True

    def _on_image(self, msg: Image) -> None:
        received = time.monotonic()
        if not self._accept('image'):
            return
        try:
            rgb = cv.image_from_msg(msg)
            t = cv.stamp_to_sec(msg.header.stamp)
        except cv.InputError as exc:
            return self._reject('image', exc.reason, str(exc))
        if not self._have_heading:
            return self._reject('image', 'no_heading', 'no heading received yet')
        K = None
        if self._K is not None:
            if self._K_size == (rgb.shape[1], rgb.shape[0]):
                K = self._K
            else:
                self._reject('camera_info', 'size_mismatch',
                             f'camera_info is {self._K_size}, image {rgb.shape[1::-1]}')
        self._last_image_t = t
        if self._mail.put_frame(Frame(rgb, K, t, received)):
            self.health.superseded()

    def _on_camera_info(self, msg: CameraInfo) -> None:
        if not self._accept('camera_info'):
            return
        try:
            self._K, self._K_size = cv.intrinsics_from_msg(msg)
        except cv.InputError as exc:
            self._reject('camera_info', exc.reason, str(exc))

    def _check_time(self, kind: str, t: float) -> bool:
        """Detect time running backwards: a big jump resets the motion baseline."""
        last = self._last_odom_t
        if last is not None and t < last:
            if last - t > self.cfg.time_jump_tolerance_s:
                self.health.time_jumps += 1
                self._mail.push('reset')
                self._reject(kind, 'time_jump', f'stamp {t:.3f} s < previous {last:.3f} s: '
                             'reset the motion baseline (bag looped?)')
                self._last_odom_t = t
            else:
                self._reject(kind, 'out_of_order', f'stamp {t:.3f} s < previous {last:.3f} s')
            return False
        return True

    def _on_odom(self, msg: Odometry) -> None:
        if not self._accept('odom'):
            return
        try:
            t, x, y, yaw = cv.odometry_from_msg(msg)
        except cv.InputError as exc:
            return self._reject('odom', exc.reason, str(exc))
        if not self._check_time('odom', t):
            return
        self._last_odom_t = t
        self._mail.push('odom', t, x, y, yaw)

    def _on_imu(self, msg: Imu) -> None:
        if not self._accept('imu'):
            return
        try:
            t, yaw = cv.imu_yaw_from_msg(msg)
        except cv.InputError as exc:
            return self._reject('imu', exc.reason, str(exc))
        self._heading(t, yaw)

    def _on_compass(self, msg: Float64) -> None:
        if not self._accept('compass'):
            return
        try:
            yaw = cv.compass_yaw(msg.data, self.cfg.compass_units,
                                 self.cfg.magnetic_declination_rad)
        except cv.InputError as exc:
            return self._reject('compass', exc.reason, str(exc))
        # Float64 has no stamp: use the newest odometry (else image) stamp as its time.
        t = self._last_odom_t if self._last_odom_t is not None else (self._last_image_t or 0.0)
        self._heading(t, yaw)

    def _heading(self, t: float, yaw: float) -> None:
        self._have_heading = True
        self._mail.push('heading', t, yaw)

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        if not self._accept('initialpose'):
            return
        try:
            mean, cov = cv.pose_covariance_from_msg(msg, self.cfg.global_frame_id)
        except cv.InputError as exc:
            return self._reject('initialpose', exc.reason, str(exc))
        self.get_logger().info(f'initial pose ({mean[0]:.1f}, {mean[1]:.1f}) received')
        self._mail.push('initialpose', mean, cov)

    def _srv_reinit(self, request, response):
        if self._active:
            self._mail.push('reinit')
        return response

    def _srv_nomotion(self, request, response):
        if self._active:
            self._mail.request_nomotion()
        return response

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        mail = self._mail
        while True:
            got = mail.wait(timeout=0.5)
            if got is None:
                return
            events, frame, nomotion = got
            try:
                self._apply(events)
                if (frame is not None and self._active
                        and (nomotion or self.localizer.should_update())):
                    self._update(frame, nomotion)
            except Exception as exc:  # noqa: BLE001 - bad input must never kill the node
                self._reject('update', type(exc).__name__, str(exc))

    def _apply(self, events: list) -> None:
        loc = self.localizer
        for ev in events:
            kind = ev[0]
            if kind == 'odom':
                loc.add_odometry(*ev[1:])
                self._odom_pose = ev[2:5]
            elif kind == 'heading':
                loc.set_heading(*ev[1:])
            elif kind == 'reset':
                loc.reset_motion_baseline()
            elif kind == 'initialpose':
                mean, cov = ev[1], ev[2]
                cov_xy = cov[:2, :2]
                if np.linalg.eigvalsh(cov_xy).min() <= 0:   # no usable covariance given
                    cov_xy = np.eye(2) * loc.cfg.init_std_m ** 2
                loc.initialize_gaussian(mean[:2], cov_xy)
                self.health.reinitializations += 1
                if loc.filter.init_shortfall:   # init_on_drivable found no road near the pose
                    self.get_logger().warning(
                        f'initial pose ({mean[0]:.1f}, {mean[1]:.1f}): '
                        f'{loc.filter.init_shortfall} of {loc.filter.n} particles could not be '
                        f'placed on the drivable map and were drawn from the pose as given')
                self._publish_cloud(cv.sec_to_stamp(self._last_image_t or 0.0))
            elif kind == 'reinit':
                loc.reinitialize_global()
                self.health.reinitializations += 1
                self._publish_cloud(cv.sec_to_stamp(self._last_image_t or 0.0))

    def _update(self, frame: Frame, nomotion: bool) -> None:
        t0 = time.monotonic()
        est = self.localizer.update(frame.rgb, frame.K, frame.stamp_s)
        t1 = time.monotonic()
        stamp = cv.sec_to_stamp(frame.stamp_s)
        var_yaw = self._yaw_variance(est.yaw)
        self._pose_pub.publish(cv.pose_msg(est.mean, est.cov, est.yaw, var_yaw, stamp,
                                           self.cfg.global_frame_id))
        self._publish_cloud(stamp, est)
        if self.geo is not None and self.cfg.publish_fix:
            lat, lon, alt = self.geo.to_geodetic(float(est.mean[0]), float(est.mean[1]), 0.0)
            self._fix_pub.publish(cv.fix_msg(float(lat), float(lon), float(alt), est.cov, stamp,
                                             self.cfg.global_frame_id))
        if self._tf is not None and self._odom_pose is not None:
            self._broadcast_map_to_odom(est, stamp)
        self.health.updated(time.monotonic() - frame.received, t1 - t0, est, nomotion)

    def _broadcast_map_to_odom(self, est, stamp) -> None:
        """Send map -> odom = (map -> base_link estimate) * (odom -> base_link)^-1."""
        self._tf.sendTransform(cv.map_to_odom_msg(est.mean, float(est.yaw), self._odom_pose,
                                                  stamp, self.cfg.global_frame_id,
                                                  self.cfg.odom_frame_id))

    def _yaw_variance(self, yaw: float) -> float:
        """Weighted variance of the particle headings around ``yaw`` (rad^2)."""
        loc = self.localizer
        lw = np.asarray(loc.log_weights, dtype=float)
        w = np.exp(lw - lw.max())
        dev = np.angle(np.exp(1j * (np.asarray(loc.headings, dtype=float) - yaw)))
        return float(np.sum(w * dev * dev) / max(w.sum(), 1e-300))

    def _publish_cloud(self, stamp, est=None) -> None:
        if self.localizer is None or not self._active or self.cfg.max_published_particles <= 0:
            return
        est = est or self.localizer.estimate()
        self._cloud_pub.publish(cv.particles_msg(self.localizer.particles,
                                                 self.localizer.headings, stamp,
                                                 self.cfg.max_published_particles,
                                                 self.cfg.global_frame_id))

    def _publish_diagnostics(self) -> None:
        stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(self.health.to_msg(stamp, hardware_id=self.get_name()))


def main(args: list[str] | None = None) -> None:
    """Console entry point: ``geolocalizer [--ros-args --params-file FILE ...]``."""
    rclpy.init(args=args)
    node = None
    try:
        node = Geolocalizer()
        executor = MultiThreadedExecutor(num_threads=3)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node._teardown()
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
