"""The real-time side of pickd: the tick, alone in its own process.

`table` turns a timed path into the setpoints of every tick (computed when the plan is made),
`controller` is the tick itself (setpoint table -> HAL -> state -> checks), `channel` the
non-blocking hand-offs between the real-time process and the rest of pickd, `process` the
process's entry point and `link` the supervisor's handle on it (a real process, or the same
controller run inline on a simulated clock for tests).
"""
