"""palletrack command line: one entry point with subcommands.

Each command parses its arguments, loads the config, builds the pipeline, runs it and
reports. Heavy imports happen inside the commands so ``--help`` stays instant.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
from pathlib import Path


class CommandError(Exception):
    """An expected failure of a command (unknown scenario, missing extra, diverged
    simulation): reported on one line, without a traceback. Bugs are not caught."""

    def __init__(self, message: str, exit_code: int = 2):
        super().__init__(message)
        self.exit_code = exit_code


# optional packages -> the pip extra that installs them (pyproject.toml)
_EXTRA_OF = {"mujoco": "sim", "tqdm": "sim", "matplotlib": "plots", "zenoh": "live"}


def _installed(module: str) -> bool:
    """Whether ``module`` can be found, without importing it: importing mujoco here would
    happen before ``palletrack.sim`` chooses its GL backend (``MUJOCO_GL``)."""
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:  # an import hook that rules the package out
        return False


def _require(command: str, modules: list[str]) -> None:
    """Fail with the extra to install before a command starts work it cannot finish."""
    missing = [m for m in modules if not _installed(m)]
    if missing:
        extras = ",".join(dict.fromkeys(_EXTRA_OF[m] for m in missing))
        raise CommandError(
            f"`palletrack {command}` needs {', '.join(missing)}, not installed: "
            f"pip install 'palletrack[{extras}]' (or `make venv` in a checkout)"
        )


def _sim_modules(args) -> list[str]:
    """What simulate/reproduce import: the simulator, plots, and tqdm for the bars."""
    return ["mujoco", "matplotlib"] + ([] if args.no_progress else ["tqdm"])


def _check_scenarios(cfg, names, overrides) -> None:
    """Every name registered and its config valid (with the user's overrides), before the
    first run starts: a typo in the fifth name should not cost four simulations."""
    from .sim import SCENARIOS, scenario_config

    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise CommandError(
            f"unknown scenario{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}; "
            f"known: {', '.join(SCENARIOS)}"
        )
    for name in names:
        scenario_config(cfg, SCENARIOS[name], overrides)  # raises ConfigError


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=None, help="YAML file layered on the built-in defaults")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY.PATH=VALUE",
        help="override one config value (YAML syntax), repeatable: --set controller.tilt_threshold_deg=0.3",
    )


def _load(args, with_overrides: bool = True):
    from .config import load_config

    return load_config(args.config, args.overrides if with_overrides else ())


def cmd_config(args) -> int:
    from .config import config_to_yaml

    sys.stdout.write(config_to_yaml(_load(args)))
    return 0


def cmd_kinematics(args) -> int:
    from .kinematics.report import kinematics_report

    cfg = _load(args)
    report = kinematics_report(cfg)
    print(report.to_text())
    return 0 if report.ok else 1


def _progress_factory(enabled: bool):
    """A tqdm bar per run, in simulated seconds."""
    if not enabled:
        return None
    from tqdm import tqdm

    def for_run(name: str):
        bar = tqdm(total=1.0, desc=f"{name:<14}", unit="s sim", leave=True, bar_format="{desc} {bar} {n:.1f}/{total:.0f} s sim [{elapsed}]")
        def update(t: float, t_max: float) -> None:
            bar.total = t_max
            bar.n = min(t, t_max)
            if t >= t_max:
                bar.close()
            else:
                bar.refresh()
        return update

    return for_run


def _report(results, out: Path) -> None:
    from .experiments import results_table

    print()
    print(results_table([r.record for r in results]))
    print(f"\nwrote {out / 'results.json'}, effective configs and plots in {out}/")


def _diverged(exc) -> CommandError:
    return CommandError(f"simulation diverged: {exc}", exit_code=1)


# --- record / replay (issue 10) -------------------------------------------------------
def _bag_recorders(args, single: bool = False):
    """``--record PATH``: the bag writers of a command's runs (None without the option)."""
    if args.record is None:
        return None
    _require(args.command, ["rosbags"])
    from .record.bag import BagRecorders

    try:
        return BagRecorders(args.record, single)
    except FileExistsError as exc:
        raise CommandError(str(exc)) from exc


def cmd_replay(args) -> int:
    from .record.replay import ReplayError, replay_command

    try:
        return replay_command(args)
    except ReplayError as exc:
        raise CommandError(str(exc)) from exc


def _add_record_arg(p, what: str) -> None:
    p.add_argument("--record", type=Path, default=None, metavar="PATH",
                   help=f"write {what} as a ROS 2 bag (MCAP, zstd; see docs/record.md)")


def cmd_frames(args) -> int:
    from .record.frames import frames_command
    from .record.replay import ReplayError

    try:
        return frames_command(args)
    except ReplayError as exc:
        raise CommandError(str(exc)) from exc


def _add_topics_arg(p) -> None:
    p.add_argument("--topics", default=None, metavar="depth=/T,info=/T,state=/T",
                   help="topic names of a foreign bag (default: what --record writes; docs/record.md)")


def _add_replay_parser(sub) -> None:
    p = sub.add_parser("replay", help="re-run the tracker on a recorded bag or an Azure Kinect .mkv; compare")
    _add_config_args(p)
    p.add_argument("source", type=Path, help="a bag directory or .mcap file (--record's or, with --topics, another's), or a .mkv")
    p.add_argument("--out", type=Path, default=Path("out/replay"))
    _add_topics_arg(p)
    p.add_argument("--joints", default=None, metavar="reach=J,fork_height=J,tilt=[-]J",
                   help="a sensor_msgs/JointState truck state: the joint of each ForkState field")
    p.add_argument("--fresh", action="store_true",
                   help="track every frame with the states interpolated at its stamp, ignoring the recorded calls")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("frames", help="list a bag's or .mkv's depth frames; --ply writes one unprojected")
    _add_config_args(p)
    p.add_argument("source", type=Path, help="a bag directory or .mcap file, or an Azure Kinect .mkv")
    _add_topics_arg(p)
    p.add_argument("--ply", type=Path, default=None, metavar="OUT", help="write frame --frame as a PLY point cloud")
    p.add_argument("--frame", type=int, default=0, metavar="N", help="which frame --ply writes (default 0; -1: the last)")
    p.set_defaults(func=cmd_frames)
# --- end record / replay ---------------------------------------------------------------


def cmd_reproduce(args) -> int:
    _require("reproduce", _sim_modules(args))
    from .experiments.runner import PAPER_SCENARIOS, reproduce
    from .sim import SimulationDiverged

    # --set goes on top of each scenario's own overrides, so it is passed separately
    cfg = _load(args, with_overrides=False)
    names = args.scenarios or PAPER_SCENARIOS
    _check_scenarios(cfg, names, args.overrides)
    bars = _progress_factory(not args.no_progress)
    bags = _bag_recorders(args)
    try:
        results = reproduce(cfg, args.out, names, extra_overrides=args.overrides, on_run=bars, seed=args.seed,
                            extra_recorder_for=bags.for_run if bags else None)
    except SimulationDiverged as exc:
        raise _diverged(exc) from exc
    finally:
        if bags:
            bags.close()
    _report(results, args.out)
    return 0


def cmd_simulate(args) -> int:
    _require("simulate", _sim_modules(args))
    from .experiments.runner import run_scenario, write_results
    from .sim import SimulationDiverged

    cfg = _load(args, with_overrides=False)
    _check_scenarios(cfg, [args.scenario], args.overrides)
    bars = _progress_factory(not args.no_progress)
    bags = _bag_recorders(args, single=True)
    try:
        r = run_scenario(cfg, args.scenario, controller=args.controller, seed=args.seed,
                         extra_overrides=args.overrides, on_progress=bars(args.scenario) if bars else None,
                         extra_recorder=bags.for_run(args.scenario) if bags else None)
    except SimulationDiverged as exc:
        raise _diverged(exc) from exc
    finally:
        if bags:
            bags.close()
    write_results([r], args.out)
    _report([r], args.out)
    return 0


def cmd_scenarios(args) -> int:
    _require("scenarios", ["mujoco"])  # the registry lives in palletrack.sim
    from .sim import SCENARIOS, scenario_config

    cfg = _load(args, with_overrides=False)
    for name, sc in SCENARIOS.items():
        scenario_config(cfg, sc, args.overrides)  # validates the scenario on this config
        print(f"{name:<22} controller={sc.controller:<8} {sc.description}")
    return 0


def cmd_truck_sim(args) -> int:
    _require("truck-sim", ["mujoco", "zenoh"])
    from .deploy.errors import SetupError
    from .deploy.truck_sim import TruckSimOptions, run_truck_sim

    cfg = _load(args, with_overrides=False)
    _check_scenarios(cfg, [args.scenario], args.overrides)
    if args.check_speed is not None:
        from .deploy.truck_sim import measure_speed

        print(json.dumps(measure_speed(cfg, args.scenario, args.check_speed, args.overrides, args.seed)))
        return 0
    if args.bind is None:
        raise CommandError("truck-sim: --bind HOST:PORT is required (or --check-speed)")
    opts = TruckSimOptions(bind=args.bind, peer=args.peer, seed=args.seed, out=args.out,
                           command_timeout_s=args.controller_timeout, rate_factor=args.rate_factor,
                           zenoh_listen=args.zenoh_listen, depth_encoding=args.depth_encoding)
    try:
        return run_truck_sim(cfg, args.scenario, opts, overrides=args.overrides).exit_code
    except SetupError as exc:
        raise CommandError(f"truck-sim: {exc}") from exc


def cmd_run(args) -> int:
    kind = args.camera.partition(":")[0]
    if kind == "zenoh":
        _require("run --camera zenoh", ["zenoh"])
    if args.record is not None:
        _require("run --record", ["rosbags"])
        if args.record.exists():
            raise CommandError(f"run: {args.record} exists: a bag is written to a new directory")
    from .deploy.errors import SetupError
    from .deploy.on_truck import RunOptions, run_on_truck

    cfg = _load(args)
    opts = RunOptions(truck=args.truck, camera=args.camera, controller=args.controller, zenoh_connect=args.zenoh_connect,
                      stamp=args.frame_stamp, rate_factor=args.rate_factor, record=args.record,
                      tracking=args.tracking)
    try:
        return run_on_truck(cfg, opts)
    except SetupError as exc:
        raise CommandError(f"run: {exc}") from exc


def _rate_factor(text: str) -> float:
    v = float(text)
    if not 0.0 < v <= 1.0:
        raise argparse.ArgumentTypeError("must lie in (0, 1]")
    return v


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="palletrack", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("config", help="print the effective config (defaults + file + overrides)")
    _add_config_args(p)
    p.set_defaults(func=cmd_config)

    p = sub.add_parser("kinematics", help="kinematics self-check: camera, fork and pallet poses over the lift range")
    _add_config_args(p)
    p.set_defaults(func=cmd_kinematics)

    p = sub.add_parser("reproduce", help="run the paper's Table I and II scenarios in simulation; table, results.json, plots")
    _add_config_args(p)
    p.add_argument("--out", type=Path, default=Path("out/reproduce"))
    p.add_argument("--scenarios", nargs="*", default=None, help="subset of scenario names (default: the paper's eight)")
    p.add_argument("--seed", type=int, default=None, help="replace every scenario's seed (noise, cabbage layout)")
    p.add_argument("--no-progress", action="store_true")
    _add_record_arg(p, "each run into PATH/<scenario>_<controller>/")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("simulate", help="run one scenario in simulation")
    _add_config_args(p)
    p.add_argument("scenario")
    p.add_argument("--controller", choices=["proposed", "none"], default=None, help="default: the scenario's own")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--out", type=Path, default=Path("out/simulate"))
    p.add_argument("--no-progress", action="store_true")
    _add_record_arg(p, "the run")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("truck-sim", help="the simulated world as a truck on the UDP link, paced to the wall clock; "
                       "depth camera over zenoh; results.json at the end")
    _add_config_args(p)
    p.add_argument("scenario")
    p.add_argument("--bind", default=None, metavar="HOST:PORT", help="UDP address the truck listens on")
    p.add_argument("--peer", default=None, metavar="HOST:PORT", help="take commands from, and send states to, only this address")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--out", type=Path, default=Path("out/truck-sim"))
    p.add_argument("--controller-timeout", type=float, default=None, metavar="S",
                   help="command watchdog timeout (default link.command_timeout_s, 0.2 s)")
    p.add_argument("--rate-factor", type=_rate_factor, default=1.0, metavar="F",
                   help="slow motion: simulated seconds per wall second (the controller needs the same)")
    p.add_argument("--zenoh-listen", action="append", default=None, metavar="ENDPOINT",
                   help="zenoh endpoint to publish the camera on (default tcp/<bind host>:<link.zenoh_port>)")
    p.add_argument("--depth-encoding", choices=["16UC1", "32FC1"], default="16UC1")
    p.add_argument("--check-speed", type=float, default=None, metavar="SIM_S",
                   help="only measure: physics real-time factor and camera frame time on this machine (JSON), then exit")
    p.set_defaults(func=cmd_truck_sim)

    p = sub.add_parser("run", help="the on-truck process: controller on the UDP link, live depth camera, tracking")
    _add_config_args(p)
    p.add_argument("--truck", required=True, metavar="HOST:PORT", help="the truck's UDP address")
    p.add_argument("--camera", required=True, metavar="SOURCE", help="zenoh, zenoh:/TOPIC or azure-kinect")
    p.add_argument("--controller", choices=["proposed", "none"], default="proposed")
    p.add_argument("--zenoh-connect", action="append", default=None, metavar="ENDPOINT",
                   help="zenoh endpoint of the camera (default tcp/<truck host>:<link.zenoh_port>)")
    p.add_argument("--frame-stamp", choices=["receive", "truck"], default="receive",
                   help="receive: stamp frames on receipt; truck: the header's capture time is on the truck's "
                   "clock (truck-sim), translated with the offset measured on the truck's states")
    p.add_argument("--rate-factor", type=_rate_factor, default=1.0, metavar="F", help="as truck-sim's")
    p.add_argument("--tracking", choices=["process", "thread"], default="process",
                   help="where the tracker runs: a worker process (frames in shared memory) or a thread "
                   "(shares the GIL with the 50 Hz loop)")
    _add_record_arg(p, "the run, as received on the truck side (states, frames, commands, estimates, phases)")
    p.set_defaults(func=cmd_run)

    _add_replay_parser(sub)

    p = sub.add_parser("scenarios", help="list the registered scenarios")
    _add_config_args(p)
    p.set_defaults(func=cmd_scenarios)

    from .sweep.cli import add_sweep_parsers  # argparse only: --help stays instant

    add_sweep_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    # OpenMP threads (small_gicp) that spin while waiting steal the core the simulator and
    # the other tracker thread need; measured in bench/tracker.py (docs/benchmarks.md).
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    from .config import ConfigError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"palletrack: {exc}", file=sys.stderr)
        return 2
    except CommandError as exc:
        print(f"palletrack: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
