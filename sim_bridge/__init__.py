"""ODIN SITL bridge: the simulated vehicle (dynamics, ESCs, sensors, faults).

Modules: ``physics`` (RK4 of ``odin_fc.model`` plus the water surface), ``esc`` (the eight ESCs on
CAN), ``sensors`` (depth, IMU, attitude), ``faults`` (thruster fault injection), ``clock``
(lockstep clock and pacing), ``truth`` (ground-truth recording), ``simulator`` (the per-tick loop),
``launcher`` (simulator + flight controller, the run folder), ``can_server`` (python-can-remote on
loopback), ``cli`` (``odin-sim``). See docs/sitl.md.
"""
