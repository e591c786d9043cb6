"""The names of the person-vector parts a head can be trained on.

Torch-free, so that the command line can offer them in ``--help`` without importing
the training code, and the training code can read them without importing the CLI.
"""

from __future__ import annotations

FEATURES = ("tokens", "colour", "geometry")
# Action head only: the robot's own forward speed (odometry) at each frame. Box geometry
# alone cannot tell "stopped" from "lagging" while the robot moves; with ego speed it can.
ACTION_FEATURES = ("ego",)
# Action-head experiments only: inputs the run-time pipeline does not compute.
EXTRA_FEATURES = ("halves", "scene")
