"""When a simulated escort took someone else for its escortee, and who it was.

``identity_switches`` counts the observations of someone else the controller accepted;
a person tuning a venue asks next when they happened, whose box it was and how it came
to match. This groups those observations into episodes (``EPISODE_GAP_S`` apart at
most) and keeps, for each, what the frames' labels say: whose box (a look-alike in the
escortee's colours, another passer-by, or nobody's: a phantom or a box across several
people), how far that person was from the base, how much of the escortee was in view
and how far away, and how closely the box matched the escortee's appearance.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from escort_robot.sim.closed_loop import FINAL_MODES, SimRun
from escort_robot.world.identity import is_lookalike

EPISODE_GAP_S = 0.5  # wrong-person observations at most this far apart: one episode
NOBODY = "nobody's box"  # a phantom, or a box across several people
KINDS = ("look-alike", "passer-by", NOBODY)


@dataclass(frozen=True)
class WrongObservation:
    """One accepted observation of someone else, with what its frame's labels say."""

    stamp_s: float
    identity: int | None  # whose box it was; None: nobody's
    person_range_m: float | None  # that person's distance from the base centre
    escortee_visible: float  # visible fraction of the escortee in that frame
    escortee_range_m: float
    reid_distance: float | None  # the box's appearance distance, as perception scored it


@dataclass(frozen=True)
class WrongPersonEpisode:
    start_s: float
    end_s: float
    observations: tuple[WrongObservation, ...]

    def people(self) -> dict[str, int]:
        """Whose boxes they were -> how many observations, in order of first appearance."""
        return dict(Counter(who(o.identity) for o in self.observations))

    def kinds(self) -> dict[str, int]:
        """The same by kind of box (look-alike, passer-by, nobody's box)."""
        return dict(Counter(kind_of(o.identity) for o in self.observations))

    def to_json(self) -> dict[str, Any]:
        obs = self.observations
        return {
            "start_s": round(self.start_s, 3),
            "end_s": round(self.end_s, 3),
            "observations": len(obs),
            "people": self.people(),
            "kinds": self.kinds(),
            "person_range_m": _span(o.person_range_m for o in obs),
            "escortee_visible": _span(o.escortee_visible for o in obs),
            "escortee_range_m": _span(o.escortee_range_m for o in obs),
            "reid_distance": _span(o.reid_distance for o in obs),
        }


def describe(episode: dict[str, Any]) -> str:
    """One line from an episode's JSON (summary.json's ``wrong_person_episodes``):
    ``57.97-58.60 s, 19 obs.: look-alike 1014560177 at 0.70-1.30 m; the escortee ...``."""
    j = episode
    where = "" if j["person_range_m"] is None else f" at {_fmt(j['person_range_m'], ' m')}"
    visible = _fmt([100 * v for v in j["escortee_visible"]], " %", digits=0)
    reid = "" if j["reid_distance"] is None else f"; ReID distance {_fmt(j['reid_distance'])}"
    return (
        f"{_fmt([j['start_s'], j['end_s']], ' s')}, {j['observations']} obs.: "
        f"{_people(j['people'])}{where}; the escortee "
        f"{_fmt(j['escortee_range_m'], ' m')} away, {visible} in view{reid}"
    )


def who(identity: int | None) -> str:
    """``look-alike 1014560177``, ``passer-by 973284`` or ``nobody's box``."""
    return NOBODY if identity is None else f"{kind_of(identity)} {identity}"


def kind_of(identity: int | None) -> str:
    """look-alike | passer-by | nobody's box."""
    if identity is None:
        return NOBODY
    return "look-alike" if is_lookalike(identity) else "passer-by"


def by_kind(episodes_json: Iterable[dict[str, Any]]) -> dict[str, int]:
    """Observations per kind of box over episodes' JSON (a sweep row's summary)."""
    return add_kinds(e["kinds"] for e in episodes_json)


def add_kinds(counts: Iterable[dict[str, int]]) -> dict[str, int]:
    """Sums of {kind: observations} counts, in KINDS order, kinds without any left out."""
    total: Counter[str] = Counter()
    for c in counts:
        total.update(c)
    return {k: total[k] for k in KINDS if total[k]}


def kinds_text(counts: dict[str, int]) -> str:
    """``look-alike 12, nobody's box 6`` (empty for no observations)."""
    return ", ".join(f"{k} {n}" for k, n in counts.items())


def _people(people: dict[str, int]) -> str:
    if len(people) == 1:
        return next(iter(people))
    return ", ".join(f"{name} ({n})" for name, n in people.items())


def wrong_observations(run: SimRun) -> list[WrongObservation]:
    """The observations of someone else the controller accepted as its escortee (the
    summary's ``identity_switches`` counts them), in time order, while it escorted: from
    the tick the run reached its outcome (arrived, terminated, fault) the robot only
    brakes, and what the tracker takes then steers nothing."""
    labels_at = {f.stamp_s: f.labels for f in run.frames}
    found: list[WrongObservation] = []
    for r in run.ticks:
        if r.decision.mode in FINAL_MODES:
            break  # the escort is over; the ticks after it show the brake
        obs = r.observation
        if not r.accepted or obs is None or obs.subject is None:
            continue
        if obs.subject.identity == run.escortee_identity:
            continue
        labels = labels_at[obs.stamp_s]  # every observation of a sim run is a frame's
        person = next((p for p in labels.people if p.identity == obs.subject.identity), None)
        found.append(
            WrongObservation(
                stamp_s=obs.stamp_s,
                identity=obs.subject.identity,
                person_range_m=None if person is None else person.distance_m,
                escortee_visible=labels.escortee.visible_fraction if labels.escortee else 0.0,
                escortee_range_m=labels.escortee.distance_m if labels.escortee else labels.gap_m,
                reid_distance=obs.subject.reid_distance,
            )
        )
    return found


def episodes(
    observations: Sequence[WrongObservation], gap_s: float = EPISODE_GAP_S
) -> list[WrongPersonEpisode]:
    """Consecutive observations at most ``gap_s`` apart form one episode."""
    groups: list[list[WrongObservation]] = []
    for o in sorted(observations, key=lambda o: o.stamp_s):
        if groups and o.stamp_s - groups[-1][-1].stamp_s <= gap_s:
            groups[-1].append(o)
        else:
            groups.append([o])
    return [WrongPersonEpisode(g[0].stamp_s, g[-1].stamp_s, tuple(g)) for g in groups]


def _span(values: Iterable[float | None]) -> list[float] | None:
    known = [v for v in values if v is not None]
    return [round(min(known), 3), round(max(known), 3)] if known else None


def _fmt(span: Sequence[float], unit: str = "", digits: int = 2) -> str:
    lo, hi = span
    if f"{lo:.{digits}f}" == f"{hi:.{digits}f}":
        return f"{lo:.{digits}f}{unit}"
    return f"{lo:.{digits}f}-{hi:.{digits}f}{unit}"
