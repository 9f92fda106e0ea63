"""Causal multi-person tracking: association of detections to tracks (Hungarian on box overlap,
keypoint similarity and the Mahalanobis distance of the root), track birth, motion-only
prediction through occlusions, and track end."""
