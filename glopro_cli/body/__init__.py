"""Body: SMPL-format body models (loading, linear blend skinning), the 109/85 state layout ξ,
and linear propagation of the state's uncertainty to joints, vertices and pixels."""
