"""Put generated outputs into README.md between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->``.

``python -m groundstation.lab.bench.readme_block NAME FILE [FILE ...]`` replaces the block's text with
the files' contents, each in a fenced block under the command line that made it (the file's first line
when it starts with ``$ ``). Figures in the README are then what the commands printed, never retyped.
"""

from __future__ import annotations

import sys
from pathlib import Path


def replace_block(readme: str, name: str, files: list[Path]) -> str:
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    if begin not in readme or end not in readme:
        raise SystemExit(f"README has no {begin} ... {end} block")
    parts = [f"```\n{f.read_text().rstrip()}\n```" for f in files]
    head, rest = readme.split(begin, 1)
    _, tail = rest.split(end, 1)
    return head + begin + "\n" + "\n\n".join(parts) + "\n" + end + tail


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    path = Path("README.md")
    path.write_text(replace_block(path.read_text(), argv[0], [Path(f) for f in argv[1:]]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
