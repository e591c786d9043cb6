"""Prompters: how the robot speaks to the escortee (console, log, espeak, recording)."""
