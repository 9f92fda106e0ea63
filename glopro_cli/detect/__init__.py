"""Detector front end: BlazePose (LiteRT) person boxes and 2D keypoints with heatmap covariances,
the model fetch, box sources (detector, detections JSON, 3DPW ground truth) and virtual-camera crops."""
