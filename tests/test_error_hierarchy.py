"""One error hierarchy (duss/errors.py): every error class of ours has one of three roots.

DussError for every room that may import duss.errors; cvpf.CvpfError and
flightlog.FlightLogError for the two rooms that import nothing of ours. Errors are Exceptions;
a BaseException that is not one (duss.launch.Terminated, a KeyboardInterrupt) is a way out, not
an error, and must not be caught by `except Exception` (tests/demo/test_launch.py).
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil

import pytest

from cvpf import CvpfError
from duss.errors import DussError
from flightlog import FlightLogError

ROOMS = ("duss", "cvpf", "sitl", "swarmlink", "swarmconfig", "agent", "gcs", "flightlog", "report")
ROOTS = {"cvpf": CvpfError, "flightlog": FlightLogError}


def error_classes() -> list[type[Exception]]:
    found: dict[str, type[Exception]] = {}
    for room in ROOMS:
        pkg = importlib.import_module(room)
        names = [room] + [m.name for m in pkgutil.walk_packages(pkg.__path__, f"{room}.")]
        for name in names:
            if name.endswith("__main__"):
                continue
            mod = importlib.import_module(name)
            for _, obj in inspect.getmembers(mod, inspect.isclass):
                if issubclass(obj, Exception) and obj.__module__ == name:
                    found[f"{name}.{obj.__qualname__}"] = obj
    return list(found.values())


def test_the_walk_finds_the_errors_of_every_room() -> None:
    names = {c.__name__ for c in error_classes()}
    assert {
        "ConfigError",
        "MessageError",
        "FormationPlanError",
        "CvpfParamError",
        "FormationError",
        "FlightLogError",
        "CommandError",
    } <= names


@pytest.mark.parametrize("cls", error_classes(), ids=lambda c: f"{c.__module__}.{c.__name__}")
def test_every_error_has_its_rooms_root(cls: type[Exception]) -> None:
    room = cls.__module__.split(".")[0]
    root = ROOTS.get(room, DussError)
    assert issubclass(cls, root), f"{cls.__module__}.{cls.__name__} is not a {root.__name__}"
