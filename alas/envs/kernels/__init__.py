"""Warp kernels for the env's stable maths after the physics (``sim.env_kernels``), each the counterpart of torch
code that stays the reference:

- ``obs``: the self / env observation windows (history shift with refill, current heading frame) and the critic
  (``obs_builder``, ``observations.History``);
- ``height``: the height map's ray origins, its ray cast in primitive-only scenes and the surface-minus-pelvis
  heights (``height_scan``);
- ``reset`` with ``sizing`` and ``carry_start``: the masked reset maths (``HSIEnv._reset_worlds``, ``resets``,
  ``sizing``, ``carry_start``);
- ``plan``: the plan state machine and its reward (``longhorizon.Plan.advance``, ``StepOutcome.reward``);
- ``skills``: the four skill steps with the shared approach term, ratchet, path interpolation and footprint test
  (``tasks.follow``, ``tasks.carry``, ``tasks.climb``, ``tasks.sit``, ``tasks.approach``, ``tasks.ratchet``,
  ``tasks.context.path_at``);
- ``regularisers``: the reward's regularisers (``HSIEnv._regularisers``);
- ``rotations``: the rotation helpers they share; ``replay``: bound tensors and captured launch sequences.

``alas.envs.env_kernels.EnvKernels`` binds them to one env and launches them, a captured graph per sequence.
"""
