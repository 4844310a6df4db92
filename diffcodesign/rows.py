"""Column layouts of the per-world rows the kernels read: one source for the host and the kernels.

Morphology rows ``(nworld, MORPH_WIDTH)`` float32, SI units, written by ``Morphology.to_row``.
Obstacle rows ``(nobs, OBSTACLE_WIDTH)`` float32, written by ``Circle.row`` / ``Box.row``:
``[kind, cx, cy, a, b, angle, cos(angle), sin(angle)]`` with a = radius (circle) or the two
half extents a, b (box); cos/sin are precomputed so no kernel evaluates them.
"""

# morphology row
COL_L1, COL_L2, COL_RADIUS, COL_RHO, COL_M_ELBOW, COL_M_TIP = 0, 1, 2, 3, 4, 5
COL_DAMP1, COL_DAMP2, COL_FRIC1, COL_FRIC2, COL_VSCALE, COL_TAU1, COL_TAU2 = 6, 7, 8, 9, 10, 11, 12
MORPH_WIDTH = 13

# obstacle row
OBSTACLE_CIRCLE = 0
OBSTACLE_BOX = 1
OBSTACLE_WIDTH = 8
OBSTACLE_HALF_HEIGHT = 0.05  # m: obstacles are prisms of this half height about the arm's plane (MJCF, contacts)
