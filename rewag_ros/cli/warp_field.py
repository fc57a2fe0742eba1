"""``rewag warp-field train``: distil the view-warp matcher into a warp field (aerials only)."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = ('train a warp field (the view-warp matcher distilled into an aerial branch sampled per '
        'pose) from aerial imagery alone')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``rewag warp-field train``."""
    sub = parser.add_subparsers(dest='warp_field_command', metavar='ACTION', required=True)
    p = sub.add_parser('train', help='distil from GeoTIFF orthophotos (no ground images)')
    p.add_argument('--imagery', nargs='+', required=True, type=Path,
                   help='GeoTIFF(s): each is read whole (largest centred square) at the '
                        "field's aerial_mpp, in colour (gray with field.color: false)")
    p.add_argument('--val-imagery', nargs='+', type=Path, default=None,
                   help='GeoTIFF(s) of a held-out area, never trained on: every epoch '
                        'reports R@1 and cosine to the teacher there (val_samples poses)')
    p.add_argument('--config', type=Path, default=None,
                   help='YAML with DistillConfig fields (samples, epochs, field: ...)')
    p.add_argument('--samples', type=int, default=None, help='teacher poses in all')
    p.add_argument('--epochs', type=int, default=None)
    p.add_argument('--seed', type=int, default=None)
    p.add_argument('--variant', default=None, choices=['rewag', 'heading_only'],
                   help="what the field reads (DistillConfig.variant): 'rewag', each pose "
                        "(default); 'heading_only', the ablation: the centre of the pose's "
                        '60 m tile at its heading')
    p.add_argument('--threads', type=int, default=1, help='torch threads (0: default)')
    p.add_argument('--teacher-cache', type=Path, default=None,
                   help='.npz of the teacher samples: reused when written for the same '
                        'imagery, poses and view, else (re)written; the held-out '
                        "area's in <stem>.val.npz")
    p.add_argument('--out', required=True, type=Path, help='output .safetensors')


def read_square(path: Path, mpp: float, color: bool = False):
    """Read the largest centred square of a GeoTIFF at ``mpp`` m/px: gray, or RGB uint8."""
    import cv2

    from rewag_ros.base.errors import DataError
    from rewag_ros.io.imagery import GeoRaster
    r = GeoRaster(path)
    try:
        xmin, ymin, xmax, ymax = r.bounds
        half = min(xmax - xmin, ymax - ymin) / 2
        cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
        px = int(2 * half / mpp)
        if px < 64:
            raise DataError(f'{path}: {2 * half:.0f} m across is too small for a warp field '
                            f'at {mpp} m/px (needs 64 px)')
        rgb, ok = r.render_satellite(cx - half, cy - half, cx + half, cy + half, px,
                                     with_mask=True)
    finally:
        r.close()
    if ok.mean() < 0.9:
        raise DataError(f'{path}: only {100 * ok.mean():.0f} % of its centred square has '
                        f'imagery; crop it to the covered area first')
    return rgb if color else cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


def run(ns: argparse.Namespace) -> int:
    """Read the imagery, distil, write the weights and their sidecars."""
    from rewag_ros.base.config import load_config, replace
    from rewag_ros.model.backbone import build_backbone
    from rewag_ros.train.warp_field_trainer import DistillConfig, WarpFieldTrainer
    if ns.threads:
        import torch
        torch.set_num_threads(ns.threads)
    cfg = load_config(DistillConfig, ns.config)
    given = {k: getattr(ns, k) for k in ('samples', 'epochs', 'seed', 'variant')
             if getattr(ns, k) is not None}
    cfg = replace(cfg, **given)
    images = [read_square(p, cfg.field.aerial_mpp, cfg.field.color) for p in ns.imagery]
    held_out = [read_square(p, cfg.field.aerial_mpp, cfg.field.color)
                for p in ns.val_imagery or []]
    trainer = WarpFieldTrainer(cfg, build_backbone('efficientnet_lite0', pretrained=True))
    last = trainer.run(images, ns.out, ns.teacher_cache, held_out)
    area = (f'; held-out area R@1 {last["area_r1"]:.3f}, cosine {last["area_cosine"]:.3f}'
            if held_out else '')
    print(f'warp field -> {ns.out}: validation R@1 within the image '
          f'{last["val_r1_in_image"]:.3f}, cosine {last["val_cosine"]:.3f}{area}')
    return 0
