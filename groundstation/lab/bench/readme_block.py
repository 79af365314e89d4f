"""Put generated outputs into README.md or a docs page between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->``.

``python -m groundstation.lab.bench.readme_block [--doc PAGE] NAME FILE [FILE ...]`` (PAGE defaults to
README.md) replaces the block's text with
the files' contents, each in a fenced block under the command line that made it (the file's first line
when it starts with ``$ ``). Figures in the README are then what the commands printed, never retyped.
"""

from __future__ import annotations

import sys
from pathlib import Path


def replace_block(readme: str, name: str, files: list[Path]) -> str:
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    if begin not in readme or end not in readme:
        raise SystemExit(f"no {begin} ... {end} block in the page")
    parts = [f"```\n{f.read_text().rstrip()}\n```" for f in files]
    head, rest = readme.split(begin, 1)
    _, tail = rest.split(end, 1)
    return head + begin + "\n" + "\n\n".join(parts) + "\n" + end + tail


def main(argv: list[str]) -> int:
    path = Path("README.md")
    if argv[:1] == ["--doc"] and len(argv) > 1:
        path, argv = Path(argv[1]), argv[2:]
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    path.write_text(replace_block(path.read_text(), argv[0], [Path(f) for f in argv[1:]]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
