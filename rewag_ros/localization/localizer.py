"""
`Localizer`: the one update code path shared by the ROS node and ``rewag eval``.

It glues the particle filter, the pose-aware network and the tile database:

1. `add_odometry` / `set_heading` accumulate the motion since the last update in the map frame
   (`rewag_ros.localization.motion.OdometryAccumulator`);
2. `update(image, K, t)` applies that motion to the particles (noise: 2 % of the distance,
   1 % of a turn of heading, per `MotionModel`), runs ``model.ground_base`` **once** on the
   frame, computes each particle's tile id and pose ``(dx/(s/2), dy/(s/2), cos psi, sin psi)``
   in that tile (vectorised numpy), gets its cosine similarity with
   ``model.ground_similarity`` against the memory-mapped tile embeddings (exact; only the
   distinct tiles in use are read), turns it into log-likelihoods with the Gaussian measurement
   model and updates/resamples the filter. Particles outside the database get zero weight.
   With ``measurement_tiles=4`` each particle is also compared with the three neighbouring
   tiles whose satellite footprint (120 m around a 60 m tile) holds it, with its pose relative
   to each (the network's semi-positives, offsets up to one tile), and the four similarities
   are averaged: four looks at the satellite evidence instead of one, and no seam where a
   particle crosses a tile edge (the set of four tiles is the same on both sides), for about
   four times the similarity cost.

With a field map (`rewag_ros.maps.field_map`, ``field_map=``) ``model`` is a warp field's
`FieldGround`: the frame's ground columns are computed once and every particle is scored at its
own map-frame pose against the map (no tiles, no views); the rest of the update is the same,
but for a `rewag_ros.localization.mode_check.ModeCheck` of the cloud's few heaviest places.
All timings of the last update are in `Localizer.last_timing` (seconds).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from rewag_ros.base.errors import ConfigError, LocalizationError, ShapeError
from rewag_ros.localization.calibration import (
    UNCALIBRATED_SIGMA,
    Calibration,
    resolve_sigma,
)
from rewag_ros.localization.cloud_kernel import compile_kernel as compile_cloud_kernel
from rewag_ros.localization.localizer_config import (
    INIT_MODES,
    LocalizerConfig,
    road_prior_on,
)
from rewag_ros.localization.lock import LockConfig, LockMonitor, monitored_update
from rewag_ros.localization.measurement import GaussianMeasurementModel
from rewag_ros.localization.mode_check import ModeCheck
from rewag_ros.localization.motion import MotionModel, OdometryAccumulator
from rewag_ros.localization.particle_filter import Estimate, ParticleFilter
from rewag_ros.localization.tile_dedup import TileDedup
from rewag_ros.model.affine_kernel import compile_kernel as compile_affine_kernel
from rewag_ros.model.field_ground import UNCALIBRATED_FIELD_SIGMA
from rewag_ros.model.relu_kernel import compile_kernel as compile_relu_kernel

__all__ = ['INIT_MODES', 'LocalizationError', 'Localizer', 'LocalizerConfig']


class Localizer:
    """Global localization from camera frames + odometry + compass (see module docstring)."""

    def __init__(self, cfg: LocalizerConfig, model, db, calibration: Calibration | None = None,
                 field_map=None):
        self.cfg = cfg
        self.model = model
        self.db = db
        # with a field map (`rewag_ros.maps.field_map`) ``model`` is its `FieldGround`
        self.field_map = field_map
        variant = model.variant if field_map is not None else model.cfg.variant
        if cfg.variant not in ('auto', variant):
            raise ConfigError(f'variant {cfg.variant!r} requested but the weights are a '
                              f'{variant!r} model; load the {cfg.variant} weights')
        if field_map is not None:
            field_map.check_use(model.identity, cfg.measurement_tiles)
        elif abs(db.tile_size_m - float(model.cfg.tile_size_m)) > 1e-9:
            raise ConfigError(f'tile DB has {db.tile_size_m} m tiles, the model expects '
                              f'{model.cfg.tile_size_m} m')
        self.road_prior = road_prior_on(cfg, db)
        self.calibration = calibration
        self.sigma, self.sigma_source = resolve_sigma(
            cfg.measurement_sigma, calibration, cfg.measurement_tempering,
            UNCALIBRATED_FIELD_SIGMA if field_map is not None else UNCALIBRATED_SIGMA)
        self.measurement = GaussianMeasurementModel(self.sigma, cfg.measurement_outlier)
        self.motion = OdometryAccumulator()   # before the filter: its first draw needs it
        self.filter = ParticleFilter(
            db.bounds, cfg.particles,
            motion=MotionModel(cfg.dist_noise_frac, cfg.heading_noise_frac),
            resample_threshold=cfg.resample_threshold, resampler=cfg.resampler,
            alpha_slow=cfg.alpha_slow, alpha_fast=cfg.alpha_fast, roughening_m=cfg.roughening_m,
            converged_spread_m=cfg.converged_spread_m or db.tile_size_m,
            init_sampler=cfg.init_sampler, estimate=cfg.estimate,
            support=self.start_support if self.road_prior else None, seed=cfg.seed)
        self.lock = LockMonitor(
            LockConfig(cfg.lock_alarm_nats if calibration else 0.0, cfg.lock_respread_fraction,
                       cfg.lock_confirm_nats, cfg.lock_support),
            self.filter.converged_spread_m)
        self._half = db.tile_size_m / 2.0
        self.n_updates = 0
        self.last_update_t: float | None = None
        self.last_timing: dict[str, float] = {}
        self.last_similarity: np.ndarray | None = None
        # distinct tile ids without a sort; a field map reads no tiles
        self._dedup = TileDedup(db.num_tiles) if field_map is None else None
        if field_map is None:            # about a second once per install, not in an update
            (compile_affine_kernel if model.cfg.head == 'linear' else compile_relu_kernel)()
        db.locate(np.zeros((0, 2)))      # the same for the compiled lookup
        compile_cloud_kernel()           # and for the filter's own loops
        self.mode_check = (ModeCheck(model, field_map, cfg.mode_check_modes,
                                     cfg.mode_check_sigma, db.tile_size_m)
                           if field_map is not None and cfg.mode_check_modes else None)
        self.initialize()

    # ---- initialisation ---------------------------------------------------------------------
    def initialize(self) -> None:
        """(Re-)initialise the particles as configured by ``init_mode``."""
        c = self.cfg
        if c.init_mode == 'uniform':
            self.initialize_uniform()
        elif c.init_mode == 'gaussian':
            self.initialize_gaussian(c.init_mean, np.eye(2) * c.init_std_m ** 2)
        else:
            self.initialize_pose(c.init_mean)

    def start_support(self, xy: np.ndarray) -> np.ndarray:
        """Where particles may start: ``(K, 2)`` -> bool ``(K,)`` on the DB's drivable map."""
        tol = np.radians(self.cfg.init_heading_tolerance_deg)
        heading = self.motion.heading() if tol > 0 else None   # None (no compass yet): any road
        return self.db.drivable.contains(xy, heading, tol)

    def _yaw0(self) -> float:
        h = self.motion.heading()
        return 0.0 if h is None else h

    def initialize_gaussian(self, mean_xy, cov) -> None:
        """Particles from ``N(mean_xy (2,), cov (2, 2))`` in the map frame."""
        self.filter.initialize_gaussian(mean_xy, cov, self._yaw0())
        self.lock.reset()

    def initialize_pose(self, xy, yaw: float | None = None, std_m: float = 0.0) -> None:
        """All particles at ``xy (2,)`` (isotropic ``std_m`` scatter); heading default compass."""
        self.filter.initialize_pose(np.asarray(xy, float), self._yaw0() if yaw is None else yaw,
                                    std_m)
        self.lock.reset()

    def initialize_uniform(self) -> None:
        """Particles uniformly over the tile database bounds."""
        self.filter.initialize_uniform(self._yaw0())
        self.lock.reset()

    def reinitialize_global(self) -> None:
        """Global re-localisation: uniform over the database (AMCL's global localization)."""
        self.initialize_uniform()

    # ---- inputs -----------------------------------------------------------------------------
    def add_odometry(self, t: float, x: float, y: float, yaw: float) -> bool:
        """Odom-frame pose at time ``t``; False if time went backwards (baseline reset)."""
        return self.motion.add(float(t), float(x), float(y), float(yaw))

    def set_heading(self, t: float, yaw_map: float) -> None:
        """Absolute heading (ENU yaw in the map frame, rad) e.g. from a compass or an IMU."""
        self.motion.set_heading(float(t), float(yaw_map))

    def reset_motion_baseline(self) -> None:
        """Forget the previous odometry pose (after a bag loop / odometry reset)."""
        self.motion.reset_baseline()

    def motion_since_update(self) -> tuple[float, float]:
        """(distance travelled in m, absolute turn in rad) since the last update."""
        return self.motion.distance_m, self.motion.angle_rad

    def should_update(self) -> bool:
        """Whether enough motion happened for an update (always true before the first one)."""
        if not self.motion.has_heading:
            return False
        if self.n_updates == 0:
            return True
        d, a = self.motion_since_update()
        return d >= self.cfg.update_min_d or a >= self.cfg.update_min_a

    # ---- update -----------------------------------------------------------------------------
    def _predict(self) -> None:
        heading = self.motion.heading()
        if heading is None:
            raise LocalizationError('no heading received yet (compass / IMU): cannot rotate '
                                    'odometry into the map frame')
        self.filter.predict(self.motion.d_map, self.motion.distance_m, heading)
        self.motion.clear()

    def poses_and_tiles(self) -> tuple[np.ndarray, np.ndarray]:
        """Per particle: network pose ``(N, 4)`` float32 and tile id ``(N,)`` (-1 outside)."""
        poses, ids, _ = self._own_tile()
        return poses, ids

    def _own_tile(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Poses ``(N, 4)``, tile ids ``(N,)`` and offsets ``(N, 2)`` in each particle's tile."""
        ids, off = self.db.locate(self.filter.xy)
        return self._poses(off), ids, off

    def _poses(self, off: np.ndarray) -> np.ndarray:
        """Offsets ``(N, 2)`` from tile centres (m) + particle headings -> poses ``(N, 4)``."""
        poses = np.empty((off.shape[0], 4), np.float32)
        poses[:, :2] = off / self._half
        yaw = self.filter.yaw.astype(np.float32)  # float32 trig: SIMD, far faster than float64
        poses[:, 2] = np.cos(yaw)
        poses[:, 3] = np.sin(yaw)
        return poses

    def _views(self) -> tuple[np.ndarray, np.ndarray]:
        """Poses ``(V*N, 4)`` and tile ids ``(V*N,)`` of the ``measurement_tiles`` views."""
        poses, ids, off = self._own_tile()
        if self.cfg.measurement_tiles == 1:
            return poses, ids
        # The neighbours on the particle's side of its tile centre: their 120 m footprints
        # hold it too (the network's semi-positives, pose offsets up to one tile).
        step = np.where(off >= 0, 2.0 * self._half, -2.0 * self._half)   # (N, 2)
        all_poses, all_ids = [poses], [ids]
        for mask in ((1.0, 0.0), (0.0, 1.0), (1.0, 1.0)):
            shift = step * np.asarray(mask)
            nb, _ = self.db.locate(self.filter.xy + shift)
            all_poses.append(self._poses(off - shift))
            all_ids.append(np.where(ids >= 0, nb, -1))   # a particle outside stays outside
        return np.concatenate(all_poses), np.concatenate(all_ids)

    def log_likelihood(self, base) -> np.ndarray:
        """Per-particle log-likelihood ``(N,)`` of a frame given its ``ground_base`` features."""
        if self.field_map is not None:
            return self._field_log_likelihood(base)
        import torch

        t0 = time.perf_counter()
        n = self.filter.n
        poses, ids = self._views()
        inside = ids >= 0
        # all on the map (the usual case): a full slice, so ids[sub] and poses[sub] are views
        sub = slice(None) if inside.all() else np.flatnonzero(inside)
        uniq, inv = self._dedup(ids[sub])
        # (U, D): only the distinct tiles are read (exact dedup); converting these U rows to
        # float32 once is cheaper than converting P gathered float16 rows inside the model,
        # and torch's conversion is vectorised where numpy's float16 one is not (16x here).
        # np.take on the plain array view: no per-call memmap wrapper (0.1 ms at 5,000 rows)
        tiles = torch.from_numpy(np.take(np.asarray(self.db.embeddings), uniq, axis=0)).float()
        t1 = time.perf_counter()
        sim = np.full(ids.size, np.nan)
        if inv.size:
            s = self.model.ground_similarity(
                base, torch.from_numpy(poses[sub]), tiles,
                torch.from_numpy(np.asarray(inv, np.int64)))
            sim[sub] = s.numpy()
        if ids.size > n:                 # mean over the views that have a tile
            views = sim.reshape(-1, n)
            count = np.isfinite(views).sum(0)
            sim = np.where(count > 0, np.nansum(views, 0) / np.maximum(count, 1), np.nan)
        t2 = time.perf_counter()
        self.last_similarity = sim
        ll = self.measurement_log_likelihood(sim, inside[:n], self.filter.xy)
        self.last_timing.update(bookkeeping_s=t1 - t0, similarity_s=t2 - t1,
                                unique_tiles=float(uniq.size))
        return ll

    def _field_log_likelihood(self, base) -> np.ndarray:
        """`log_likelihood` through the field map: each particle's score at its own pose."""
        t0 = time.perf_counter()
        xy = self.filter.xy
        sim = self.field_map.similarity(base, xy, self.filter.yaw)
        t1 = time.perf_counter()
        self.last_similarity = sim
        ll = self.measurement_log_likelihood(sim, np.isfinite(sim), xy)
        self.last_timing.update(bookkeeping_s=0.0, similarity_s=t1 - t0, unique_tiles=0.0)
        return ll

    def measurement_log_likelihood(self, sim: np.ndarray, valid: np.ndarray,
                                   xy: np.ndarray) -> np.ndarray:
        """Similarities ``(K,)`` at points ``(K, 2)`` -> log-likelihoods ``(K,)`` (+ penalty)."""
        return self.measurement.log_likelihood(sim, valid) + self.map_log_likelihood(xy)

    def map_log_likelihood(self, xy: np.ndarray) -> np.ndarray:
        """Return the road map term ``(K,)`` at points ``(K, 2)``: minus the penalty off roads."""
        ll = np.zeros(len(xy))
        if self.road_prior and self.cfg.drivable_penalty > 0:
            ll[~self.db.drivable.contains(xy)] = -self.cfg.drivable_penalty
        return ll

    def similarity_at(self, base, xy: np.ndarray, heading_yaw: float) -> np.ndarray:
        """
        Similarity ``(K,)`` of a frame's ``base`` at points ``(K, 2)``, all with one heading.

        For diagnostics (likelihood maps, the ideal posterior); NaN outside the database.
        """
        if self.field_map is not None:
            return self.field_map.similarity(base, xy, heading_yaw)
        import torch

        ids, off = self.db.locate(np.asarray(xy, dtype=float))
        ok = np.flatnonzero(ids >= 0)
        sim = np.full(len(ids), np.nan)
        if ok.size:
            poses = np.empty((ok.size, 4), np.float32)
            poses[:, :2] = off[ok] / self._half
            poses[:, 2], poses[:, 3] = np.cos(heading_yaw), np.sin(heading_yaw)
            uniq, inv = self._dedup(ids[ok])
            sim[ok] = self.model.ground_similarity(
                base, torch.from_numpy(poses),
                torch.from_numpy(self.db.embeddings[uniq]).float(),
                torch.from_numpy(inv)).numpy()
        return sim

    def ground_base(self, image_rgb: np.ndarray, K: np.ndarray | None):
        """Run the ground backbone once on an ``(H, W, 3)`` uint8 RGB frame -> base features."""
        return self._base(self.ground_view(image_rgb, K))

    def _base(self, view: np.ndarray):
        import torch

        with torch.no_grad():
            return self.model.ground_base(view[None])

    def ground_view(self, image_rgb: np.ndarray, K: np.ndarray | None):
        """Check an ``(H, W, 3)`` uint8 RGB frame and ``K`` and crop it to the model's view."""
        image_rgb = np.asarray(image_rgb)
        if image_rgb.ndim != 3 or image_rgb.shape[2] != 3 or image_rgb.dtype != np.uint8:
            raise ShapeError(f'image must be (H, W, 3) uint8 RGB, got {image_rgb.shape} '
                             f'{image_rgb.dtype}')
        if K is not None:
            K = np.asarray(K, dtype=float)
            if K.shape != (3, 3) or not np.all(np.isfinite(K)):
                raise ShapeError(f'K must be a finite (3, 3) matrix, got {K.shape}')
        return self.model.prepare_ground(image_rgb, K)

    def update_with_base(self, base, t: float | None = None, view=None) -> Estimate:
        """Predict, then weight the particles by a frame's ``base`` (+ `ModeCheck` of ``view``)."""
        t0 = time.perf_counter()
        self._predict()
        t1 = time.perf_counter()
        ll = self.log_likelihood(base)
        if self.mode_check is not None and view is not None:
            f, tm = self.filter, time.perf_counter()
            ll = ll + self.mode_check.log_likelihood(view, f.xy, f.yaw, f.log_w + ll)
            self.last_timing['mode_check_s'] = time.perf_counter() - tm
        t2 = time.perf_counter()
        cal = self.calibration
        ratio = None if cal is None else cal.log_ratio(self.last_similarity)
        resampled, est = monitored_update(self.filter, self.lock, ll, ratio,
                                          1.0 if cal is None else cal.looks_per_update,
                                          self.cfg.lock_respread_fraction)
        t3 = time.perf_counter()
        self.n_updates += 1
        self.last_update_t = t
        self.last_timing.update(predict_s=t1 - t0, measure_s=t2 - t1, filter_s=t3 - t2,
                                update_s=t3 - t0, resampled=float(resampled))
        return self.estimate(est)

    def update(self, image_rgb: np.ndarray, K: np.ndarray | None, t: float) -> Estimate:
        """One measurement update with the newest frame (time ``t`` s); returns the estimate."""
        if not self.motion.has_heading:
            raise LocalizationError('no heading received yet (compass / IMU): cannot update')
        self.last_timing = {}
        t0 = time.perf_counter()
        view = self.ground_view(image_rgb, K)
        base = self._base(view)
        t1 = time.perf_counter()
        est = self.update_with_base(base, t, view)
        self.last_timing.update(base_s=t1 - t0, total_s=time.perf_counter() - t0)
        return est

    # ---- outputs ----------------------------------------------------------------------------
    def estimate(self, given: Estimate | None = None) -> Estimate:
        """Return the filter's (or a ``given``) estimate moved by the odometry not yet applied."""
        est = self.lock.apply(self.filter.estimate() if given is None else given)
        d = self.motion.d_map
        if np.any(d):
            h = self.motion.heading()
            est = dataclasses.replace(est, mean=est.mean + d, yaw=est.yaw if h is None else h)
        return est

    @property
    def particles(self) -> np.ndarray:
        """Particle positions ``(N, 2)`` in the map frame (metres)."""
        return self.filter.xy

    @property
    def log_weights(self) -> np.ndarray:
        """Normalised particle log-weights ``(N,)``."""
        return self.filter.log_w

    @property
    def headings(self) -> np.ndarray:
        """Particle headings ``(N,)`` (ENU yaw, rad)."""
        return self.filter.yaw
