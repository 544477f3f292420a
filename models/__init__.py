"""Model files shipped with gotrack_cv (``xfeat.onnx``).

Installed, this folder is the package ``gotrack_cv.models`` (setup.py ``package_dir``) and its
files are found with ``importlib.resources``: :func:`gotrack_cv.learned.onnx.shipped_model`.  The
export scripts (``export_xfeat.py``, ``export_raft.py``) need torch and are run by hand.
"""
