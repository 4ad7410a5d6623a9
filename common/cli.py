"""The `wavedrive` console script.

Subcommands are registered here by name with the module that implements them,
so `wavedrive --help` stays fast and heavy imports (zenoh, casadi, pygame) only
happen for the command that needs them. A command module provides
``add_arguments(parser)`` and ``run(args) -> int``. A group (``bench``,
``experiment``) maps names to further commands.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help) or name -> (dict of sub-commands, help)
COMMANDS: dict[str, tuple[object, str]] = {
    "sim": ("wavedrive.vehicle.sim_cli", "run a scenario in the deterministic in-process simulator"),
    "vehicle": ("wavedrive.vehicle.process", "the vehicle process: 50 Hz wave follower + controller + actuator backend, camera"),
    "operator": ("wavedrive.operator.process", "the operator process: input device, wave leader, camera view and HUD"),
    "demo": ("wavedrive.common.demo", "simulated vehicle and operator on this machine, over Zenoh"),
    "echo": ("wavedrive.common.echo", "print decoded messages on a key expression (one line each)"),
    "router": ("wavedrive.common.router", "a Zenoh router, for both ends to meet over 4G"),
    "keygen": ("wavedrive.common.keygen", "write a new per-vehicle command key file (mode 0600)"),
    "estop": ("wavedrive.common.estop", "send an authenticated e-stop to a vehicle"),
    "bench": (
        {
            "sim": ("wavedrive.vehicle.bench", "simulator speed and RBFN controller step time"),
            "transport": ("wavedrive.common.bench_transport", "control latency, camera latency, loop jitter, RSS over Zenoh"),
            "safety": ("wavedrive.vehicle.safety_bench", "stopping time/distance after link loss; watchdog threshold statistics"),
        },
        "benchmarks (print what they measure)",
    ),
    "experiment": (
        {},
        "paper experiments and studies",
    ),
}


def _build(parser: argparse.ArgumentParser, table: dict, argv: list[str], prog: str) -> int:
    names = sorted(table)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in table:
        width = max((len(n) for n in names), default=4)
        lines = [f"  {n:<{width}}  {table[n][1]}" for n in names]
        parser.epilog = "commands:\n" + "\n".join(lines)
        parser.formatter_class = argparse.RawDescriptionHelpFormatter
        parser.add_argument("command", choices=names, metavar="COMMAND")
        if argv and argv[0] not in ("-h", "--help") and argv[0] not in table:
            parser.parse_args(argv[:1])  # prints a clear "invalid choice" error and exits 2
        parser.parse_args(["--help"] if not argv else argv[:1])
        return 2
    name, rest = argv[0], argv[1:]
    target, help_text = table[name]
    sub = argparse.ArgumentParser(prog=f"{prog} {name}", description=help_text)
    if isinstance(target, dict):
        return _build(sub, target, rest, f"{prog} {name}")
    module = importlib.import_module(str(target))
    module.add_arguments(sub)
    args = sub.parse_args(rest)
    return int(module.run(args) or 0)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="wavedrive",
        description="Delay-robust teleoperation of remote vehicles: wave variables, adaptive RBFN control, Zenoh runtime.",
    )
    try:
        return _build(parser, COMMANDS, argv, "wavedrive")
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
