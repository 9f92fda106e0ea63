"""Geometry: quaternion maths (xyzw, Hamilton; checked against roma in the tests), SE(3) transforms, pinhole cameras,
projection Jacobians and the virtual-camera rotation for person crops."""
