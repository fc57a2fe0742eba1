"""
Weights files: safetensors with the resolved `ModelConfig` in the metadata (+ sidecar YAML).

Nothing pickled is ever written or read. `load_model` rebuilds the network from the stored
config (without fetching pretrained backbones) and loads the tensors strictly: missing or
unexpected keys and shape mismatches raise `ModelError` naming them.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import safe_open, save_file

from rewag_ros.base.config import dump_config, from_dict, replace, to_dict
from rewag_ros.base.errors import ConfigError, ModelError
from rewag_ros.model.config import ModelConfig
from rewag_ros.model.siamese import RewagModel

FORMAT = 'rewag-model-1'


def build_model(cfg: ModelConfig | Mapping | None = None, seed: int = 0) -> RewagModel:
    """Build a new `RewagModel` from a config (dataclass or mapping), seeded by ``seed``."""
    if cfg is None or isinstance(cfg, Mapping):
        cfg = from_dict(ModelConfig, cfg or {})
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = RewagModel(cfg)
    return model.eval()


def load_state(model: RewagModel, state: Mapping[str, torch.Tensor], source: str = '') -> None:
    """Load ``state`` into ``model`` strictly, raising `ModelError` with the offending keys."""
    own = model.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    shapes = [f'{k}: file {tuple(state[k].shape)} vs model {tuple(own[k].shape)}'
              for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or shapes:
        where = f' from {source}' if source else ''
        raise ModelError(
            f'weights{where} do not match the model ({model.cfg.backbone}, '
            f'{model.cfg.variant}): missing keys {missing[:6]}{"..." if len(missing) > 6 else ""}'
            f'; unexpected keys {unexpected[:6]}{"..." if len(unexpected) > 6 else ""}'
            f'; shape mismatches {shapes[:6]}{"..." if len(shapes) > 6 else ""}')
    model.load_state_dict(dict(state), strict=True)


def save_model(model: RewagModel, path: str | Path, extra: Mapping[str, str] | None = None
               ) -> Path:
    """Write ``model`` to ``path`` (.safetensors) and ``path.with_suffix('.yaml')``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    meta = {'format': FORMAT, 'model_config': json.dumps(to_dict(model.cfg))}
    meta.update({str(k): str(v) for k, v in (extra or {}).items()})
    save_file(state, str(path), metadata=meta)
    dump_config(model.cfg, path.with_suffix('.yaml'))
    return path


def read_safetensors(path: Path, missing: str) -> tuple[dict, dict[str, torch.Tensor]]:
    """Return (metadata, tensors) of a safetensors file; `ModelError` ``missing`` if absent."""
    if not path.is_file():
        raise ModelError(missing)
    try:
        with safe_open(str(path), framework='pt') as f:
            meta = f.metadata() or {}
            state = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    except (SafetensorError, OSError, ValueError) as exc:
        raise ModelError(f'{path}: not a readable safetensors file ({exc})') from exc
    return meta, state


def read_weights(path: str | Path) -> tuple[ModelConfig, dict[str, torch.Tensor], dict]:
    """Return (config, state dict, metadata) stored in a weights file."""
    path = Path(path)
    meta, state = read_safetensors(path, f'weights file {path} does not exist')
    if meta.get('format') != FORMAT or 'model_config' not in meta:
        raise ModelError(f'{path}: no rewag model config in the metadata (format '
                         f'{meta.get("format")!r}); was it written by rewag save_model?')
    try:
        cfg = from_dict(ModelConfig, json.loads(meta['model_config']))
    except (ConfigError, json.JSONDecodeError) as exc:
        raise ModelError(f'{path}: stored model config is invalid: {exc}') from exc
    return cfg, state, meta


def load_model(path: str | Path, variant: str | None = None) -> RewagModel:
    """
    Load a `RewagModel` (eval mode) from a safetensors weights file.

    ``variant`` may override the stored one (only meaningful for tests/ablations: the weights
    were trained for the stored variant).
    """
    cfg, state, _ = read_weights(path)
    cfg = replace(cfg, pretrained=False)
    if variant is not None:
        cfg = replace(cfg, variant=variant)
    model = RewagModel(cfg)
    load_state(model, state, str(path))
    return model.eval()
