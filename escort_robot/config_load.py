"""Load defaults + venue + robot YAML into one validated :class:`Config`.

Every error names the file, the dotted key, the value and what is allowed; all
errors are collected and reported together.
"""

from __future__ import annotations

import ipaddress
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from escort_robot.config import AxisLimits, Config, Limits
from escort_robot.config_secrets import TOKEN_ENV, operator_token_from, token_problem
from escort_robot.config_yaml import MAX_FILE_BYTES, YamlLimitError, load_yaml_text

ROBOT_SECTION = "robot"
_VENUE_SECTIONS = frozenset(Config.model_fields) - {ROBOT_SECTION}
DEFAULT_ROBOT = "diffbot"


@dataclass(frozen=True)
class ConfigIssue:
    file: str
    key: str
    value: Any
    problem: str

    def __str__(self) -> str:
        return f"{self.file}: {self.key} = {self.value!r}: {self.problem}"


class ConfigError(Exception):
    """One or more problems in the configuration files."""

    def __init__(self, issues: list[ConfigIssue]) -> None:
        self.issues = issues
        super().__init__("\n".join(self.lines()))

    def lines(self, limit: int = 20) -> list[str]:
        """One line per problem, the first ``limit`` of them: a file of a thousand
        unknown keys is one mistake, not a thousand lines to scroll past."""
        out = [str(i) for i in self.issues[:limit]]
        if len(self.issues) > limit:
            out.append(f"... and {len(self.issues) - limit} more")
        return out


def config_dir() -> Path:
    """The folder with defaults.yaml, venues/, robots/ and scenarios/."""
    override = os.environ.get("ESCORT_ROBOT_CONFIG_DIR")
    if override:
        return Path(override)
    return Path(str(resources.files("escort_robot.configs")))


def resolve(kind: str, spec: str | Path) -> Path:
    """A venue/robot/scenario given by name ('airport') or by path."""
    path = Path(spec)
    if path.suffix in (".yaml", ".yml") or path.exists() or os.sep in str(spec):
        return path
    return config_dir() / kind / f"{spec}.yaml"


def read_yaml(path: Path) -> dict[str, Any]:
    """Safe-load one YAML mapping, with errors that name the file and line.

    Through :mod:`escort_robot.config_yaml`: duplicate keys, aliases, deep nesting and
    oversized files are refused before anything is built.
    """
    if path.exists() and not path.is_file():  # a FIFO would block open(); /dev/zero
        problem = "is a folder" if path.is_dir() else "not a regular file"
        raise ConfigError([ConfigIssue(str(path), "<file>", None, problem)])
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)  # never more than the limit
        text = raw.decode("utf-8")
    except FileNotFoundError:
        raise ConfigError([ConfigIssue(str(path), "<file>", None, "file not found")]) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError([ConfigIssue(str(path), "<file>", None, f"cannot read: {exc}")]) from None
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(
            [
                ConfigIssue(
                    str(path),
                    "<file>",
                    None,
                    f"larger than {MAX_FILE_BYTES // 1024} KiB: not a configuration file",
                )
            ]
        )
    try:
        data = load_yaml_text(text)
    except YamlLimitError as exc:
        raise ConfigError([ConfigIssue(str(path), "<yaml>", None, f"refused: {exc}")]) from None
    except yaml.YAMLError as exc:
        where = ""
        mark = getattr(exc, "problem_mark", None)
        if mark is not None:
            where = f" at line {mark.line + 1}, column {mark.column + 1}"
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(
            [ConfigIssue(str(path), "<yaml>", None, f"not valid YAML{where}: {problem}")]
        ) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(
            [ConfigIssue(str(path), "<top>", type(data).__name__, "must be a mapping of sections")]
        )
    return data


def _merge(
    base: dict[str, Any], over: Mapping[str, Any], source: str, prov: dict[str, str], prefix: str
) -> None:
    """Deep-merge ``over`` into ``base``, recording which file set each key."""
    for key, value in over.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            prov.setdefault(dotted, source)
            _merge(base[key], value, source, prov, dotted + ".")
        else:
            base[key] = _plain(value)
            prov[dotted] = source
            for sub in _leaf_keys(value, dotted):
                prov[sub] = source


