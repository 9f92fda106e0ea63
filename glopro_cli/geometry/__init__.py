"""Geometry: quaternion maths via roma (xyzw, Hamilton), SE(3) transforms, pinhole cameras,
projection Jacobians and the virtual-camera rotation for person crops."""
