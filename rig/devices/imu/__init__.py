"""Tilt sensing on the base: the WitMotion inclinometer's serial protocol, its driver and its simulator."""
