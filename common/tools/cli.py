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
    "sim": ("wavedrive.netem.sim_cli", "run a scenario in the deterministic in-process simulator"),
    "vehicle": ("wavedrive.vehicle.process", "the vehicle process: 50 Hz wave follower + controller + actuator backend, camera"),
    "operator": ("wavedrive.operator.process", "the operator process: input device, wave leader, camera view and HUD"),
    "camera": ("wavedrive.vehicle.camera_process", "the camera process (the vehicle spawns it): capture or render, H.264/JPEG, "
                                                   "rate control from the operator's receiver reports"),
    "demo": ("wavedrive.common.tools.demo", "simulated vehicle and operator on this machine, over Zenoh"),
    "dashboard": ("wavedrive.common.telemetry.dashboard", "telemetry to rerun: live viewer, web viewer, .rrd file, raw message log"),
    "replay": ("wavedrive.common.telemetry.rawlog", "re-publish a raw message log on Zenoh at the recorded pace"),
    "echo": ("wavedrive.common.tools.echo", "print decoded messages on a key expression (one line each)"),
    "router": ("wavedrive.common.tools.router", "a Zenoh router, for both ends to meet over 4G"),
    "netem": ("wavedrive.netem.cli", "delay-injecting bridge between two key spaces (GEV delay, loss, traces); 'fit FILE.csv', 'set'"),
    "vesc-emulator": ("wavedrive.vehicle.vesc.emulator", "emulate a VESC (firmware side, scale-car model) on a pseudo-terminal"),
    "keygen": ("wavedrive.common.tools.keygen", "write a new per-vehicle command key file (mode 0600)"),
    "estop": ("wavedrive.common.tools.estop", "send an authenticated e-stop to a vehicle"),
    "pose-ext": ("wavedrive.common.tools.pose_ext", "publish an external pose (motion capture, GNSS-RTK, UWB) from a CSV file for "
                                                    "the vehicle's state estimate"),
    "bench": (
        {
            "sim": ("wavedrive.netem.studies.bench_sim", "simulator speed and RBFN controller step time"),
            "compile": ("wavedrive.netem.studies.bench_compile", "the simulator's period with its Python compiled by Cython "
                                                                 "against the same source interpreted (needs Cython)"),
            "transport": ("wavedrive.netem.studies.bench_transport", "control latency, camera latency, loop jitter, RSS over Zenoh"),
            "netem": ("wavedrive.netem.studies.bench_netem", "netem fidelity: scheduled vs realized delay, KS test against the GEV, with "
                                                             "waves and camera flowing"),
            "vesc": ("wavedrive.netem.studies.bench_vesc", "VESC frame decoder throughput and pty round-trip latency"),
            "controllers": ("wavedrive.netem.studies.bench_controllers", "step time of every controller on the same inputs"),
            "nmpc": ("wavedrive.netem.studies.bench_nmpc", "the tables' NMPC runs with the solvers' previous and current options: "
                     "step time and the largest change of a table metric"),
            "sweep": ("wavedrive.netem.studies.bench_sweep", "sweep runs per second and per-run overhead: 1 and 2 local processes, a "
                                                             "local Dask scheduler"),
            "video-link": ("wavedrive.netem.studies.bench_video_link", "the camera's rate control over a shared uplink "
                                                                        "(capacity step and LTE-like trace, FIFO and priority) "
                                                                        "on a virtual clock: adaptation time, queue, frame rate"),
            "video": ("wavedrive.netem.studies.bench_video", "camera codecs: H.264 vs JPEG encode/decode time, bytes/frame, bitrate, "
                                                             "PSNR, reconfiguration cost"),
            "safety": ("wavedrive.netem.studies.bench_safety", "stopping time/distance after link loss; watchdog threshold statistics"),
            "estimator": ("wavedrive.netem.studies.bench_estimator", "state estimator vs the plant with realistic sensors: dead "
                                                                     "reckoning, motion capture, UWB"),
        },
        "benchmarks (print what they measure)",
    ),
    "experiment": (
        {
            "live": ("wavedrive.netem.studies.live", "a scenario driven by vehicle, netem and operator processes over Zenoh, vs the "
                                                     "simulator"),
            "predictive": ("wavedrive.netem.studies.predictive", "the predictive display: lane changes at 60-800 ms each way, "
                                                                 "prediction off vs on, and the predictor's own error"),
            "passivity": ("wavedrive.netem.studies.passivity", "wave-channel passivity under jitter and loss: none vs each strategy"),
            "channels": ("wavedrive.netem.studies.channels", "wave channel 2 as (δ̇, φ) and as (δ̇, r): speeds, delays, loss, a k2 "
                                                             "sweep; stability and the paper's metrics"),
            "tune": ("wavedrive.netem.studies.tune_cli", "tune a baseline's gains (PID: Ziegler-Nichols + IAE grid search) or the double "
                                                         "lane change driver (dlc-driver)"),
            "fair": ("wavedrive.netem.studies.fair", "a fair longitudinal comparison: rbfn, pid, lqr, mpc re-tuned by one search "
                                                     "of equal effort on the ideal and the realistic plant"),
            "tables": ("wavedrive.netem.studies.tables_cli", "regenerate every table of the paper (ours beside theirs)"),
            "readme": ("wavedrive.netem.studies.readme_cli", "rewrite the README's result tables (between tables:begin/end "
                                                             "markers) from a results.json"),
            "sensors": ("wavedrive.netem.studies.sensor_study", "the scale car's lane change with ideal and realistic sensors "
                                                                "(the state estimate, with and without an external pose)"),
            "sweep": ("wavedrive.netem.studies.sweep", "a grid or Monte-Carlo sweep of simulator runs into one table (resumable; local or "
                                                       "Dask)"),
        },
        "paper experiments and studies",
    ),
}


def _resolve(parser: argparse.ArgumentParser, table: dict, argv: list[str], prog: str):
    """Find the command module for argv and parse its arguments: (module, args).

    Prints help or a clear error and raises SystemExit when argv names no command.
    """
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
        raise SystemExit(2)
    name, rest = argv[0], argv[1:]
    target, help_text = table[name]
    sub = argparse.ArgumentParser(prog=f"{prog} {name}", description=help_text)
    if isinstance(target, dict):
        return _resolve(sub, target, rest, f"{prog} {name}")
    module = importlib.import_module(str(target))
    module.add_arguments(sub)
    return module, sub.parse_args(rest)


def _root() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="wavedrive",
        description="Delay-robust teleoperation of remote vehicles: wave variables, adaptive RBFN control, Zenoh runtime.",
    )
    p.add_argument("-V", "--version", action="store_true", help="print the version and exit")
    return p


def version() -> str:
    """The installed package's version (the project's pyproject.toml when run from a checkout)."""
    from importlib import metadata

    try:
        return metadata.version("wavedrive")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def parse(argv: list[str]):
    """Parse a command line without running it: (module, args); SystemExit on an invalid one."""
    return _resolve(_root(), COMMANDS, list(argv), "wavedrive")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] in (["--version"], ["-V"]):
        print(f"wavedrive {version()}")
        return 0
    try:
        module, args = _resolve(_root(), COMMANDS, argv, "wavedrive")
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
