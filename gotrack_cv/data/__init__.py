"""Data: the input files of a job (camera, mesh, poses, frames: :mod:`.io`), synthetic ground truth
and BOP-format I/O (no downloads needed)."""
