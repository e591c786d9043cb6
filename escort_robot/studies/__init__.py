"""Offline studies: experiments run by hand to choose a design or a default, whose
results the docs keep (``python -m escort_robot.studies.action_filter`` wrote
docs/tracking_study.json). The robot never imports them; they sit in the
applications' layer beside evaluation (docs/architecture.md).
"""
