"""rig: hardware layer (cable robot, Dynamixel arm, camera), configuration and the CLI."""

__version__ = "0.1.0"
