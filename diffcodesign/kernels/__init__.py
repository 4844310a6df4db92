"""Every Warp function and kernel of the simulator, one concept per module; no orchestration.

- ``dynamics``: the mass model, friction, torque limits, the Euler/RK4 step, kinematics;
- ``geometry``: signed distances, the smooth collision penalty, the hard distance metric;
- ``mlp``: the policy's features and the packed MLP with its hand-written adjoint;
- ``launchable``: the kernels the orchestration launches, built from the three above;
- ``lanes``: the forward rollout with 32 threads per world (its kernel and launch).

Only ``launchable``'s and ``lanes``' kernels are launched from outside this package; helpers
private to a module start with ``_``.
"""

from . import dynamics, geometry, lanes, launchable, mlp

__all__ = ["dynamics", "geometry", "lanes", "launchable", "mlp"]
