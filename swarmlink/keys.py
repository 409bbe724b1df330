"""Swarm keys: key files, the DUSS_SWARM_KEY variable, and insecure development keys.

A key file is text: one key per line as 64 hex digits (32 bytes), `#` comments allowed. The
first key signs; every key listed verifies, which is how a key rollover works (`duss keygen
PATH --add-next / --promote / --retire`, see docs/swarmlink.md). `duss keygen PATH` writes one
with mode 0600. SITL configs without a key file use `dev_key(swarm name)`, derived from a
public string: it only keeps two simulated swarms on one host apart and protects nothing.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import stat
from dataclasses import dataclass
from pathlib import Path

from duss.errors import ConfigError

ENV_VAR = "DUSS_SWARM_KEY"
KEY_BYTES = 32
MIN_KEY_BYTES = 16
_DEV_PREFIX = b"duss-insecure-development-key/v1/"
KEYGEN_HINT = "create one with `duss keygen PATH` and set key_file: PATH in the swarm config"


@dataclass(frozen=True)
class SwarmKey:
    """The keys of a swarm: `keys[0]` signs, all of `keys` verify. `insecure` marks dev keys."""

    keys: tuple[bytes, ...]
    source: str
    insecure: bool = False

    def __post_init__(self) -> None:
        if not self.keys:
            raise ConfigError(f"no key in {self.source}")
        for k in self.keys:
            if len(k) < MIN_KEY_BYTES:
                raise ConfigError(
                    f"key in {self.source} is {len(k)} bytes; need >= {MIN_KEY_BYTES}"
                )

    def __repr__(self) -> str:  # never print key material
        return f"SwarmKey(source={self.source!r}, count={len(self.keys)}, insecure={self.insecure})"


def key_id(key: bytes) -> int:
    """One-byte hint carried in the header so a receiver tries the right key first."""
    return hashlib.sha256(b"duss-key-id" + key).digest()[0]


def dev_key(name: str) -> SwarmKey:
    """INSECURE development key derived from a public name (SITL only; anyone can derive it)."""
    k = hashlib.sha256(_DEV_PREFIX + name.encode()).digest()
    return SwarmKey((k,), source=f"dev_key({name!r}) INSECURE", insecure=True)


def generate_key() -> bytes:
    return secrets.token_bytes(KEY_BYTES)


def _parse_keys(text: str, source: str) -> tuple[bytes, ...]:
    keys: list[bytes] = []
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            keys.append(bytes.fromhex(line))
        except ValueError:
            raise ConfigError(
                f"{source}:{n}: a key line must be hex digits ({KEYGEN_HINT})"
            ) from None
    if not keys:
        raise ConfigError(f"{source} holds no key ({KEYGEN_HINT})")
    return tuple(keys)


def write_key_file(
    path: Path | str, keys: tuple[bytes, ...] | None = None, *, overwrite: bool = False
) -> Path:
    """Write a key file with mode 0600 (created that way, never world-readable in between)."""
    p = Path(path)
    keys = keys or (generate_key(),)
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(p, flags, 0o600)
    except FileExistsError:
        raise ConfigError(f"{p} exists; refusing to overwrite a key (use --force)") from None
    except OSError as exc:
        raise ConfigError(f"cannot write key file {p}: {exc.strerror}") from None
    with os.fdopen(fd, "w") as f:
        os.fchmod(f.fileno(), 0o600)
        f.write("# DUSS swarm key: first line signs, every line verifies. Keep secret.\n")
        for k in keys:
            f.write(k.hex() + "\n")
    return p


def load_key(path: Path | str | None, kind: str, *, dev_name: str = "duss-sitl") -> SwarmKey:
    """The swarm key for a config of `kind` ("sitl" or "field").

    Order: the key file `path`; else DUSS_SWARM_KEY (hex, same format as a key line, several
    keys comma-separated); else, for sitl only, the insecure `dev_key(dev_name)`. A field
    config with neither refuses to start with a ConfigError saying how to make a key. A key
    file readable by group or others is refused for field configs.
    """
    if kind not in ("sitl", "field"):
        raise ConfigError(f"unknown config kind {kind!r} (sitl or field)")
    if path is not None:
        p = Path(path)
        try:
            st = p.stat()
            text = p.read_text()
        except FileNotFoundError:
            raise ConfigError(f"key file {p} not found; {KEYGEN_HINT}") from None
        except OSError as exc:
            raise ConfigError(f"cannot read key file {p}: {exc.strerror}") from None
        if kind == "field" and st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise ConfigError(f"key file {p} is readable by others; run `chmod 600 {p}`")
        return SwarmKey(_parse_keys(text, str(p)), source=str(p))
    env = os.environ.get(ENV_VAR, "").strip()
    if env:
        return SwarmKey(_parse_keys(env.replace(",", "\n"), f"${ENV_VAR}"), source=f"${ENV_VAR}")
    if kind == "field":
        raise ConfigError(
            f"a field config needs a real swarm key: {KEYGEN_HINT} (or set {ENV_VAR})"
        )
    return dev_key(dev_name)
