"""
``geolocalizer``: lifecycle node running the ReWAG particle filter on live camera + odometry.

A thin adapter over `rewag_ros.localization.localizer.Localizer` (the same update code path as
``rewag eval``): subscription callbacks validate and convert messages (`conversions`) and hand them
to one worker thread (`scheduler.Mailbox`), which applies odometry/heading, runs a filter update on
the NEWEST frame (once odometry reached its stamp, ``odom_wait_s``) once the robot moved
``localizer.update_min_d`` / turned ``localizer.update_min_a`` (or on
``~/request_nomotion_update``) and publishes ``~/pose``, ``~/particles`` and ``~/fix``. Callbacks
never wait for an update. ``/diagnostics`` reports rates, latency, ESS, spread and what became of
every received message, per input kind: used, superseded, rejected (with the reason) or skipped
(with the reason: ``no_heading``, ``too_little_motion``, ``inactive``). Topics, parameters and
services are documented in ``doc/node.md``; the input side is `rewag_ros.nodes.inputs`.

Lifecycle: *configure* reads and validates the parameters, loads the weights and the tile DB
and creates the ROS interfaces; *activate* starts processing. ``autostart`` (default true) walks
the node to *active* by itself; then a configure failure logs one error line and the process
exits with status 1 (``exit_on_configure_failure``, default true) so a supervisor sees it.
"""

from __future__ import annotations

