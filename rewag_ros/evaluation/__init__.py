"""Scoring runs: per-run metrics, the bag evaluation, its plots, the ideal posterior."""
