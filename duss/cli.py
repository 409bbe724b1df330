"""`duss SUBCOMMAND ...`: one console command, each subcommand owned by its room.

Subcommands are looked up lazily so that `duss sitl` does not import Textual and `duss gcs` does
not import the simulator. Each target is `module:function` taking argv and returning an exit code.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence

from duss.errors import DussError
from duss.launch import exit_code

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "sitl": ("sitl.cli:main", "run N simulated PX4 multirotors on the MAVLink wire"),
    "agent": ("agent.cli:main", "run the per-vehicle daemon (CVPF + MAVSDK offboard)"),
    "gcs": ("gcs.cli:main_tui", "the Textual ground control station"),
    "mission": ("gcs.cli:main_mission", "run a mission file headless (duss mission run FILE)"),
    "demo": ("duss.demo:main", "fly the paper's experiment on the built-in simulator"),
    "netlab": ("duss.netlab:main", "network namespaces: every node on a host of its own"),
    "report": ("report.cli:main", "score a flight from its logs: metrics, plots, report.md"),
    "keygen": ("swarmlink.cli:main_keygen", "write a new swarm key file"),
}


def _usage() -> str:
    lines = ["usage: duss SUBCOMMAND [options]", "", "subcommands:"]
    lines += [f"  {name:<8} {help_}" for name, (_, help_) in SUBCOMMANDS.items()]
    lines.append("\nrun `duss SUBCOMMAND --help` for its options")
    return "\n".join(lines)


def _resolve(target: str) -> Callable[[list[str]], int]:
    module_name, func_name = target.split(":")
    module = importlib.import_module(module_name)
    func: Callable[[list[str]], int] = getattr(module, func_name)
    return func


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in SUBCOMMANDS:
        print(f"duss: unknown subcommand {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    try:
        return _resolve(SUBCOMMANDS[name][0])(rest)
    except DussError as exc:
        print(f"duss {name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM / SIGHUP where children are ours
        return exit_code(exc)


if __name__ == "__main__":
    sys.exit(main())