import dataclasses
import sys
import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.qos import (
    DurabilityPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from sensor_msgs.msg import NavSatFix
from std_srvs.srv import Empty

from rewag_ros.base.errors import ConfigError, RewagError
from rewag_ros.base.frames import wrap_angle
from rewag_ros.nodes import conversions as cv
from rewag_ros.nodes import transforms
from rewag_ros.nodes.diagnostics import Health, Throttle
from rewag_ros.nodes.inputs import InputSubscriptions
from rewag_ros.nodes.localizer_factory import build_localizer, resolve_paths
from rewag_ros.nodes.parameters import (
    LOCALIZER_PREFIX,
    GeolocalizerConfig,
    NodeParameters,
    geolocalizer_specs,
    localizer_config_class,
)
from rewag_ros.nodes.scheduler import (
    CameraYaw,
    Frame,
    Heading,
    InitialPose,
    Mailbox,
    Odom,
    OdometryGate,
    Reinitialize,
    ResetBaseline,
)

POSE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class ConfigureFailed(RewagError):
    """Autostart could not configure the node and ``exit_on_configure_failure`` is set."""


class Geolocalizer(InputSubscriptions, LifecycleNode):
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
        self._last_odom_t: float | None = None
        self._last_image_t: float | None = None
        self._cam_yaw = 0.0             # camera mounting yaw on base_link (rad), worker-side
        self._held: tuple[Frame, str] | None = None   # last frame taken: (frame, its outcome)
        self._entities: list = []
        self._odom_pose: tuple[float, float, float] | None = None   # newest applied (x, y, yaw)
        self._tf = None
        self._worker: threading.Thread | None = None
        self._mail: Mailbox | None = None
        self._throttle = Throttle(self.get_parameter('warn_throttle_s').value)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        period = float(self.get_parameter('diagnostics_period_s').value)
        self._diag_timer = self.create_timer(period, self._publish_diagnostics)
        if self.get_parameter('autostart').value:
            self.trigger_configure()
            if self.health.state == 'inactive':
                self.trigger_activate()
            elif self.get_parameter('exit_on_configure_failure').value:
                raise ConfigureFailed(self.health.message)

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
            # fail fast, before torch loads
            weights, db = resolve_paths(cfg.weights_path, cfg.db_path)
            self.localizer, self.geo = build_localizer(cfg, loc_cfg)
            scoring = 'field map' if self.localizer.field_map is not None else 'tile embeddings'
            if self.localizer.mode_check is not None:
                scoring += f', mode check of {self.localizer.mode_check.modes} cells'
            self.get_logger().info(f'weights {weights} ({scoring}), tile DB {db}')
            self.get_logger().info(f'loaded model + tile DB in {time.monotonic() - t0:.1f} s; '
                                   f'{self.localizer.estimate().n_particles} particles; road '
                                   f"prior {'on' if self.localizer.road_prior else 'off'} "
                                   f'(road_prior: {loc_cfg.road_prior})')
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
        self._held = None

    def _make_interfaces(self, cfg: GeolocalizerConfig) -> None:
        from rewag_ros.io.camera_model import opencv_intrinsics
        from rewag_ros.model.preprocess import canonical_intrinsics
        mc = self.localizer.model.cfg
        # rendered with OpenCV: the crop's K in OpenCV's pixel-centre convention, as rewag eval
        self._crop = (opencv_intrinsics(canonical_intrinsics(mc)), (mc.ground_w, mc.ground_h))
        self._subscribe_inputs(cfg)
        self._pose_pub = self.create_lifecycle_publisher(PoseWithCovarianceStamped, '~/pose',
                                                         POSE_QOS)
        self._cloud_type, missing = transforms.particle_cloud_class(cfg.particle_cloud_type)
        self._cloud_pub = self.create_lifecycle_publisher(self._cloud_type, '~/particles',
                                                          qos_profile_sensor_data)
        self._fix_pub = self.create_lifecycle_publisher(NavSatFix, '~/fix', 10)
        for p in (self._pose_pub, self._cloud_pub, self._fix_pub):
            self._entities.append(('lifecycle_publisher', p))
        for name, cb in (('~/reinitialize_global_localization', self._srv_reinit),
                         ('~/request_nomotion_update', self._srv_nomotion)):
            self._entities.append(('service', self.create_service(Empty, name, cb)))
        self._tf, tf_missing = None, ''
        if cfg.tf_broadcast:
            self._tf, tf_missing = transforms.map_odom_broadcaster(
                self, cfg.transform_tolerance, cfg.global_frame_id, cfg.odom_frame_id)
        if self._tf is not None:
            self._entities.append(('publisher', self._tf.publisher))
        missing = '; '.join(m for m in (tf_missing, missing) if m)
        if missing:
            self.get_logger().warning(f'{missing} ({transforms.MISSING_HINT})')

    def _srv_reinit(self, request, response):
        if self._active:
            self._push(Reinitialize())
        return response

    def _srv_nomotion(self, request, response):
        if self._active:
            self._mail.request_nomotion()
        return response

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        gate = OdometryGate(self.cfg.odom_wait_s)
        while (work := self._mail.wait(gate.timeout(time.monotonic(), 0.5))) is not None:
            if gate.add(work) is not None:
                self.health.supersede('image')
            before, frame, after = gate.release(time.monotonic(), force=work.nomotion)
            self._apply_events(before)
            if frame is not None or work.nomotion:
                if frame is not None and gate.late:
                    self.health.frames_odom_late += 1
                    if self._throttle.ready('image.odom_late'):
                        self.get_logger().warning(
                            f'frame {frame.stamp_s:.3f} s measured without odometry up to its '
                            f'stamp after {self.cfg.odom_wait_s:.2f} s: odometry late, or its '
                            'clock behind the camera\'s')
                self._take(frame, work.nomotion)
            self._apply_events(after)

    def _apply_events(self, events: list) -> None:
        for ev in events:
            try:
                self._apply(ev)
            except Exception as exc:  # noqa: BLE001 - bad input must never kill the node
                if ev.kind is not None:
                    self._reject(ev.kind, 'apply_error', f'{type(exc).__name__}: {exc}')
                continue
            self.health.use(ev.kind)

    def _apply(self, ev) -> None:
        loc = self.localizer
        if isinstance(ev, Odom):   # the filter tracks the camera: yaws + its mounting yaw
            loc.add_odometry(ev.t, ev.x, ev.y, ev.yaw + self._cam_yaw)
            self._odom_pose = (ev.x, ev.y, ev.yaw)
        elif isinstance(ev, Heading):
            loc.set_heading(ev.t, ev.yaw + self._cam_yaw)
        elif isinstance(ev, CameraYaw):
            self._cam_yaw = ev.yaw
        elif isinstance(ev, ResetBaseline):
            loc.reset_motion_baseline()
        elif isinstance(ev, InitialPose):
            mean, cov_xy = ev.mean, ev.cov[:2, :2]
            if np.linalg.eigvalsh(cov_xy).min() <= 0:   # no usable covariance given
                cov_xy = np.eye(2) * loc.cfg.init_std_m ** 2
            loc.initialize_gaussian(mean[:2], cov_xy)
            self.health.reinitializations += 1
            if loc.filter.init_shortfall:   # the road prior found no road near the pose
                self.get_logger().warning(
                    f'initial pose ({mean[0]:.1f}, {mean[1]:.1f}): '
                    f'{loc.filter.init_shortfall} of {loc.filter.n} particles could not be '
                    f'placed on the drivable map and were drawn from the pose as given')
            self._publish_cloud(cv.sec_to_stamp(self._last_image_t or 0.0))
        elif isinstance(ev, Reinitialize):
            loc.reinitialize_global()
            self.health.reinitializations += 1
            self._publish_cloud(cv.sec_to_stamp(self._last_image_t or 0.0))

    def _take(self, new: Frame | None, nomotion: bool) -> None:
        """Update with the newest frame, or count it skipped (each frame ends counted once)."""
        if new is not None:
            self._held = (new, '')
        # a frame is measured when it arrives (or again on a no-motion request), never later
        # with newer odometry: that would count one image twice under a stale stamp
        if self._held is None or (new is None and not nomotion):
            return
        frame, outcome = self._held
        loc = self.localizer
        reason = ('inactive' if not self._active else 'no_heading'
                  if not loc.motion.has_heading else None
                  if nomotion or loc.should_update() else 'too_little_motion')
        if reason is not None:
            if not outcome:
                self.health.skip('image', reason)
                self._held = (frame, reason)
            return
        try:
            self._update(frame, nomotion)
        except Exception as exc:  # noqa: BLE001 - bad input must never kill the node
            if not outcome:
                self._reject('image', 'update_error', f'{type(exc).__name__}: {exc}')
                self._held = (frame, 'rejected')
            return
        if not outcome:
            self.health.use('image')
        elif outcome not in ('used', 'rejected'):   # skipped before, used on request now
            self.health.unskip_and_use('image', outcome)
        self._held = (frame, 'used')

    def _update(self, frame: Frame, nomotion: bool) -> None:
        t0 = time.monotonic()
        cam = frame.camera
        rgb, K = (frame.rgb, None) if cam is None else cam.for_crop(frame.rgb, *self._crop)
        est = self.localizer.update(rgb, K, frame.stamp_s)
        est = dataclasses.replace(est, yaw=float(wrap_angle(est.yaw - self._cam_yaw)))
        t1 = time.monotonic()
        stamp = cv.sec_to_stamp(frame.stamp_s)
        self._pose_pub.publish(cv.pose_msg(est.mean, est.cov, est.yaw, est.yaw_var, stamp,
                                           self.cfg.global_frame_id))
        self._publish_cloud(stamp, est)
        if self.geo is not None and self.cfg.publish_fix:
            lat, lon, alt = self.geo.to_geodetic(float(est.mean[0]), float(est.mean[1]), 0.0)
            self._fix_pub.publish(cv.fix_msg(float(lat), float(lon), float(alt), est.cov, stamp,
                                             self.cfg.global_frame_id))
        if self._tf is not None and self._odom_pose is not None:
            self._broadcast_map_to_odom(est, stamp)
        check = self.localizer.mode_check
        self.health.updated(time.monotonic() - frame.received, t1 - t0, est, nomotion,
                            None if check is None else check.places)

    def _broadcast_map_to_odom(self, est, stamp) -> None:
        """Send map -> odom = (map -> base_link estimate) * (odom -> base_link)^-1 on /tf."""
        self._tf.send(est.mean, float(est.yaw), self._odom_pose, stamp)

    def _publish_cloud(self, stamp, est=None) -> None:
        if self.localizer is None or not self._active or self.cfg.max_published_particles <= 0:
            return
        loc = self.localizer
        # the filter tracks the camera's heading; the cloud shows the base's, like ~/pose
        self._cloud_pub.publish(transforms.particle_cloud_msg(
            self._cloud_type, loc.particles, loc.headings - self._cam_yaw, loc.log_weights, stamp,
            self.cfg.max_published_particles, self.cfg.global_frame_id))

    def _publish_diagnostics(self) -> None:
        stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(self.health.to_msg(stamp, hardware_id=self.get_name()))


def main(args: list[str] | None = None) -> None:
    """Console entry point: ``geolocalizer [--ros-args --params-file FILE ...]``."""
    rclpy.init(args=args)
    node, executor, code = None, None, 0
    try:
        node = Geolocalizer()
        # one thread: callbacks only validate and hand off (the filter has its own thread);
        # rclpy's MultiThreadedExecutor spins on a busy callback group, and under load the
        # odometry queue then fell seconds behind the camera frames
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except ConfigureFailed:   # its one error line is logged already
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        # SIGINT shuts the context down while the executor may be building its next wait set;
        # rclpy then raises RCLError instead of ExternalShutdownException: that is a shutdown
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node._teardown()
            node.destroy_node()
        if executor is not None:
            # joins the executor's worker threads: one left waiting for work kept the
            # interpreter from exiting after Ctrl-C
            executor.shutdown()
        rclpy.try_shutdown()
    if code:
        sys.exit(code)


if __name__ == '__main__':
    main()
