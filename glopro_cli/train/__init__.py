"""Training: losses (NLL over the error state, 2D KL and reprojection, shape prior), datasets
from 3DPW-format sequences (real or synthetic), and the staged trainer."""
