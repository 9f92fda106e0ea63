"""Input and output: atomic file writing, state JSON, meshes (PLY)."""
