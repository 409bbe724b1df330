"""`duss keygen PATH`: write a new swarm key file (mode 0600), and the three rollover steps."""

from __future__ import annotations

import argparse
from pathlib import Path

from duss.errors import ConfigError
from swarmlink.keys import generate_key, load_key, write_key_file

ROLLOVER = """key rollover, one step at a time, copying the file to every node after each step:
  1. --add-next  append a new key as verify-only (everyone still signs with the old key)
  2. --promote   the newest key signs; the old one stays verify-only
  3. --retire    drop every key but the signing one"""


def main_keygen(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(
        prog="duss keygen",
        description="Write a random 256-bit swarm key (hex, mode 0600). Copy the same file to "
        "the GCS and every vehicle and name it as key_file in the field config.",
        epilog=ROLLOVER,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("path", type=Path)
    ap.add_argument("--force", action="store_true", help="overwrite an existing file")
    step = ap.add_mutually_exclusive_group()
    step.add_argument("--add-next", action="store_true", help="rollover step 1")
    step.add_argument("--promote", action="store_true", help="rollover step 2")
    step.add_argument("--retire", action="store_true", help="rollover step 3")
    ns = ap.parse_args(argv)
    if not (ns.add_next or ns.promote or ns.retire):
        write_key_file(ns.path, overwrite=ns.force)
        print(f"wrote swarm key {ns.path} (mode 0600); set key_file: {ns.path} in the config")
        return 0
    if not ns.path.exists():
        raise ConfigError(f"{ns.path} does not exist; create it first with `duss keygen PATH`")
    keys = load_key(ns.path, "field").keys
    if ns.add_next:
        new = (*keys, generate_key())
        msg = "added a verify-only next key; copy the file to every node, then --promote"
    elif ns.promote:
        if len(keys) < 2:
            raise ConfigError(f"{ns.path} has one key; run --add-next first")
        new = (keys[-1], *keys[:-1])
        msg = "the next key now signs; copy the file to every node, then --retire"
    else:
        new = keys[:1]
        msg = "kept only the signing key; copy the file to every node"
    write_key_file(ns.path, new, overwrite=True)
    print(f"{ns.path}: {msg}")
    return 0
