"""The data layer: 3DPW-layout sequences and their GT person tracks, and the observation and
crop caches beside them, used by train, eval and the CLI (keypoint tables: ``keypoints``)."""
