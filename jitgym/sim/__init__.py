"""The simulated world: quadrotor, people, obstacles, scenarios and time stepping.

Modules: :mod:`~jitgym.sim.frames` (frames, rotations), :mod:`~jitgym.sim.quadrotor` (the
drone's dynamics), :mod:`~jitgym.sim.people`, :mod:`~jitgym.sim.world`,
:mod:`~jitgym.sim.scenarios`, :mod:`~jitgym.sim.disturbance` and :mod:`~jitgym.sim.simulator`.
The airframe's parameters are in :mod:`jitgym.airframe`, below both this package and
:mod:`jitgym.control` (which this package's simulator drives).
"""
