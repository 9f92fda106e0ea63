"""Synthetic world: procedural human motion on the open body model, camera trajectories, a
software renderer and a writer of 3DPW-format sequences (ground truth that cannot be had here)."""
