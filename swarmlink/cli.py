"""`duss keygen PATH`: write a new swarm key file (mode 0600), or rotate one in place."""

from __future__ import annotations

import argparse
from pathlib import Path

from duss.errors import ConfigError
from swarmlink.keys import generate_key, load_key, write_key_file


def main_keygen(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(
        prog="duss keygen",
        description="Write a random 256-bit swarm key (hex, mode 0600). Copy the same file to "
        "the GCS and every vehicle and name it as key_file in the field config.",
    )
    ap.add_argument("path", type=Path)
    ap.add_argument("--force", action="store_true", help="overwrite an existing file")
    ap.add_argument(
        "--rotate",
        action="store_true",
        help="key rollover: put a new signing key first and keep the current one as a second, "
        "verify-only key; once every node has the new file, rotate again or drop the old line",
    )
    ns = ap.parse_args(argv)
    if ns.rotate:
        if not ns.path.exists():
            raise ConfigError(f"--rotate needs an existing key file; {ns.path} does not exist")
        old = load_key(ns.path, "field")
        write_key_file(ns.path, (generate_key(), old.keys[0]), overwrite=True)
        print(f"rotated {ns.path}: new signing key + previous key accepted for the rollover")
        return 0
    write_key_file(ns.path, overwrite=ns.force)
    print(f"wrote swarm key {ns.path} (mode 0600); set key_file: {ns.path} in the swarm config")
    return 0