def _plain(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _leaf_keys(value: Any, prefix: str) -> list[str]:
    if not isinstance(value, Mapping):
        return []
    out = []
    for k, v in value.items():
        out.append(f"{prefix}.{k}")
        out.extend(_leaf_keys(v, f"{prefix}.{k}"))
    return out


def _source_of(key: str, prov: Mapping[str, str], fallback: str) -> str:
    parts = key.split(".")
    while parts:
        found = prov.get(".".join(parts))
        if found:
            return found
        parts.pop()
    return fallback


def load_config(
    venue: str | Path | None = None,
    robot: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
    environ: Mapping[str, str] | None = None,
) -> Config:
    """Merge defaults.yaml, then the venue's overrides, then the robot; validate.

    The operator token may come from ``environ`` (default: the process environment)
    instead, see :mod:`escort_robot.config_secrets`; it replaces the files' token.
    """
    defaults_path = config_dir() / "defaults.yaml"
    merged: dict[str, Any] = {}
    prov: dict[str, str] = {}
    issues: list[ConfigIssue] = []

    layers: list[tuple[str, dict[str, Any]]] = []
    defaults = read_yaml(defaults_path)
    layers.append((str(defaults_path), defaults))
    if venue is not None:
        vpath = resolve("venues", venue)
        vdata = read_yaml(vpath)
        for key in vdata:
            if key == ROBOT_SECTION:
                issues.append(
                    ConfigIssue(str(vpath), key, "...", "robot settings belong in a robot file")
                )
        layers.append((str(vpath), {k: v for k, v in vdata.items() if k != ROBOT_SECTION}))
    rpath = resolve("robots", robot if robot is not None else DEFAULT_ROBOT)
    layers.append((str(rpath), {ROBOT_SECTION: read_yaml(rpath)}))
    if overrides:
        layers.append(("<overrides>", dict(overrides)))
    secrets = operator_token_from(os.environ if environ is None else environ)
    if len(secrets) > 1:
        names = " and ".join(t.source for t in secrets)
        issues.append(ConfigIssue(names, "operator.token", "***", "given twice: keep one"))
    for secret in secrets[:1]:
        if secret.problem is not None:
            issues.append(ConfigIssue(secret.source, "operator.token", None, secret.problem))
        else:
            layers.append((secret.source, {"operator": {"token": secret.token}}))

    for source, data in layers:
        _merge(merged, data, source, prov, "")

    try:
        cfg = Config.model_validate(merged)
    except ValidationError as exc:
        fallback = str(defaults_path)
        issues += _validation_issues(exc, Config, lambda key: _source_of(key, prov, fallback))
        raise ConfigError(issues) from None
    issues.extend(cross_field_issues(cfg, prov, str(defaults_path)))
    if issues:
        raise ConfigError(issues)
    return cfg


M = TypeVar("M", bound=BaseModel)


def load_model(path: Path, model: type[M]) -> M:
    """Safe-load one YAML file into a pydantic model, with this module's errors."""
    data = read_yaml(path)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_validation_issues(exc, model, lambda key: str(path))) from None


def _validation_issues(
    exc: ValidationError, root: type[BaseModel], source: Any
) -> list[ConfigIssue]:
    issues = []
    for err in exc.errors():
        key = ".".join(str(p) for p in err["loc"]) or "<top>"
        value = err.get("input")
        if err["type"] == "extra_forbidden":
            problem = "unknown key"
            allowed = _allowed_keys(err["loc"], root)
            if allowed:
                problem += f" (allowed here: {', '.join(allowed)})"
        else:
            problem = err["msg"]
        if isinstance(value, dict):
            value = "{...}"
        issues.append(ConfigIssue(source(key), key, value, problem))
    return issues


def _allowed_keys(loc: tuple[Any, ...], root: type[BaseModel] = Config) -> list[str]:
    """Field names of the section that holds an unknown key."""
    model: Any = root
    for part in loc[:-1]:
        field = model.model_fields.get(str(part)) if hasattr(model, "model_fields") else None
        if field is None:
            return []
        model = field.annotation
    if not hasattr(model, "model_fields"):
        return []
    return sorted(model.model_fields)


