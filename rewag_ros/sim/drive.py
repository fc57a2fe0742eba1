"""
Drive a simulated robot along a random route of a World and record it as a rosbag2.

`main(cfg, world_dir, out)` is the tool behind ``rewag sim drive``; `simulate_drive` is the
World-independent core (a road network, a render function and the intrinsics are passed in).

Timing: the route is driven at ``route.speed_mps`` (slower in curves). Sensor samples (odometry,
IMU, compass, ground truth) are taken at ``rate_hz`` from t = 0 and additionally at every frame
instant, so each image has odometry/heading/ground truth with exactly its stamp. Frames are taken
every ``frame_spacing_m`` of arc length, starting at s = 0. Stamps are ``epoch_s`` + sim time.
The odom frame starts at the identity at the first sample; the true start pose (the map->odom
transform) is stored in the sidecar as ``route.start_pose_map``.

``style: raw`` (default) writes the simulator's own topics (rgb8 Image, 90 deg pinhole camera,
Float64 compass, exact /ground_truth/fix); ``style: robot`` writes a real robot's recording of
the *same* drive (same route, odometry and heading noise for the same seed): a distorted,
wider, JPEG-compressed camera yawed by ``robot.camera_yaw_rad`` in base_link (announced on
/tf_static), a magnetometer, and /gps/fix with Gauss-Markov GPS errors at the ``rate_hz``
samples (`rewag_ros.sim.robot_style`, topics in `rewag_ros.io.bag_writer`); there a frame is
written after the odometry/IMU/magnetometer samples of its stamp (raw: before them).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Literal

import numpy as np
import yaml
from tqdm import tqdm

from rewag_ros.base.config import from_dict, param, to_dict
from rewag_ros.base.errors import ConfigError, SimError
from rewag_ros.base.geodesy import LocalTangentPlane
from rewag_ros.io.bag_reader import SIDECAR_NAME
from rewag_ros.io.bag_writer import BAG_VERSION, ROLES, STYLE_TOPICS, DriveBagWriter
from rewag_ros.sim.robot_style import RobotStyleConfig
from rewag_ros.sim.route import Route, RouteConfig, plan_route
from rewag_ros.sim.sensors import (
    SensorConfig,
    simulate_gps_error,
    simulate_heading,
    simulate_magnetometer,
    simulate_odometry,
)

CONTACT_SHEET_NAME = 'contact_sheet.png'
RenderFn = Callable[[float, float, float], np.ndarray]


@dataclass(frozen=True)
class DriveConfig:
    """One simulated drive: route length, frame spacing, sensor rate and noise, bag storage."""

    seed: int = 0
    length_m: float = 1000.0
    frame_spacing_m: float = 10.0
    rate_hz: float = 10.0
    storage: Literal['mcap', 'sqlite3'] = 'mcap'
    epoch_s: int = 1_700_000_000
    route: RouteConfig = field(default_factory=RouteConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    camera: dict[str, Any] = field(default_factory=dict)  # overrides of the World's camera
    contact_sheet: bool = True  # main() also writes contact_sheet.png into the bag directory
    style: Literal['raw', 'robot'] = param(
        'raw', "recording: 'raw' (the simulator's topics) or 'robot' (a real robot's: JPEG, "
        'distorted camera, magnetometer, /gps/fix, /tf_static)')
    robot: RobotStyleConfig = field(default_factory=RobotStyleConfig, metadata={
        'description': 'camera and sensors of style robot'})

    def __post_init__(self):
        """Reject impossible values early, with the offending key."""
        for name in ('length_m', 'frame_spacing_m', 'rate_hz'):
            if getattr(self, name) <= 0:
                raise ConfigError(f'drive {name} must be positive, got {getattr(self, name)}')


@dataclass(frozen=True)
class DriveSamples:
    """
    Time grid of a drive: ``t (M,)`` s, true ``pose (M, 3)``, ``s (M,)``, ``is_frame (M,)``.

    ``is_rate (M,)`` marks the fixed-rate samples (the others are frame instants only).
    """

    t: np.ndarray
    pose: np.ndarray
    s: np.ndarray
    is_frame: np.ndarray
    is_rate: np.ndarray


def sample_drive(route: Route, cfg: DriveConfig) -> DriveSamples:
    """Sensor sample times (fixed rate plus frame instants) and the true poses at them."""
    t_route, _ = route.timing(cfg.route)
    s_frames = np.arange(0.0, route.length_m + 1e-9, cfg.frame_spacing_m)
    t_frames = np.interp(s_frames, route.s, t_route)
    duration = float(t_route[-1])
    t_rate = np.arange(0.0, duration + 1e-9, 1.0 / cfg.rate_hz)
    frames_ns = np.round(t_frames * 1e9).astype(np.int64)
    rate_ns = np.round(t_rate * 1e9).astype(np.int64)
    all_ns = np.unique(np.concatenate([rate_ns, frames_ns]))
    t = all_ns * 1e-9
    s = np.interp(t, t_route, route.s)
    xy, yaw = route.at(s)
    return DriveSamples(t=t, pose=np.column_stack([xy, yaw]), s=s,
                        is_frame=np.isin(all_ns, frames_ns), is_rate=np.isin(all_ns, rate_ns))


def simulate_drive(cfg: DriveConfig, network, render: RenderFn, K: np.ndarray,
                   image_size: tuple[int, int], out: str | Path,
                   geo_origin: tuple[float, float] | None = None,
                   extra_config: dict | None = None, progress: bool = True,
                   camera_height_m: float = 0.0) -> Path:
    """
    Plan, sense, render and write one drive to the bag directory ``out``; return it.

    ``render(x, y, yaw) -> (H, W, 3) uint8`` renders the camera at its pose in the map frame
    (base_link's position; base_link's yaw, plus ``robot.camera_yaw_rad`` for style robot);
    ``K (3, 3)`` and ``image_size = (width, height)`` describe it (style robot: the distorted
    image, whose plumb_bob coefficients are ``robot.distortion``). ``extra_config`` (e.g. the
    resolved world config) is stored in the sidecar next to the drive config;
    ``camera_height_m`` is the camera's z in base_link on /tf_static.
    """
    out = Path(out)
    robot = cfg.style == 'robot'
    if robot and geo_origin is None:
        raise SimError('a robot-style drive needs the world\'s geodetic origin (for /gps/fix)')
    route_ss, odom_ss, head_ss, gps_ss = np.random.SeedSequence(cfg.seed).spawn(4)
    route = plan_route(network, cfg.length_m, cfg.route, np.random.default_rng(route_ss))
    samples = sample_drive(route, cfg)
    odom = simulate_odometry(samples.t, samples.pose, samples.s, cfg.sensors,
                             np.random.default_rng(odom_ss))
    heading = simulate_heading(samples.pose[:, 2], cfg.sensors, np.random.default_rng(head_ss))
    geo = None
    if geo_origin is not None:
        ltp = LocalTangentPlane(float(geo_origin[0]), float(geo_origin[1]))
        geo = np.column_stack(ltp.to_geodetic(samples.pose[:, 0], samples.pose[:, 1], 0.0))
    cam_yaw, D = 0.0, np.zeros(5)
    if robot:
        cam_yaw, D = cfg.robot.camera_yaw_rad, np.asarray(cfg.robot.distortion, float)
        mag, mag_var = simulate_magnetometer(heading.yaw, cfg.robot.magnetometer,
                                             cfg.sensors.heading_sigma_rad)
        gps_t = samples.t[samples.is_rate]
        err = simulate_gps_error(gps_t, cfg.robot.gps, np.random.default_rng(gps_ss))
        pose_r = samples.pose[samples.is_rate]
        gps = np.column_stack(ltp.to_geodetic(pose_r[:, 0] + err[:, 0], pose_r[:, 1] + err[:, 1],
                                              err[:, 2]))
        g = cfg.robot.gps
        gps_var = (g.sigma_m ** 2, g.sigma_m ** 2, g.vertical_sigma_m ** 2)
    n_frames = int(samples.is_frame.sum())
    topics = {t: m for t, m in STYLE_TOPICS[cfg.style].items()
              if geo is not None or t != ROLES[cfg.style]['fix']}
    sidecar = {
        'drive': to_dict(cfg),
        'seed': cfg.seed,
        'geo_origin': None if geo_origin is None else [float(v) for v in geo_origin],
        'camera': {'K': np.asarray(K, float).tolist(), 'width': int(image_size[0]),
                   'height': int(image_size[1]), 'frame_id': 'camera'},
        'route': {'length_m': route.length_m, 'duration_s': float(samples.t[-1]),
                  'n_frames': n_frames, 'n_samples': len(samples.t),
                  'start_pose_map': [float(v) for v in samples.pose[0]],
                  'node_path': [int(v) for v in route.node_path]},
        'bag': {'version': BAG_VERSION, 'storage': cfg.storage, 'style': cfg.style,
                'topics': topics, 'epoch_s': cfg.epoch_s},
    }
    if robot:
        sidecar['camera'].update(frame_id='front_camera', distortion_model='plumb_bob',
                                 D=D.tolist(), yaw_rad=cam_yaw)
    sidecar.update(extra_config or {})
    text = yaml.safe_dump(sidecar, sort_keys=False)
    stamps = cfg.epoch_s * 1_000_000_000 + np.round(samples.t * 1e9).astype(np.int64)
    bar = tqdm(total=n_frames, desc='drive frames', unit='frame', disable=not progress)
    with DriveBagWriter(out, storage=cfg.storage, custom_data={'rewag_drive': text},
                        geo=geo is not None, style=cfg.style) as bag:
        if robot:
            bag.write_tf_static(stamps[0], bag.camera_frame,
                                (*cfg.robot.camera_xyz_m, camera_height_m), cam_yaw)
        i_gps = 0

        def write_frame(i: int, t_ns: int) -> None:
            x, y, yaw = samples.pose[i]
            image = render(float(x), float(y), float(yaw + cam_yaw))
            if image.shape[:2] != (image_size[1], image_size[0]):
                raise SimError(f'renderer returned {image.shape[:2]} (H, W), expected '
                               f'{(image_size[1], image_size[0])}')
            bag.write_camera_info(t_ns, K, image_size[0], image_size[1], D)  # K first
            if robot:
                bag.write_compressed_image(t_ns, image, cfg.robot.jpeg_quality)
            else:
                bag.write_image(t_ns, image)
            bar.update(1)

        for i, t_ns in enumerate(stamps):
            x, y, yaw = samples.pose[i]
            if samples.is_frame[i] and not robot:
                write_frame(i, t_ns)
            bag.write_odom(t_ns, odom.pose[i], odom.pose_cov[i], odom.twist[i],
                           odom.twist_cov[i])
            bag.write_imu(t_ns, heading.yaw[i], heading.variance_rad2)
            if robot:
                bag.write_magnetic_field(t_ns, mag[i], mag_var)
            else:
                bag.write_compass(t_ns, heading.bearing_deg[i])
            bag.write_ground_truth(t_ns, x, y, yaw)
            if robot and samples.is_rate[i]:
                bag.write_fix(t_ns, *gps[i_gps], enu_var=gps_var)
                i_gps += 1
            elif geo is not None and not robot:
                bag.write_fix(t_ns, *geo[i])
            if samples.is_frame[i] and robot:   # after the samples of its stamp, as a camera's
                write_frame(i, t_ns)            # latency delivers it
    bar.close()
    (out / SIDECAR_NAME).write_text(text)
    return out


def roads_inside(network, bounds: tuple[float, float, float, float],
                 margin_m: float = 0.0) -> SimpleNamespace:
    """Edges whose lanes stay ``margin_m`` inside ``bounds`` (x0, y0, x1, y1)."""
    nodes = np.asarray(network.nodes, dtype=float)
    edges = np.asarray(network.edges, dtype=np.int64)
    width = np.asarray(network.edge_width_m, dtype=float)
    pad = margin_m + 0.5 * width[:, None]
    lo, hi = np.asarray(bounds[:2], float), np.asarray(bounds[2:], float)
    inside = np.ones(len(edges), bool)
    for end in (0, 1):
        p = nodes[edges[:, end]]
        inside &= np.all((p >= lo + pad) & (p <= hi - pad), axis=1)
    if not inside.any():
        raise SimError(f'no road of the network lies inside the world bounds {bounds}')
    return SimpleNamespace(nodes=nodes, edges=edges[inside], edge_width_m=width[inside])


def main(cfg: DriveConfig, world_dir: Path, out: Path) -> Path:
    """``rewag sim drive``: drive ``cfg.length_m`` through the World in ``world_dir`` -> bag."""
    from rewag_ros.sim.config import CameraConfig
    from rewag_ros.sim.world import World

    world_dir = Path(world_dir)
    world = World.load(world_dir)
    camera = from_dict(CameraConfig, {**to_dict(world.camera_cfg), **cfg.camera})
    if camera.model != 'pinhole':
        raise SimError(f'drives need a pinhole camera, got camera.model={camera.model!r}')
    counter = iter(range(1 << 62))

    def render_pinhole(x: float, y: float, yaw: float, cam: CameraConfig) -> np.ndarray:
        return world.render_ground(x, y, yaw, cam, key=next(counter))

    if cfg.style == 'robot':
        from rewag_ros.sim.robot_style import DistortingRenderer
        render = DistortingRenderer(cfg.robot, camera, render_pinhole)
        K, size = render.K, (cfg.robot.width, cfg.robot.height)
    else:
        def render(x: float, y: float, yaw: float) -> np.ndarray:
            return render_pinhole(x, y, yaw, camera)
        K, size = world.camera_matrix(camera), (camera.width, camera.height)
    world_meta = world_dir / 'world.yaml'
    world_cfg = yaml.safe_load(world_meta.read_text()) if world_meta.is_file() else {}
    network = roads_inside(world.road_network(), world.bounds, margin_m=2.0)
    path = simulate_drive(cfg, network, render, K, size, out, geo_origin=world.geo_origin,
                          extra_config={'world_dir': str(world_dir.resolve()),
                                        'world': world_cfg, 'camera_config': to_dict(camera),
                                        'world_bounds': [float(b) for b in world.bounds]},
                          camera_height_m=camera.height_m)
    if cfg.contact_sheet:
        from rewag_ros.sim.contact_sheet import make_contact_sheet
        make_contact_sheet(path, world_dir, path / CONTACT_SHEET_NAME, world=world)
    return path
