"""Bases: the motor driver interface (motor.py), the RoboClaw driver, its protocol and
configuration, and the simulated base with fault injection (mock_base.py)."""
