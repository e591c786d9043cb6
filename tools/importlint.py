"""Check the import contracts of pyproject.toml's [tool.importlinter] (import-linter).

import-linter finds the package by importing it; behaviours/ and hardware/ are
escort_robot.behaviours and escort_robot.hardware only in the installed layout, so
this checks the symlink tree tools/typecheck.py builds (.typecheck/), first on the
path, rather than the editable install's folders.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

# tools/ is on the path when this runs as a script (python tools/importlint.py).
from typecheck import ROOT, build_tree


def main() -> int:
    tree = build_tree()
    lint = Path(sys.executable).with_name("lint-imports")
    if not lint.exists():
        print(f"{lint}: not installed; pip install -e '.[dev]' (import-linter)", file=sys.stderr)
        return 2
    cmd = [str(lint), str(ROOT / "pyproject.toml"), "--no-cache"]
    path = os.pathsep.join(p for p in (str(tree), os.environ.get("PYTHONPATH", "")) if p)
    env = dict(os.environ, PYTHONPATH=path)
    return subprocess.call(cmd, cwd=tree, env=env)


if __name__ == "__main__":
    sys.exit(main())
