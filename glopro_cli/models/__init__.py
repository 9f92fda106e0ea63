"""Models: the image models (prior ξ_I from pixels or 2D keypoints), the motion model (prior ξ_M
from past posteriors in the body frame), the fusion (Kalman + learned residual) and the GloPro
step that composes them."""
