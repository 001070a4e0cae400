"""The Eshed Robotec MK2 over RS-232: the wire protocol (`protocol`, shared with firmware_sim) and
the pyserial driver (`driver`, the HAL backend "mk2")."""
