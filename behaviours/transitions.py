"""The escort state machine's transition table, as data.

:data:`TRANSITIONS` is the single source of truth: the state machine refuses to take
a transition that is not listed here, and the table in ``docs/behaviours.md`` is rendered
from it (``tests/behaviours/test_transition_table.py`` fails when the two disagree).
Regenerate that block with::

    .venv/bin/python -c "from escort_robot.behaviours import render_markdown as r; print(r())"
"""

from __future__ import annotations

import enum
from collections.abc import Iterable
from typing import NamedTuple

from escort_robot.types import Mode


class Trigger(enum.StrEnum):
    """Why a transition fires; the names appear in the docs/behaviours.md table."""

    START = "start"
    ACQUIRED = "acquired"
    ACQUIRED_LAGGING = "acquired_lagging"
    ACQUIRE_TIMEOUT = "acquire_timeout"
    LAGGING = "lagging"
    FOLLOWING = "following"
    STOPPED = "stopped"
    LEFT_BEHIND = "left_behind"
    UNSEEN = "unseen"
    AT_GOAL = "at_goal"
    RESUMED = "resumed"
    RESUMED_LAGGING = "resumed_lagging"
    REACQUIRED = "reacquired"
    REACQUIRED_LAGGING = "reacquired_lagging"
    LEAD_OFF = "lead_off"
    LEAD_OFF_BLIND = "lead_off_blind"
    NOT_FOLLOWING = "not_following"
    MAX_PROMPTS = "max_prompts"
    LOST_TIMEOUT = "lost_timeout"
    CANCEL = "cancel"
    RESET = "reset"
    FAULT = "fault"


class Rule(NamedTuple):
    from_mode: Mode
    to_mode: Mode
    trigger: Trigger
    description: str


_M = Mode
_T = Trigger

_FAULT_DESCRIPTION = "any safety event (`fault` set): emergency stop, latched"

# The stop rule of both moving modes (escorting and slowing halt on it alike).
_STOPPED_WHEN = (
    "P(stopping) >= `stop_detection.probability` for `stop_detection.hold_s`, counted "
    "from `stop_detection.start_grace_s` after setting off or re-acquiring at the earliest, "
    "and the escortee not keeping pace (seen behind a robot moving at least half "
    "`min_creep_speed_mps`, the gap growing at under half its speed: meanwhile it creeps)"
)

