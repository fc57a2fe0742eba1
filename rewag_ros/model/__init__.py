"""Pose-aware Siamese network of ReWAG (ROS-free): build, load, prepare inputs, embed."""

from rewag_ros.model.config import POSE_MASKS, VARIANTS, ModelConfig
from rewag_ros.model.preprocess import (
    canonical_intrinsics,
    panorama_crop,
    prepare_ground,
    prepare_satellite,
)
from rewag_ros.model.siamese import RewagModel
from rewag_ros.model.weights import build_model, load_model, load_state, save_model

__all__ = [
    'POSE_MASKS',
    'VARIANTS',
    'ModelConfig',
    'RewagModel',
    'build_model',
    'canonical_intrinsics',
    'load_model',
    'load_state',
    'panorama_crop',
    'prepare_ground',
    'prepare_satellite',
    'save_model',
]
