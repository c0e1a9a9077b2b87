"""Export the demonstrations collected by `mixreplay serve` as a Minari dataset.

Writes the finished, not discarded episodes (of the named operators, or of everyone)
into a new dataset of source `human`, the same format `mixreplay record` writes, so
`mixreplay study --demos ID` uses it as is.
"""

from __future__ import annotations

import argparse
import sys

from mixreplay.data.datasets import DatasetError, default_data_dir


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `mixreplay export-demos`."""
    parser.add_argument("--db", default="demos.sqlite",
                        help="database URL or SQLite file of `mixreplay serve` "
                        "(default: demos.sqlite)")
    parser.add_argument("--dataset", required=True,
                        help="id of the new dataset, [namespace/]name-vN")
    parser.add_argument("--operator", action="append", default=None, metavar="NAME",
                        help="export only this operator's episodes (repeatable)")
    parser.add_argument("--data-dir", default=None,
                        help="data directory (default: $MIXREPLAY_DATA_DIR or ./data)")


def run(args: argparse.Namespace) -> int:
    """Export and print what was written."""
    try:
        import sqlalchemy as sa
    except ImportError:
        print("error: export-demos needs the web extra: pip install 'mixreplay[web]'",
              file=sys.stderr)
        return 2
    from pathlib import Path

    from mixreplay.demos.web import db
    from mixreplay.demos.web.export import export_demos

    url = args.db
    if "://" not in url and not Path(url).is_file():
        print(f"error: --db {url}: no such SQLite file", file=sys.stderr)
        return 2
    try:
        engine = db.make_engine(url)
        if db.current_revision(engine) is None:
            print(f"error: --db {url}: not a mixreplay serve database (no schema)",
                  file=sys.stderr)
            return 2
        db.migrate(engine)
        data_dir = args.data_dir if args.data_dir is not None else default_data_dir()
        out = export_demos(engine, args.dataset, data_dir=data_dir, operators=args.operator)
    except DatasetError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except (sa.exc.SQLAlchemyError, sa.exc.ArgumentError) as e:
        print(f"error: --db {url}: {e}", file=sys.stderr)
        return 2
    print(f"exported {out['episodes']} episodes ({out['transitions']} transitions) of "
          f"{', '.join(out['operators'])} to {out['path']}")
    return 0
