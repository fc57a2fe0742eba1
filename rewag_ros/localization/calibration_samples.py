"""
Similarity samples for `rewag_ros.localization.calibration` (the data side of ``rewag calibrate``).

* `pair_samples`: on VIGOR-layout pairs (``rewag sim pairs`` on a world not used for training),
  the similarity of each panorama's crop with its positive tile at the true pose, with its
  semi-positive tiles (near wrong poses: the camera is inside their footprint but off their
  centre) and with other tiles under the same pose (far wrong poses) - the retrieval protocol
  of ``rewag eval-pairs`` (`rewag_ros.train.evaluation.retrieval`).
* `drive_samples`: along a recorded drive with its tile DB, per frame the similarity at the true
  pose and at wrong hypotheses that keep fixed offsets ``(J, 2)`` from the truth (what a wrong
  cloud moving with the odometry sees), for the consecutive-frame correlation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rewag_ros.base.errors import BagError, DataError

CALIB_SPLIT = 'pano_label_balanced.txt'   # every pair: the calibration world is held out


def pair_samples(model, root: str | Path, split: str = CALIB_SPLIT, seed: int = 0,
                 max_queries: int = 0) -> dict[str, np.ndarray]:
    """Return ``{'true': (M,), 'near': (3M,), 'far': (F,)}`` similarities on the pairs."""
    from rewag_ros.train.dataset import VigorPairs
    from rewag_ros.train.evaluation import retrieval
    data = VigorPairs(root, split, model.cfg, all_tiles=True)
    if len(data) < 2:
        raise DataError(f'{root}: {len(data)} pairs in {split}; write more with '
                        '`rewag sim pairs --count N`')
    _, sims = retrieval(model, data, seed=seed, max_queries=max_queries)
    return {'true': np.asarray(sims['positive'], float),
            'near': np.asarray(sims['semi_positive'], float),
            'far': np.asarray(sims['negative'], float)}


def wrong_offsets(n: int, min_m: float, max_m: float, seed: int = 0) -> np.ndarray:
    """Return ``n`` offsets ``(n, 2)`` (m) in seeded directions, lengths in [min_m, max_m]."""
    rng = np.random.default_rng([seed, 18])
    ang = rng.uniform(0.0, 2.0 * np.pi, n)
    r = rng.uniform(min_m, max_m, n)
    return np.column_stack([r * np.cos(ang), r * np.sin(ang)])


def drive_samples(localizer, bag: str | Path, offsets: np.ndarray, min_step_m: float = 5.0,
                  progress: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """
    Similarities along one drive: true pose ``(K,)`` and wrong hypotheses ``(K, J)``.

    ``localizer`` supplies the network and the tile DB (`Localizer.similarity_at`); one frame
    is used each time the truth moved ``min_step_m`` (the filter's ``update_min_d``), with the
    true heading. A hypothesis outside the DB gives NaN.
    """
    from tqdm import tqdm

    from rewag_ros.io.bag_reader import iter_frames, read_drive
    drive = read_drive(bag, load_images=False)
    offsets = np.asarray(offsets, dtype=float).reshape(-1, 2)
    s_true, s_wrong, last = [], [], None
    for t, image, K in tqdm(iter_frames(bag), total=len(drive.frame_t), unit='frame',
                            desc=f'calibrate {Path(bag).name}', disable=not progress):
        gt = drive.gt_at([t])[0]
        xy, yaw = gt[:2], float(gt[2])
        if last is not None and np.hypot(*(xy - last)) < min_step_m:
            continue
        last = xy
        base = localizer.ground_base(image, K if K is not None else drive.K)
        sim = localizer.similarity_at(base, np.vstack([xy[None], xy + offsets]), yaw)
        s_true.append(sim[0])
        s_wrong.append(sim[1:])
    if len(s_true) < 3:
        raise BagError(f'{bag}: only {len(s_true)} frames {min_step_m} m apart; record a '
                       'longer drive')
    return np.asarray(s_true), np.asarray(s_wrong)
