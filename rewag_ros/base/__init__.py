"""Foundations used by every layer: errors, frames, geodesy, config dataclasses, package paths."""
