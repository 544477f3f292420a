"""Model files shipped with gotrack_cv (``xfeat.onnx``, ``gotrack_decoder.onnx``) and their cards (README.md).

Installed, this folder is the package ``gotrack_cv.models`` (setup.py ``package_dir``) and its
files are found with ``importlib.resources``: :func:`gotrack_cv.learned.onnx.shipped_model`.  The
scripts that export or train them need torch and live outside the package, in the repository's
``tools/`` folder (run by hand, never installed).
"""
