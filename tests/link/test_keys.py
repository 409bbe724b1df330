"""Key handling: key files, env var, dev keys, field configs refusing to start, keygen."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from duss.cli import main as duss_main
from duss.errors import ConfigError
from swarmlink import dev_key, load_key, write_key_file
from swarmlink.keys import ENV_VAR


@pytest.fixture(autouse=True)
def _no_env_key(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ENV_VAR, raising=False)


def test_keygen_writes_0600_and_refuses_overwrite(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "swarm.key"
    assert duss_main(["keygen", str(path)]) == 0
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    key = load_key(path, "field")
    assert len(key.keys) == 1 and len(key.keys[0]) == 32 and not key.insecure
    assert duss_main(["keygen", str(path)]) == 2  # exists: ConfigError -> exit 2
    assert "refusing to overwrite" in capsys.readouterr().err
    assert load_key(path, "field") == key


def test_keygen_rollover_steps(tmp_path: Path) -> None:
    path = tmp_path / "swarm.key"
    assert duss_main(["keygen", str(path), "--promote"]) == 2  # no file yet
    write_key_file(path)
    (old,) = load_key(path, "field").keys
    assert duss_main(["keygen", str(path), "--promote"]) == 2  # nothing to promote
    assert duss_main(["keygen", str(path), "--add-next"]) == 0
    k1, nxt = load_key(path, "field").keys
    assert k1 == old and nxt != old
    assert duss_main(["keygen", str(path), "--promote"]) == 0
    assert load_key(path, "field").keys == (nxt, old)
    assert duss_main(["keygen", str(path), "--retire"]) == 0
    assert load_key(path, "field").keys == (nxt,)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


def test_field_config_refuses_to_start_without_a_key() -> None:
    with pytest.raises(ConfigError, match="duss keygen"):
        load_key(None, "field")


def test_field_config_refuses_world_readable_key(tmp_path: Path) -> None:
    path = write_key_file(tmp_path / "k")
    os.chmod(path, 0o644)
    with pytest.raises(ConfigError, match="chmod 600"):
        load_key(path, "field")
    assert not load_key(path, "sitl").insecure  # sitl tolerates it


def test_missing_and_malformed_key_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"not found.*duss keygen"):
        load_key(tmp_path / "nope", "field")
    bad = tmp_path / "bad"
    bad.write_text("not hex at all\n")
    with pytest.raises(ConfigError, match="hex"):
        load_key(bad, "sitl")
    short = tmp_path / "short"
    short.write_text("abcd\n")
    with pytest.raises(ConfigError, match="bytes"):
        load_key(short, "sitl")
    empty = tmp_path / "empty"
    empty.write_text("# nothing\n")
    with pytest.raises(ConfigError, match="no key"):
        load_key(empty, "sitl")
    with pytest.raises(ConfigError, match="kind"):
        load_key(None, "lab")


def test_env_var_key(monkeypatch: pytest.MonkeyPatch) -> None:
    k1, k2 = os.urandom(32), os.urandom(32)
    monkeypatch.setenv(ENV_VAR, f"{k1.hex()},{k2.hex()}")
    key = load_key(None, "field")
    assert key.keys == (k1, k2) and not key.insecure


def test_sitl_without_key_uses_insecure_dev_key() -> None:
    key = load_key(None, "sitl", dev_name="sitl-3")
    assert key.insecure and "INSECURE" in key.source
    assert key == dev_key("sitl-3")
    assert dev_key("sitl-3").keys != dev_key("sitl-4").keys
    assert key.keys[0].hex() not in repr(key)  # never print key material
