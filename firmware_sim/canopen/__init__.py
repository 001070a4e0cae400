"""The simulated CANopen arm (firmware_sim.canopen.drives) and its SLCAN serial bridge
(firmware_sim.canopen.slcan). docs/can.md."""
