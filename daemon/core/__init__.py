"""The motion core: pure computation, no I/O, no clock, no threads.

The robot model (`robot/`: Tables 1 and 2, kinematics, displacement bounds), the scene and its
python-fcl collision world, the certified straight-line validator (`line_validator`, eq. 10),
the planner (`plan/`: Ariadne's Clew Algorithm, waypoint removal), the minimum-time timing of
each line (`timing`, eqs. 11-23) and the pick pipeline (`pick`) that `pickctl plan` runs without
any daemon. Imports nothing of rt, runtime, service or cli.
"""
