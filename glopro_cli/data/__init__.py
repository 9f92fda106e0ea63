"""The data layer: 3DPW-layout sequences and their GT person tracks, the observation and crop
caches beside them, and every keypoint table (BlazePose-33, OpenPose-18, the 45 joints' maps)."""
