"""Write (or check) the JSON Schema files of every message: ``docs/schemas/<name>.schema.json``.

``python -m hdt_service.twin.schema_export [--out docs/schemas] [--check]``; ``--check``
exits 1 if a committed file differs from what the Structs in
:mod:`hdt_service.twin.schema` produce now.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hdt_service.twin import schema as s

DEFAULT_OUT = Path(__file__).resolve().parents[2] / "docs" / "schemas"


def render_all() -> dict[str, str]:
    """``{file name: JSON text}`` of every message's schema (stable: sorted keys, 2-space indent)."""
    return {
        f"{cls.short}.schema.json": json.dumps(s.json_schema(cls), indent=2, sort_keys=True) + "\n"
        for cls in s.ALL_MESSAGES
    }


def stale_files(out: Path) -> list[str]:
    """Names of schema files under ``out`` that are missing or differ from :func:`render_all`."""
    return [
        name for name, text in render_all().items() if not (out / name).exists() or (out / name).read_text() != text
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="folder of the schema files")
    ap.add_argument("--check", action="store_true", help="only check that the files are up to date")
    args = ap.parse_args(argv)
    if args.check:
        stale = stale_files(args.out)
        for name in stale:
            sys.stderr.write(f"{args.out / name} is out of date: run python -m hdt_service.twin.schema_export\n")
        return 1 if stale else 0
    args.out.mkdir(parents=True, exist_ok=True)
    for name, text in render_all().items():
        (args.out / name).write_text(text)
        sys.stdout.write(f"wrote {args.out / name}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
