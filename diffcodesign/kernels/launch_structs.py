"""The argument structs of the closed-loop kernels: a struct per group of arguments where Warp
does not differentiate the kernel (a differentiated kernel keeps plain array arguments, whose
adjoints the tape owns). Per-world arrays have nworld rows; trajectories are time-major,
``q: (T+1, nworld) vec2``.
"""

from __future__ import annotations

import warp as wp

from .mlp import PackedBlock


@wp.struct
class Worlds:
    """What makes each world of a launch its own (nworld rows)."""

    design_of_world: wp.array(dtype=int)  # (nworld,) row of the packed weights that drives the world
    morph: wp.array2d(dtype=float)  # (nworld, MORPH_WIDTH) morphology rows, SI units (rows.COL_*)
    target: wp.array(dtype=wp.vec2)  # (nworld,) m


@wp.struct
class RolloutParams:
    """What every world of a launch shares."""

    horizon: int  # steps T
    dt: float  # s
    integrator: int  # dynamics.INTEGRATOR_*
    q0: wp.vec2  # rad, start pose
    qd0: wp.vec2  # rad/s
    penalty_dt: float  # s, the time step of the collision integral C_coll = dt sum_t penalty_t
    margin: float  # m, the penalty starts this far outside an obstacle
    smooth: float  # m, width of the hinge's quadratic part
    terminal_weight: float  # weight of |p_T - x*|^2 in the task term (0: the time average alone)
    record: int  # != 0: write the trajectories q, ee
    metrics: int  # != 0: the distance metrics min_distance, contact_steps; 0 (a loss alone) leaves them unwritten
    contact: int  # != 0: MuJoCo's soft contacts between links and obstacles (kernels/contact.py)
    contact_params: wp.array(dtype=float)  # (CONTACT_PARAMETERS,) ContactModel.row(): solref, solimp


@wp.struct
class RolloutOutputs:
    """Per-world results of the fused rollout, (nworld,) unless said."""

    task: wp.array(dtype=float)  # (1/T) sum_t |p_t - x*|^2 + terminal_weight |p_T - x*|^2, m^2
    coll: wp.array(dtype=float)  # C_coll, m^2 s
    final_error: wp.array(dtype=float)  # |p_T - x*|, m
    min_distance: wp.array(dtype=float)  # smallest capsule-obstacle distance over the rollout, m
    contact_steps: wp.array(dtype=int)  # steps with a distance < 0
    ee: wp.array2d(dtype=wp.vec2)  # (T+1, nworld) when RolloutParams.record, else (1, 1)
    q: wp.array2d(dtype=wp.vec2)  # (T+1, nworld) likewise


@wp.struct
class LossSeeds:
    """d loss / d task and d loss / d C_coll per world, (nworld,)."""

    task: wp.array(dtype=float)
    coll: wp.array(dtype=float)


@wp.struct
class SegmentStates:
    """Per-world states of the fused gradient's reverse sweep, world-major on the CPU (per_world_array)."""

    q: wp.array2d(dtype=wp.vec2)  # (nworld, K+1) the states of the segment being reversed
    qd: wp.array2d(dtype=wp.vec2)  # (nworld, K+1)
    checkpoint_q: wp.array2d(dtype=wp.vec2)  # (nworld, n_segments) the state at each segment start
    checkpoint_qd: wp.array2d(dtype=wp.vec2)  # (nworld, n_segments)


@wp.struct
class GradientOutputs:
    """What fused_gradient writes, (nworld,) unless said."""

    task: wp.array(dtype=float)  # (1/T) sum_t |p_t - x*|^2 + terminal_weight |p_T - x*|^2, m^2
    coll: wp.array(dtype=float)  # C_coll, m^2 s
    morph: wp.array2d(dtype=float)  # (nworld, MORPH_WIDTH) d loss / d row: link-length and damping columns
    packed_world: wp.array2d(dtype=PackedBlock)  # (nworld, n_blocks) d loss / d weights, accumulated (+=)


@wp.struct
class PolicyAdjoint:
    """Where policy_backward accumulates (+=) its adjoints."""

    q: wp.array2d(dtype=wp.vec2)  # (T+1, nworld), the tape's q.grad
    qd: wp.array2d(dtype=wp.vec2)  # (T+1, nworld), qd.grad
    morph: wp.array2d(dtype=float)  # (nworld, MORPH_WIDTH), morph.grad
    packed_world: wp.array2d(dtype=PackedBlock)  # (nworld, n_blocks) per-world parameter gradients
