"""pickd: on-line near minimum-time path planning and control of a fruit-picking arm.

The method is Van Willigenburg et al., "On-line near minimum-time path planning and control
of an industrial robot for picking fruits": a kinematic planner (Ariadne's Clew Algorithm)
finds straight lines in joint space among plant obstacles, and each line is timed in minimum
time for decoupled double-integrator links (the paper's eqs. 1-23).
"""
