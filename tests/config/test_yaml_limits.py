"""Hostile or mangled YAML: duplicates, aliases, depth, size and count end in one line.

Each case once passed silently (a duplicate section, an alias), hung or ran for
minutes (bombs, a million keys) or crashed with a traceback (deep nesting).
"""

from __future__ import annotations

import os
import re
import threading
from pathlib import Path

import pytest
import yaml

from escort_robot.cli import main
from escort_robot.config_load import ConfigError, load_config, read_yaml
from escort_robot.config_yaml import (
    MAX_DEPTH,
    MAX_FILE_BYTES,
    MAX_NODES,
    PureStrictLoader,
    StrictLoader,
    YamlLimitError,
)


def _venue(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "venue.yaml"
    path.write_text(text)
    return path


def _one_problem(path: Path) -> str:
    with pytest.raises(ConfigError) as info:
        load_config(venue=path)
    assert len(info.value.issues) == 1, info.value.issues[:3]
    issue = info.value.issues[0]
    assert issue.file == str(path)
    return issue.problem


def test_a_second_section_is_refused_naming_both_lines(tmp_path: Path) -> None:
    # The outside probe's case: the second block silently replaced the first.
    path = _venue(
        tmp_path,
        "escort:\n  cruise_speed_mps: 0.5\nvenue:\n  name: x\nescort:\n  lag_gap_m: 3.0\n",
    )
    problem = _one_problem(path)
    assert "duplicate key 'escort'" in problem
    assert "at line 5, column 1 (first at line 1, column 1)" in problem


def test_a_repeated_key_inside_a_section_is_refused(tmp_path: Path) -> None:
    path = _venue(tmp_path, "escort:\n  cruise_speed_mps: 0.5\n  cruise_speed_mps: 0.9\n")
    problem = _one_problem(path)
    assert "duplicate key 'cruise_speed_mps'" in problem and "line 3" in problem


def test_config_check_prints_the_duplicate_in_one_line_and_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _venue(tmp_path, "escort:\n  cruise_speed_mps: 0.5\nescort:\n  lag_gap_m: 3.0\n")
    assert main(["config", "check", "--venue", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2  # the heading and the one problem
    assert str(path) in err[1] and "duplicate key 'escort'" in err[1]


def test_an_alias_is_refused_without_expanding_it(tmp_path: Path) -> None:
    # A billion-laughs bomb, cut to five levels of ten aliases (10^5 strings) so that the
    # old loader fails this test instead of exhausting the machine's memory.
    lines = ['a0: &a0 "lol"']
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 6)]
    path = _venue(tmp_path, "\n".join(lines) + "\n")
    problem = _one_problem(path)
    assert "aliases (*a0) are not allowed" in problem
    assert "lol" not in problem  # the value is not printed, expanded or not


def test_even_a_harmless_alias_is_refused(tmp_path: Path) -> None:
    path = _venue(tmp_path, "escort:\n  follow_gap_m: &gap 2.0\n  arrival_radius_m: *gap\n")
    assert "aliases (*gap) are not allowed" in _one_problem(path)


@pytest.mark.parametrize("levels", [MAX_DEPTH + 1, 5000])
def test_deep_nesting_is_refused_not_a_recursion_error(tmp_path: Path, levels: int) -> None:
    path = _venue(tmp_path, "escort: " + "[" * levels + "]" * levels + "\n")
    # Ours past MAX_DEPTH; libyaml's own limit (1000) answers first on the deepest.
    problem = _one_problem(path)
    assert f"nested more than {MAX_DEPTH} levels deep" in problem or (
        "exceeded maximum nesting depth" in problem and levels > 1000
    )


def test_a_block_style_deep_mapping_is_refused(tmp_path: Path) -> None:
    text = "".join(f"{'  ' * i}k{i}:\n" for i in range(200)) + "  " * 200 + "x: 1\n"
    path = tmp_path / "deep.yaml"
    path.write_text(text)
    assert f"nested more than {MAX_DEPTH} levels deep" in _one_problem(path)


def test_too_many_keys_is_one_problem_not_one_per_key(tmp_path: Path) -> None:
    keys = MAX_NODES + 100
    path = _venue(tmp_path, "".join(f"k{i}: 0\n" for i in range(keys)))
    assert path.stat().st_size < MAX_FILE_BYTES  # the count is what is refused
    assert f"more than {MAX_NODES} values" in _one_problem(path)


def test_a_file_over_the_size_limit_is_refused_before_parsing(tmp_path: Path) -> None:
    path = _venue(tmp_path, "# padding\n" * (MAX_FILE_BYTES // 10 + 1))
    assert f"larger than {MAX_FILE_BYTES // 1024} KiB" in _one_problem(path)


def test_a_two_megabyte_prompt_is_refused(tmp_path: Path) -> None:
    path = _venue(tmp_path, "escort:\n  prompt:\n    lost_text: '" + "x" * 2_000_000 + "'\n")
    assert "larger than" in _one_problem(path)


def test_exponent_floats_are_numbers_as_in_yaml_1_2(tmp_path: Path) -> None:
    # PyYAML's YAML 1.1 reads 5e-2 as the string "5e-2", which a float key then refuses.
    path = _venue(tmp_path, "tracking:\n  lateral_noise_m: 5e-2\n  accel_noise_mps2: 1E0\n")
    cfg = load_config(venue=path)
    assert cfg.tracking.lateral_noise_m == 0.05
    assert cfg.tracking.accel_noise_mps2 == 1.0


def test_plain_yaml_still_reads_as_before(tmp_path: Path) -> None:
    path = tmp_path / "x.yaml"
    path.write_text("a: 1\nb: [1, 2.5, x, null, true]\nc: {d: '1e3'}\ne: 2001-01-01\n")
    data = read_yaml(path)
    assert data["a"] == 1 and data["b"] == [1, 2.5, "x", None, True]
    assert data["c"] == {"d": "1e3"}  # quoted stays a string
    assert str(data["e"]) == "2001-01-01"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("a: 1\nb: 2\na: 3\n", "duplicate key 'a' at line 3, column 1 (first at line 1,"),
        ("a: {x: 1, x: 2}\n", "duplicate key 'x' at line 1, column 11 (first at line 1, column 5)"),
        ("<<: {a: 1}\n", "merge keys (<<) are not allowed"),
        ("a: &x 1\nb: *x\n", "aliases (*x) are not allowed"),
        ("a: " + "[" * 40 + "]" * 40 + "\n", f"nested more than {MAX_DEPTH} levels deep"),
        ("".join(f"k{i}: 0\n" for i in range(MAX_NODES)), f"more than {MAX_NODES} values"),
    ],
)
@pytest.mark.parametrize("loader", sorted({PureStrictLoader, StrictLoader}, key=str))
def test_both_loaders_apply_the_rules(loader: type, text: str, expected: str) -> None:
    # StrictLoader uses libyaml's parser where PyYAML has it, else the pure-Python one.
    with pytest.raises(YamlLimitError, match=re.escape(expected)):
        yaml.load(text, Loader=loader)  # both are SafeLoader-based


def test_the_float_rule_does_not_leak_into_pyyaml() -> None:
    assert yaml.safe_load("a: 1e3") == {"a": "1e3"}  # yaml.SafeLoader itself is unchanged


def _feed_fifo(path: Path) -> None:
    try:
        fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
    except OSError:
        return  # nobody is reading: the loader did not open it
    with os.fdopen(fd, "w") as f:
        f.write("escort:\n  cruise_speed_mps: 0.5\n")


@pytest.mark.parametrize("kind", ["fifo", "folder", "device"])
def test_a_path_that_is_not_a_regular_file_is_refused_without_blocking(
    tmp_path: Path, kind: str
) -> None:
    path = tmp_path / "venue.yaml"
    if kind == "fifo":
        os.mkfifo(path)  # open() would wait for a writer for ever
        # A loader that opens it anyway gets a valid venue after 2 s (so this test fails
        # instead of hanging); with no reader the write end cannot open (ENXIO).
        threading.Timer(2.0, _feed_fifo, args=(path,)).start()
    elif kind == "folder":
        path.mkdir()
    else:
        path = Path("/dev/zero")
    with pytest.raises(ConfigError) as info:
        load_config(venue=path)
    (issue,) = info.value.issues
    assert issue.problem in ("not a regular file", "is a folder")


def test_a_thousand_unknown_keys_print_twenty_lines_and_a_count(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = _venue(tmp_path, "".join(f"k{i}: 0\n" for i in range(1000)))
    assert main(["config", "check", "--venue", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0] == "configuration invalid (1000 problem(s)):"
    assert len(err) == 22 and err[-1].strip() == "... and 980 more"
