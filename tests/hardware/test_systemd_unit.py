"""The shipped systemd unit: what the controller needs stays reachable."""

from __future__ import annotations

from pathlib import Path

UNIT = Path(__file__).resolve().parents[2] / "hardware" / "systemd" / "escort-robot.service"


def _service() -> dict[str, list[str]]:
    values: dict[str, list[str]] = {}
    section = None
    # Keys repeat (DeviceAllow=) and lines continue with a backslash: not an .ini file.
    for line in UNIT.read_text().splitlines():
        line = line.strip()
        if line.startswith("["):
            section = line.strip("[]")
        elif section == "Service" and "=" in line and not line.startswith("#"):
            key, _, value = line.partition("=")
            values.setdefault(key, []).append(value)
    return values


def test_the_unit_lets_espeak_reach_the_sound_devices() -> None:
    service = _service()
    assert "audio" in " ".join(service["SupplementaryGroups"]).split()
    assert "char-alsa rw" in service["DeviceAllow"]
    assert service.get("PrivateDevices", ["no"]) == ["no"]  # it would hide /dev/snd


def test_bad_configuration_is_not_restarted() -> None:
    service = _service()
    assert service["Restart"] == ["on-failure"]
    assert "2" in service["RestartPreventExitStatus"][0].split()
