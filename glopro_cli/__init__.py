"""GloPro CLI: uncertainty-aware 3D human pose estimation and tracking from video.

Subpackages: geometry (rotations, SE(3), cameras), body (body model, state, propagation).
"""

import os

__version__ = "0.1.0"

# FFmpeg (inside OpenCV) logs to stderr on its own; errors reach the user as GloProError lines
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
