"""What the host side (hal) and the simulated hardware (firmware_sim) share of the MK2, so that
neither imports the other: the drive model (`model`: eq. 1 per link with its PID, the simulated
arm's physics), the serial protocol (`protocol`: ACL-style lines and checksummed frames), the
program-mode spline (`spline`) and the sim backend's fieldbus records (`fieldbus`); and, at the
bottom of the whole tree, the robot model every side stands on (`robot`: the profile, kinematics,
displacement bounds, frames and URDF), the errors that reach users (`errors`) and the TOML reader
(`tomlfile`). Imports nothing of pickd's above it (pyproject.toml's layers contract)."""
