"""The simulated world: quadrotor, people, obstacles, scenarios and time stepping.

Modules: :mod:`~jitgym.sim.frames` (frames, rotations), :mod:`~jitgym.sim.quadrotor` (airframe
parameters and dynamics), :mod:`~jitgym.sim.people`, :mod:`~jitgym.sim.world`,
:mod:`~jitgym.sim.scenarios`, :mod:`~jitgym.sim.disturbance` and :mod:`~jitgym.sim.simulator`.
(No re-exports here: :mod:`jitgym.control` imports the airframe from this package.)
"""
