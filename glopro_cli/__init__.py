"""GloPro CLI: uncertainty-aware 3D human pose estimation and tracking from video.

Subpackages: geometry (rotations, SE(3), cameras), body (body model, state, propagation).
"""

__version__ = "0.1.0"