TRANSITIONS: tuple[Rule, ...] = (
    Rule(_M.IDLE, _M.ACQUIRING, _T.START, "operator START"),
    Rule(_M.ACQUIRING, _M.ESCORTING, _T.ACQUIRED, "reference captured and escortee seen"),
    Rule(
        _M.ACQUIRING,
        _M.SLOWING,
        _T.ACQUIRED_LAGGING,
        "reference captured, escortee seen but already lagging",
    ),
    Rule(
        _M.ACQUIRING,
        _M.TERMINATED,
        _T.ACQUIRE_TIMEOUT,
        "no escortee for `acquire_timeout_s` since START",
    ),
    Rule(_M.ACQUIRING, _M.IDLE, _T.CANCEL, "operator CANCEL"),
    Rule(_M.ESCORTING, _M.SLOWING, _T.LAGGING, "action LAGGING or gap > `follow_gap_m`"),
    Rule(
        _M.ESCORTING,
        _M.HALTED,
        _T.STOPPED,
        _STOPPED_WHEN,
    ),
    Rule(_M.ESCORTING, _M.HALTED, _T.UNSEEN, "escortee not seen for `unseen_grace_s`"),
    Rule(_M.ESCORTING, _M.ARRIVED, _T.AT_GOAL, "`at_goal` set (within `arrival_radius_m`)"),
    Rule(_M.ESCORTING, _M.IDLE, _T.CANCEL, "operator CANCEL (controlled stop)"),
    Rule(
        _M.SLOWING,
        _M.ESCORTING,
        _T.FOLLOWING,
        "action FOLLOWING and gap < `follow_gap_m` - `slowdown.exit_margin_m`, "
        "held `slowdown.exit_hold_s`",
    ),
    Rule(
        _M.SLOWING,
        _M.HALTED,
        _T.STOPPED,
        _STOPPED_WHEN,
    ),
    Rule(
        _M.SLOWING,
        _M.HALTED,
        _T.LEFT_BEHIND,
        "seen at gap >= `halt_gap_m` for `stop_detection.hold_s`, whatever the action "
        "(same start grace as `stopped`)",
    ),
    Rule(
        _M.SLOWING,
        _M.HALTED,
        _T.UNSEEN,
        "escortee not seen for `unseen_grace_s` (not while leading off)",
    ),
    Rule(
        _M.SLOWING,
        _M.HALTED,
        _T.NOT_FOLLOWING,
        "led off `lead_off.watch_s` ago and the escortee is neither seen walking nor keeping "
        "up (seen, gap rate < half `lead_off.speed_mps`): halt again; "
        "the halt's prompts and deadline go on where they were (as for any halt within "
        "`lead_off.watch_s` after a watch that ended with them judged walking)",
    ),
    Rule(_M.SLOWING, _M.ARRIVED, _T.AT_GOAL, "`at_goal` set (within `arrival_radius_m`)"),
    Rule(_M.SLOWING, _M.IDLE, _T.CANCEL, "operator CANCEL (controlled stop)"),
    Rule(
        _M.HALTED,
        _M.ESCORTING,
        _T.RESUMED,
        "seen and P(following)+P(lagging) >= `stop_detection.resume_probability` "
        "for `stop_detection.resume_hold_s`",
    ),
    Rule(
        _M.HALTED,
        _M.SLOWING,
        _T.RESUMED_LAGGING,
        "resumed (as above) while lagging",
    ),
    Rule(
        _M.HALTED,
        _M.ESCORTING,
        _T.REACQUIRED,
        "halted because unseen: seen again within `follow_gap_m`, at once (the tracker's "
        "`reacquire_frames` confirmed them; standing right behind the robot is ready to go)",
    ),
    Rule(
        _M.HALTED,
        _M.SLOWING,
        _T.REACQUIRED_LAGGING,
        "halted because unseen: seen again beyond `follow_gap_m` but within `halt_gap_m`, "
        "at once: walk at `lead_off.speed_mps` and watch them follow, as on `lead_off`",
    ),
    Rule(
        _M.HALTED,
        _M.SLOWING,
        _T.LEAD_OFF,
        "seen within `lag_gap_m`, gap rate <= `lead_off.max_gap_rate_mps`, "
        "`lead_off.delay_s` after a prompt (one lead-off per prompt), the robot at rest: walk at "
        "`lead_off.speed_mps` and watch for `lead_off.watch_s` (stop and loss do not halt "
        "meanwhile; following ends it in `following`)",
    ),
    Rule(
        _M.HALTED,
        _M.SLOWING,
        _T.LEAD_OFF_BLIND,
        "not seen, expected within `lead_off.blind_gap_m` (the gap last seen, less what "
        "they were closing in by since; waiting below or beside the view, or hidden behind "
        "someone), `lead_off.delay_s` after a prompt, at rest: walk and "
        "watch as on `lead_off`",
    ),
    Rule(
        _M.HALTED,
        _M.TERMINATED,
        _T.MAX_PROMPTS,
        "still halted at t0 + `prompt.max_prompts` × `prompt.interval_s`",
    ),
    Rule(
        _M.HALTED,
        _M.TERMINATED,
        _T.LOST_TIMEOUT,
        "escortee not seen for `lost_timeout_s` since last measured",
    ),
    Rule(_M.HALTED, _M.ARRIVED, _T.AT_GOAL, "`at_goal` set (braked into the arrival radius)"),
    Rule(_M.HALTED, _M.IDLE, _T.CANCEL, "operator CANCEL"),
    Rule(_M.TERMINATED, _M.IDLE, _T.RESET, "operator RESET"),
    Rule(_M.ARRIVED, _M.IDLE, _T.RESET, "operator RESET"),
    Rule(_M.ARRIVED, _M.IDLE, _T.CANCEL, "operator CANCEL"),
    Rule(_M.ARRIVED, _M.ACQUIRING, _T.START, "operator START (next escort)"),
    Rule(_M.FAULT, _M.IDLE, _T.RESET, "operator RESET on a tick with no fault reported"),
    *(Rule(mode, _M.FAULT, _T.FAULT, _FAULT_DESCRIPTION) for mode in _M if mode is not _M.FAULT),
)

# (from, to, trigger) triples the state machine may take.
DECLARED: frozenset[tuple[Mode, Mode, Trigger]] = frozenset(
    (r.from_mode, r.to_mode, r.trigger) for r in TRANSITIONS
)

TABLE_HEADER: tuple[str, str, str, str] = ("From", "To", "Trigger", "When")


def rule_cells(rule: Rule) -> tuple[str, str, str, str]:
    """The four table cells of one rule, as plain strings."""
    return (rule.from_mode.value, rule.to_mode.value, rule.trigger.value, rule.description)


def render_markdown(rules: Iterable[Rule] = TRANSITIONS) -> str:
    """A GitHub-flavoured Markdown table of ``rules``, one row per rule."""
    lines = [
        "| " + " | ".join(TABLE_HEADER) + " |",
        "|" + "|".join("---" for _ in TABLE_HEADER) + "|",
    ]
    for rule in rules:
        cells = rule_cells(rule)
        for cell in cells:
            if "|" in cell or "\n" in cell:
                raise ValueError(f"transition table cell {cell!r} must not contain '|' or newlines")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
