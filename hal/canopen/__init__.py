"""The HAL backend "canopen": the MK2's axes as CiA 402 drives and the gripper on one CAN bus
(python-can and the canopen package). docs/can.md."""

from hal.canopen.driver import CanopenHardware

__all__ = ["CanopenHardware"]
