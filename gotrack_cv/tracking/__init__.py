"""Video: the frame-to-frame tracker, its point tracks, and the multi-object tracker."""
