"""Synthetic ground truth and BOP-format I/O (no downloads needed)."""
