"""Every Warp function and kernel of the simulator, one concept per module; no orchestration.

- ``dynamics``: the mass model, friction, torque limits, the Euler/RK4 step, kinematics;
- ``geometry``: signed distances, the smooth collision penalty, the hard distance metric;
- ``collision``, ``contact``, ``contact_adjoint``, ``contact_taped``: MuJoCo's contacts, their
  derivative, and the contact step on Warp's tape;
- ``mlp``: the policy's features and the packed MLP with its hand-written adjoint;
- ``adjoints``: hand-written adjoints of the step, the kinematics and the penalty;
- ``launch_structs``: the closed-loop kernels' argument structs;
- ``closed_loop_step``: the closed-loop step and the reverse sweep's pieces every fused path shares;
- ``fused``: the rollout and the gradient with one thread per world;
- ``lanes``: the rollout and the gradient with 32 threads per world;
- ``taped_steps``: the per-step kernels on Warp's tape (open loop, taped reference);
- ``batch_ops``: packing, per-design sums, column writes, flags, pose distances.

The engines (diffcodesign/engine) launch ``fused``'s, ``lanes``', ``taped_steps``' and
``batch_ops``' kernels; helpers private to a module start with ``_``.
"""
