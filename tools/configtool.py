"""``shipatt config``: print the documented defaults, or validate a configuration file."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from firmware_py.config import ConfigError, check_ids, default_config, parse_config, to_toml
from tools.args import Parser


def load(path: str | None):
    """Configuration from a TOML file (validated, CAN IDs against the protocol's DBC), or the defaults."""
    if not path:
        return default_config()
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")     # an editor's byte-order mark is not TOML
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: not a text (TOML) file") from None
    cfg = parse_config(text, str(p))
    if cfg.ids:
        from firmware_py.codec import SCHEMA, load_database
        db = load_database()
        check_ids(cfg.ids, {n: db.get_message_by_name(n).frame_id for n in SCHEMA}, str(p))
    return cfg


def main(argv: list[str] | None = None) -> int:
    ap = Parser(prog="shipatt config", description=__doc__)
    ap.add_argument("--check", metavar="FILE", help="validate FILE and print the effective configuration (default: print the built-in defaults)")
    args = ap.parse_args(argv)
    try:
        print(to_toml(load(args.check)))
    except ConfigError as exc:
        print(f"shipatt config: {exc}", file=sys.stderr)
        return 2
    return 0
