"""How long hostile configuration files take to be refused (docs/hardening.md).

    .venv/bin/python tools/bench_config_limits.py --json runs/bench/config_limits.json

Each case is written to a temporary venue file and loaded with ``load_config``; the
time is the best of three, in milliseconds, and the outcome how it ended.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from escort_robot.config_load import ConfigError, load_config


def _chain(first: str, link: str, levels: int) -> str:
    return f"a0: &a0 {first}\n" + "".join(
        f"a{i}: &a{i} {link.format(p=f'*a{i - 1}')}\n" for i in range(1, levels)
    )


CASES: dict[str, str | None] = {
    "alias bomb, 9 levels of 10": _chain("lol", "[" + ", ".join(["{p}"] * 10) + "]", 10),
    "dict bomb, 40 levels of 2": _chain("{x: 1}", "{{x: {p}, y: {p}}}", 40),
    "5000 levels of [": "escort: " + "[" * 5000 + "]" * 5000 + "\n",
    "200 levels of block mappings": "".join(f"{'  ' * i}k{i}:\n" for i in range(200)),
    "1.6 M unknown keys (12 MB)": "".join(f"k{i}: 0\n" for i in range(1_600_000)),
    "12 000 unknown keys (under the size limit)": "".join(f"k{i}: 0\n" for i in range(12_000)),
    "2 400 unknown keys (within the YAML limits)": "".join(f"k{i}: 0\n" for i in range(2_400)),
    "duplicate section": "escort:\n  cruise_speed_mps: 0.5\nescort:\n  lag_gap_m: 3.0\n",
    "2 MB prompt text": "escort:\n  prompt:\n    text: '" + "x" * 2_000_000 + "'\n",
    "shipped venue (airport)": None,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="write the results here")
    args = parser.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, text in CASES.items():
            path = Path(tmp) / "venue.yaml"
            if text is not None:
                path.write_text(text)
            best_ms, outcome = float("inf"), ""
            for _ in range(3):
                t0 = time.perf_counter()
                try:
                    load_config(venue="airport" if text is None else path, environ={})
                    outcome = "loaded"
                except ConfigError as exc:
                    outcome = f"refused ({len(exc.issues)} issue(s)): {exc.issues[0].problem}"
                best_ms = min(best_ms, (time.perf_counter() - t0) * 1e3)
            results.append({"case": name, "ms": round(best_ms, 1), "outcome": outcome[:120]})
            print(f"{best_ms:8.1f} ms  {name}: {outcome[:90]}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
