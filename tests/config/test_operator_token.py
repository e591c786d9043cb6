"""The operator token: blank or spaced tokens refused; taken from env or a credential."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from escort_robot.config_load import ConfigError, load_config
from escort_robot.config_secrets import CREDENTIAL_NAME, TOKEN_ENV, TOKEN_FILE_ENV

GOOD = "k3y-for-the-tablet-0123"


def _venue(tmp_path: Path, token: str | None, host: str = "0.0.0.0") -> Path:
    path = tmp_path / "venue.yaml"
    tok = "null" if token is None else json.dumps(token)  # YAML reads JSON strings
    path.write_text(f"operator:\n  host: {host}\n  token: {tok}\n")
    return path


def _token_problem(exc: ConfigError) -> str:
    hits = [i for i in exc.issues if i.key == "operator.token"]
    assert hits, [str(i) for i in exc.issues]
    assert all("k3y" not in str(i) for i in exc.issues)  # never printed
    return hits[0].problem


@pytest.mark.parametrize(
    ("token", "expected"),
    [
        (" " * 16, "is blank"),
        ("\t" * 20, "is blank"),
        (" " + GOOD, "visible ASCII"),
        (GOOD + "\n", "visible ASCII"),
        ("k3y for the tablet 0123", "visible ASCII"),
        ("k3y-short", "at least 16 characters"),
        ("k" * 300, "at most 256 characters"),
        ("k3y-ünïcode-tøken-1234", "visible ASCII"),
    ],
)
def test_a_token_that_could_never_match_is_refused(
    tmp_path: Path, token: str, expected: str
) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(venue=_venue(tmp_path, token), environ={})
    assert expected in _token_problem(info.value)


def test_a_good_token_in_the_venue_file_still_works(tmp_path: Path) -> None:
    cfg = load_config(venue=_venue(tmp_path, GOOD), environ={})
    assert cfg.operator.token == GOOD


def test_token_from_the_environment(tmp_path: Path) -> None:
    cfg = load_config(venue=_venue(tmp_path, None), environ={TOKEN_ENV: GOOD})
    assert cfg.operator.token == GOOD


def test_the_environment_replaces_the_files_token(tmp_path: Path) -> None:
    other = "another-token-of-the-venue"
    cfg = load_config(venue=_venue(tmp_path, other), environ={TOKEN_ENV: GOOD})
    assert cfg.operator.token == GOOD


def test_token_from_a_file_named_in_the_environment(tmp_path: Path) -> None:
    secret = tmp_path / "token"
    secret.write_text(GOOD + "\n")  # as `echo` writes it: the newline is dropped
    cfg = load_config(venue=_venue(tmp_path, None), environ={TOKEN_FILE_ENV: str(secret)})
    assert cfg.operator.token == GOOD


def test_token_from_systemd_credentials(tmp_path: Path) -> None:
    creds = tmp_path / "creds"
    creds.mkdir()
    (creds / CREDENTIAL_NAME).write_text(GOOD)
    cfg = load_config(venue=_venue(tmp_path, None), environ={"CREDENTIALS_DIRECTORY": str(creds)})
    assert cfg.operator.token == GOOD


def test_a_credentials_directory_without_ours_is_ignored(tmp_path: Path) -> None:
    creds = tmp_path / "creds"
    creds.mkdir()
    cfg = load_config(environ={"CREDENTIALS_DIRECTORY": str(creds)})
    assert cfg.operator.token is None


def test_a_blank_token_from_the_environment_is_refused_naming_it(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(venue=_venue(tmp_path, None), environ={TOKEN_ENV: " " * 16})
    issue = next(i for i in info.value.issues if i.key == "operator.token")
    assert issue.file == f"environment {TOKEN_ENV}" and issue.problem == "is blank"


def test_a_missing_token_file_is_refused(tmp_path: Path) -> None:
    missing = tmp_path / "nope"
    with pytest.raises(ConfigError) as info:
        load_config(environ={TOKEN_FILE_ENV: str(missing)})
    issue = next(i for i in info.value.issues if i.key == "operator.token")
    assert str(missing) in issue.file and "cannot read" in issue.problem


def test_two_sources_at_once_are_refused(tmp_path: Path) -> None:
    secret = tmp_path / "token"
    secret.write_text(GOOD)
    with pytest.raises(ConfigError) as info:
        load_config(environ={TOKEN_ENV: GOOD, TOKEN_FILE_ENV: str(secret)})
    assert "given twice" in _token_problem(info.value)
