"""Reproducing the paper: Table III, the metric (19), the observability rank test."""