def cross_field_issues(cfg: Config, prov: Mapping[str, str], fallback: str) -> list[ConfigIssue]:
    """Rules that tie several keys together; each issue names the key it blames."""
    out: list[ConfigIssue] = []

    def bad(key: str, value: Any, problem: str) -> None:
        out.append(ConfigIssue(_source_of(key, prov, fallback), key, value, problem))

    e = cfg.escort
    if not e.follow_gap_m < e.lag_gap_m:
        bad("escort.lag_gap_m", e.lag_gap_m, f"must exceed escort.follow_gap_m ({e.follow_gap_m})")
    if not e.lag_gap_m < e.halt_gap_m:
        bad("escort.halt_gap_m", e.halt_gap_m, f"must exceed escort.lag_gap_m ({e.lag_gap_m})")
    if not e.prompt.lost_delay_s < e.prompt.interval_s:
        bad(
            "escort.prompt.lost_delay_s",
            e.prompt.lost_delay_s,
            f"must be below escort.prompt.interval_s ({e.prompt.interval_s})",
        )
    if not e.min_creep_speed_mps < e.cruise_speed_mps:
        bad(
            "escort.min_creep_speed_mps",
            e.min_creep_speed_mps,
            f"must be below escort.cruise_speed_mps ({e.cruise_speed_mps})",
        )
    if not e.lead_off.speed_mps < e.cruise_speed_mps:
        bad(
            "escort.lead_off.speed_mps",
            e.lead_off.speed_mps,
            f"must be below escort.cruise_speed_mps ({e.cruise_speed_mps})",
        )
    if not e.min_gap_m < e.follow_gap_m - e.slowdown.exit_margin_m:
        bad(
            "escort.min_gap_m",
            e.min_gap_m,
            f"must be below escort.follow_gap_m - slowdown.exit_margin_m "
            f"({e.follow_gap_m - e.slowdown.exit_margin_m:g} m): an escortee following at "
            "the gap the robot cruises for would be too near",
        )
    if e.slowdown.exit_margin_m >= e.follow_gap_m:
        bad("escort.slowdown.exit_margin_m", e.slowdown.exit_margin_m, "must be below follow_gap_m")
    sd = e.stop_detection
    if not sd.probability + sd.resume_probability > 1.0:
        bad(
            "escort.stop_detection.resume_probability",
            sd.resume_probability,
            f"with stop_detection.probability ({sd.probability}) must sum to more than 1, "
            "or 'stopped' and 'moving' can hold at once",
        )
    if not e.prompt.interval_s < e.lost_timeout_s:
        bad(
            "escort.prompt.interval_s",
            e.prompt.interval_s,
            f"must be shorter than escort.lost_timeout_s ({e.lost_timeout_s})",
        )
    if not e.unseen_grace_s < e.lost_timeout_s:
        bad("escort.unseen_grace_s", e.unseen_grace_s, "must be shorter than lost_timeout_s")

    p = cfg.perception
    if p.track_min_history > p.track_history_frames:
        bad(
            "perception.track_min_history",
            p.track_min_history,
            f"must be at most perception.track_history_frames ({p.track_history_frames})",
        )
    if p.action_min_valid_frames is not None and p.action_min_valid_frames > p.window_frames:
        bad(
            "perception.action_min_valid_frames",
            p.action_min_valid_frames,
            f"must be at most perception.window_frames ({p.window_frames})",
        )

    for name, limits in (("venue.limits", cfg.venue.limits), ("robot.limits", cfg.robot.limits)):
        _limit_rules(name, limits, bad)
    eff = cfg.effective_limits()
    if e.cruise_speed_mps > eff.normal.linear.velocity:
        bad(
            "escort.cruise_speed_mps",
            e.cruise_speed_mps,
            f"exceeds the normal linear velocity limit ({eff.normal.linear.velocity} m/s, "
            "venue and robot combined)",
        )

    c = cfg.control
    period_s = 1.0 / c.rate_hz
    if abs(c.rate_hz - round(c.rate_hz)) > 1e-9 or (1000.0 / c.rate_hz) % 1.0 > 1e-6:
        bad("control.rate_hz", c.rate_hz, "must give a whole number of milliseconds per tick")
    cam = cfg.robot.camera
    if c.rate_hz < cam.fps:
        bad("control.rate_hz", c.rate_hz, f"must be at least the camera rate ({cam.fps} fps)")
    if c.max_perception_age_s < 2.0 / cam.fps:
        bad(
            "control.max_perception_age_s",
            c.max_perception_age_s,
            f"must cover at least two camera frames ({2.0 / cam.fps:.3f} s)",
        )
    if cfg.robot.command_watchdog_s < 3 * period_s:
        bad(
            "robot.command_watchdog_s",
            cfg.robot.command_watchdog_s,
            f"must be at least three control periods ({3 * period_s:.3f} s)",
        )
    if c.driver_ack_timeout_s < 2 * period_s:
        bad(
            "control.driver_ack_timeout_s", c.driver_ack_timeout_s, "must be >= two control periods"
        )
    if c.driver_ack_timeout_s >= cfg.robot.command_watchdog_s:
        bad(
            "control.driver_ack_timeout_s",
            c.driver_ack_timeout_s,
            f"must be shorter than robot.command_watchdog_s ({cfg.robot.command_watchdog_s})",
        )

    op = cfg.operator
    if not _is_loopback(op.host) and not op.token:
        bad(
            "operator.host",
            op.host,
            f"is not loopback: set operator.token (or {TOKEN_ENV}) to bind there",
        )
    if op.token is not None:
        problem = token_problem(op.token)
        if problem:
            bad("operator.token", "***", problem)
    return out


def _limit_rules(name: str, limits: Limits, bad: Any) -> None:
    for axis in ("linear", "angular"):
        normal: AxisLimits = getattr(limits.normal, axis)
        emerg: AxisLimits = getattr(limits.emergency, axis)
        for quantity in ("acceleration", "jerk"):
            n, m = getattr(normal, quantity), getattr(emerg, quantity)
            if m < n:
                bad(
                    f"{name}.emergency.{axis}.{quantity}",
                    m,
                    f"must be at least the normal {quantity} ({n})",
                )
        for prof, lim in (("normal", normal), ("emergency", emerg)):
            for quantity in ("velocity", "acceleration", "jerk"):
                v = getattr(lim, quantity)
                if not math.isfinite(v):
                    bad(f"{name}.{prof}.{axis}.{quantity}", v, "must be finite")


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def config_as_dict(cfg: Config) -> dict[str, Any]:
    data = cfg.model_dump(mode="json")
    if data["operator"].get("token"):
        data["operator"]["token"] = "***"
    return data
