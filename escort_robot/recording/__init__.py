"""Recordings: every tick of a run in MCAP (replayed against a new configuration by
:mod:`escort_robot.runtime.replay`, which re-runs the control stack on them).

- :mod:`.schema`: channel names and schemas; :mod:`.codec`: dataclass <-> JSON.
- :mod:`.target`: the file a recording goes to (never over an existing one).
- :mod:`.layout`: what every file shares (library name, compression, channel ids).
- :mod:`.writer`: :class:`Recorder`, flushed at least every ``flush_interval_s``.
- :mod:`.scan`: the record walker that resynchronises past damage.
- :mod:`.reader`: :func:`read_recording`, also of a file cut short or damaged.
- :mod:`.recover`: :func:`recover`, a complete MCAP file from a cut or damaged one.
- :mod:`.report`: :class:`Timeline`, :func:`plot_timeline`, :func:`write_report`.

See docs/recording.md for the channels and how to open a recording in Foxglove.
"""

from .reader import Frame, Recording, RecordingReadError, read_recording
from .report import Timeline, plot_timeline, summarize, write_report
from .schema import CHANNELS, from_json, to_json
from .target import EXIT_RECORDING_STOPPED, RecordingError, open_target
from .writer import Recorder

__all__ = [
    "CHANNELS",
    "EXIT_RECORDING_STOPPED",
    "Frame",
    "Recorder",
    "Recording",
    "RecordingError",
    "RecordingReadError",
    "Timeline",
    "from_json",
    "open_target",
    "plot_timeline",
    "read_recording",
    "summarize",
    "to_json",
    "write_report",
]
