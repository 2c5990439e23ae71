"""The ``feedd`` command: the composition root (the one place that knows feedd, the API and drivers).

feedd demo --bites 10 --food rice --seed 1 [--realtime] [--json]   a whole simulated meal, headless
feedd demo --flow drink --runs 3 --seed 1 --json                    drinks (sips, ml, spilled ml)
feedd demo --flow give --say "give me the red jar on the left" --json   a hand-over
feedd run [--config FILE] [--host H] [--port P]                    the daemon (sim in real time)
feedd check-config FILE                                            validate a config file
feedd drivers                                                      the installed drivers
feedd check-driver NAME [--config FILE]                            the conformance suite against NAME
feedd calibrate {ball,hand-eye,three-point} [--joint-poses P] [--out F]  a camera's extrinsics, its error
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import signal
import statistics
import sys
import time
from enum import StrEnum
from pathlib import Path
from typing import Any

from feedd.commands import Command, CommandKind, CommandSource
from feedd.config import Config, load_config
from feedd.errors import ConfigError
from feedd.events import EventKind
from feedd.flows import State
from feedd.store.owner import MealLogInUse

log = logging.getLogger("feedd")


def _config_from_args(args: argparse.Namespace, overrides: dict[str, Any] | None = None) -> Config:
    """The config file, FEEDD_* variables, then the flags: merged as raw data and validated once.

    Flags are overrides of the raw data, never edits of a validated model: dumping a model masks its
    secrets (a shared key would come back as '**********') and would skip the one validation path."""
    overrides = dict(overrides or {})
    if getattr(args, "data_dir", None):
        overrides["store"] = {"data_dir": str(args.data_dir)}
    return load_config(Path(args.config) if args.config else None, overrides=overrides)


# ---------------------------------------------------------------------------- demo


async def run_demo(
    config: Config, bites: int, *, sim_timeout_per_bite: float = 120.0, food: str | None = None
) -> dict[str, Any]:
    """Run one meal of ``bites`` bites, acting as a person who says go whenever the robot waits.
    ``food``: the meal's food when it is in another taught bowl (poses.bowls), e.g. "peas"."""
    from feedd.daemon import Daemon

    daemon = Daemon(config)
    wall0 = time.perf_counter()
    await daemon.start()
    bus = daemon.bus
    sub = bus.subscribe(maxsize=100_000)
    controller = daemon.controller
    clock = daemon.driver.clock
    sim0 = clock.now()
    bite_events: list[dict[str, Any]] = []
    scoop_events: list[dict[str, Any]] = []
    faults: list[dict[str, Any]] = []
    meal_id = ""
    idle_at: float | None = None  # clock time the robot was last back at idle after the latest bite
    try:
        start_args = {} if food is None else {"food": food}
        result = await daemon.submit(Command(CommandKind.START_MEAL, CommandSource.CLI, start_args))
        if not result.accepted:
            raise RuntimeError(f"start_meal refused: {result.reason}")
        deadline = clock.now() + sim_timeout_per_bite * (bites + 1)
        while len(bite_events) < bites:
            event = await asyncio.wait_for(sub.get(), timeout=600)
            if event is None or clock.now() > deadline:
                raise RuntimeError("the demo did not finish in time")
            if event.kind is EventKind.MEAL and event.data.get("action") == "started":
                meal_id = event.data["meal_id"]
            elif event.kind is EventKind.BITE:
                idle_at = None  # its retreat comes after
                bite_events.append(event.data)
                _progress(event.data, bites)
            elif event.kind is EventKind.SCOOP:
                scoop_events.append(event.data)
            elif event.kind is EventKind.FAULT:
                faults.append(event.data)
            elif event.kind is EventKind.STATE:
                state = State(event.data["state"])
                if state is State.IDLE:
                    idle_at = event.stamp
                if state is State.FAULT:
                    raise RuntimeError(f"fault: {controller.fault_message}")
                if _waits_for_go(controller.state, controller.meal is not None, config):
                    if len(bite_events) >= bites and state is State.IDLE:
                        break
                    await daemon.submit(Command(CommandKind.GO, CommandSource.CLI))
        # finish the last retreat (until its move to idle has been read), then close the meal
        while idle_at is None or controller.state is not State.IDLE:
            event = await asyncio.wait_for(sub.get(), timeout=600)
            if event is not None and event.kind is EventKind.STATE:
                if event.data["state"] == State.FAULT.value:
                    raise RuntimeError(f"fault: {controller.fault_message}")
                if event.data["state"] == State.IDLE.value:
                    idle_at = event.stamp
            if controller.state is State.AWAITING_GO:
                await daemon.submit(Command(CommandKind.GO, CommandSource.CLI))
        await daemon.submit(Command(CommandKind.END_MEAL, CommandSource.CLI))
        # Sim time when the robot was back at idle after the last bite, from the event's stamp: in
        # lockstep the meal is repeatable, the moment this loop reads an event is not.
        sim_elapsed = idle_at - sim0
    finally:
        sub.close()
        ticks = list(controller.tick_seconds)
        contact_max = controller.contact.max_n
        await daemon.stop()
    wall = time.perf_counter() - wall0
    meal = daemon.store.get_meal(meal_id) if meal_id else None
    summary = _summary(config, bite_events, scoop_events, faults, sim_elapsed, wall, meal, daemon.store.path)
    summary["control_tick_median_ms"] = round(1e3 * statistics.median(ticks), 3) if ticks else None
    # The most contact force on the person over the whole run, back-offs included (a cancelled bite's
    # own figure stops where its retreat began); None where the driver cannot measure it.
    summary["max_contact_n"] = None if contact_max is None else round(contact_max, 3)
    return summary


def _waits_for_go(state: StrEnum, meal_open: bool, config: Config) -> bool:
    if config.meal.autonomy.value == "auto":
        return False
    return state is State.AWAITING_GO or (state is State.IDLE and meal_open)


def _progress(bite: dict[str, Any], total: int) -> None:
    err = bite.get("mouth_error_m")
    grams = bite.get("true_grams")
    print(
        f"bite {bite['bite_index']}/{total}: {bite['result']}"
        + (f", {grams:.2f} g" if grams is not None else "")
        + f", re-scoops {bite['rescoops']}"
        + (f", spoon {100 * err:.1f} cm from the mouth" if err is not None else ""),
        file=sys.stderr,
        flush=True,
    )


def _summary(
    config: Config,
    bites: list[dict[str, Any]],
    scoops: list[dict[str, Any]],
    faults: list[dict[str, Any]],
    sim_s: float,
    wall_s: float,
    meal: Any,
    log_path: Path,
) -> dict[str, Any]:
    taken = [b for b in bites if b["result"] == "taken"]
    errors = [b["mouth_error_m"] for b in taken if b.get("mouth_error_m") is not None]
    tracking = [b["estimate_error_m"] for b in taken if b.get("estimate_error_m") is not None]
    true_g = [b["true_grams"] for b in taken if b.get("true_grams") is not None]
    est_g = [b["estimated_grams"] for b in taken if b.get("estimated_grams") is not None]
    path = sum(b.get("path_length_m", 0.0) for b in bites)
    return {
        "food": meal.summary.food if meal is not None else config.driver.settings.get("food", "rice"),
        "seed": config.driver.seed,
        "autonomy": config.meal.autonomy.value,
        "portion": config.meal.portion.value,
        "bite_grams_target": config.meal.bite_grams if config.meal.portion.value != "off" else None,
        "bites": len(bites),
        "bites_taken": len(taken),
        "grams_per_bite_true": round(statistics.mean(true_g), 2) if true_g else None,
        "grams_per_bite_estimated": round(statistics.mean(est_g), 2) if est_g else None,
        "grams_total_true": round(sum(true_g), 2),
        "rescoops": sum(b["rescoops"] for b in bites),
        "scoops": len(scoops),
        "mouth_error_mean_m": round(statistics.mean(errors), 4) if errors else None,
        "mouth_error_max_m": round(max(errors), 4) if errors else None,
        "distance_to_mouth_setting_m": config.meal.distance_to_mouth_m,
        "mouth_estimate_error_mean_m": round(statistics.mean(tracking), 4) if tracking else None,
        "mouth_estimate_error_max_m": round(max(tracking), 4) if tracking else None,
        "spoon_path_m": round(path, 3),
        "grams_per_metre": round(sum(true_g) / path, 2) if path > 0 and true_g else None,
        "sim_time_s": round(sim_s, 2),
        "wall_time_s": round(wall_s, 2),
        "real_time_factor": round(sim_s / wall_s, 2) if wall_s > 0 else None,
        "faults": faults,
        "logged_bites": len(meal.bites) if meal is not None else 0,
        "meal_log": str(log_path),
        "per_bite": [
            {
                "bite": b["bite_index"],
                "result": b["result"],
                "true_grams": b.get("true_grams"),
                "estimated_grams": b.get("estimated_grams"),
                "rescoops": b["rescoops"],
                "bowl": b.get("bowl"),
                # portion control: the setting, the estimator that ran (2d after a 3D fallback), the
                # target, whether the estimate stopped the scoop, and any fallback in words
                "portion": b.get("portion") or "off",
                "portion_mode": b.get("portion_mode") or None,
                "target_grams": b.get("target_grams"),
                "portion_stopped": b.get("portion_stopped"),
                "portion_note": b.get("portion_note") or None,
                "mouth_error_m": b.get("mouth_error_m"),
                "estimate_error_m": b.get("estimate_error_m"),
                "max_contact_n": b.get("max_contact_n"),
            }
            for b in bites
        ],
    }


def _print_summary(summary: dict[str, Any]) -> None:
    def cm(v: float | None) -> str:
        return "n/a" if v is None else f"{100 * v:.1f} cm"

    print(f"meal of {summary['food']} (seed {summary['seed']}, autonomy {summary['autonomy']})")
    print(f"  bites taken      {summary['bites_taken']} of {summary['bites']}")
    print(
        f"  grams per bite   {summary['grams_per_bite_true']} g true, "
        f"{summary['grams_per_bite_estimated']} g estimated"
    )
    print(f"  re-scoops        {summary['rescoops']} ({summary['scoops']} scoops)")
    print(
        f"  spoon to mouth   mean {cm(summary['mouth_error_mean_m'])}, "
        f"max {cm(summary['mouth_error_max_m'])} "
        f"(the setting stops it {cm(summary['distance_to_mouth_setting_m'])} short)"
    )
    print(
        f"  mouth estimate   error mean {cm(summary['mouth_estimate_error_mean_m'])}, "
        f"max {cm(summary['mouth_estimate_error_max_m'])}"
    )
    print(f"  spoon path       {summary['spoon_path_m']} m ({summary['grams_per_metre']} g/m)")
    force = summary["max_contact_n"]
    print(f"  on the person    {'not measured' if force is None else f'{force:.2f} N'} (most contact force)")
    print(
        f"  time             {summary['sim_time_s']} s sim in {summary['wall_time_s']} s wall "
        f"(x{summary['real_time_factor']})"
    )
    print(f"  meal log         {summary['meal_log']} ({summary['logged_bites']} bites logged)")
    for b in summary["per_bite"]:
        err = b["mouth_error_m"]
        print(
            f"    bite {b['bite']:2d}  {b['result']:9s} true {b['true_grams']} g  "
            f"est {b['estimated_grams']} g  "
            f"re-scoops {b['rescoops']}  spoon-mouth {cm(err)}"
        )


def cmd_demo(args: argparse.Namespace) -> int:
    # Peas are in the sim's second bowl: the feeding bowl keeps rice and the meal scoops from the peas.
    other_bowl = args.food not in ("rice", "peanuts")
    settings: dict[str, Any] = {"food": "rice" if other_bowl else args.food}
    if args.head_motion:
        settings["head_motion"] = args.head_motion
    overrides: dict[str, Any] = {
        "driver": {"realtime": bool(args.realtime), "seed": args.seed, "settings": settings},
        # The demo is its own person: it listens on no network input (a running daemon may hold the ports).
        "inputs": {"udp": {"enabled": False}, "lsl": {"enabled": False}},
    }
    if args.autonomy:
        overrides["meal"] = {"autonomy": args.autonomy}
    if args.portion is not None:  # portion control: checked against the food's range with the config
        overrides.setdefault("meal", {})["portion"] = args.portion
    if args.bite_grams is not None:
        overrides.setdefault("meal", {})["bite_grams"] = args.bite_grams
    if args.flow != "feed":
        return _flow_demo(args, overrides)
    config = _config_from_args(args, overrides)
    summary = asyncio.run(run_demo(config, args.bites, food=args.food if other_bowl else None))
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        _print_summary(summary)
    return 0 if summary["bites_taken"] == summary["bites"] else 1


def _flow_demo(args: argparse.Namespace, overrides: dict[str, Any]) -> int:
    import importlib

    demo = importlib.import_module(f"feedd.demos.{args.flow}")
    config = _config_from_args(args, overrides)
    summary = asyncio.run(demo.run(config, args))
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        demo.print_summary(summary)
    return 0 if demo.succeeded(summary) else 1


# ---------------------------------------------------------------------------- run


async def serve(config: Config) -> None:
    from api.server import check_bind, serve_api
    from feedd.daemon import Daemon

    check_bind(config.api)  # refuse an open bind without tokens before anything starts
    sys.setswitchinterval(0.001)  # the sim thread holds the GIL per PyBullet call; keep the loop prompt
    daemon = Daemon(config)
    await daemon.start()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        server = asyncio.create_task(serve_api(daemon, config, stop))
        print(
            f"feedd running: dashboard on http://{config.api.host}:{config.api.port}/ (Ctrl-C stops it)",
            file=sys.stderr,
            flush=True,
        )
        await stop.wait()
        await server
    finally:
        await daemon.stop()


def cmd_run(args: argparse.Namespace) -> int:
    api: dict[str, Any] = {}
    if args.host:
        api["host"] = args.host
    if args.port is not None:
        api["port"] = args.port
    config = _config_from_args(args, {"api": api} if api else None)
    asyncio.run(serve(config))
    return 0


def cmd_check_config(args: argparse.Namespace) -> int:
    """The file alone, or with --env the FEEDD_* variables too: exactly what ``run`` would load."""
    environ = dict(os.environ) if args.env else {}
    try:
        config = load_config(Path(args.file), environ=environ)
    except ConfigError as err:
        print(err.message, file=sys.stderr)
        return 2
    with_env = " with the FEEDD_* variables" if args.env else ""
    print(f"{args.file}{with_env}: ok (driver {config.driver.name}, autonomy {config.meal.autonomy.value})")
    return 0


def cmd_drivers(_args: argparse.Namespace) -> int:
    from importlib.metadata import entry_points

    from feedd.drivers.registry import GROUP

    for entry in sorted(entry_points(group=GROUP), key=lambda e: e.name):
        dist = entry.dist.name if entry.dist is not None else "?"
        print(f"{entry.name:12s} {entry.value}  ({dist})")
    return 0


async def _check_driver(config: Config) -> list[tuple[str, str]]:
    """Each conformance check against the configured driver: (name, "ok" or the failure)."""
    from feedd.drivers.conformance import CHECKS
    from feedd.drivers.protocol import DriverOptions
    from feedd.drivers.registry import load_driver_factory

    factory = load_driver_factory(config.driver.name)
    options = DriverOptions(realtime=False, seed=config.driver.seed, settings=config.driver.settings)
    driver = await factory(options)
    results: list[tuple[str, str]] = []
    try:
        for check in CHECKS:
            try:
                await check(driver)
                results.append((check.__name__, "ok"))
            except Exception as err:  # every check runs, so the author sees all that fail
                results.append((check.__name__, f"FAILED: {err}"))
                try:
                    await driver.arm.enable()  # the next check starts from an enabled arm
                except Exception as again:
                    results.append(("enable after a failure", f"FAILED: {again}"))
                    break
    finally:
        driver.arm.halt()
        await driver.close()
    return results


def cmd_check_driver(args: argparse.Namespace) -> int:
    config = _config_from_args(args, {"driver": {"name": args.name}})
    results = asyncio.run(_check_driver(config))
    for name, result in results:
        print(f"{name:24s} {result}")
    return 0 if all(result == "ok" for _, result in results) else 1


CALIBRATION_RIGS = "feedd.calibration_rigs"


def _write_calibration(path: Path, run: Any) -> None:
    """Merge one camera's extrinsics into the setup's file (the other cameras' entries stay); a file
    that is not a calibration file is refused, never overwritten."""
    from feedd.vision.calibration import CalibrationError, extrinsics_from_dict

    cameras: dict[str, Any] = {}
    if path.exists():
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            extrinsics_from_dict(data)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, CalibrationError) as err:
            raise ConfigError(f"--out {path}: not a calibration file, not overwritten: {err}") from None
        cameras = dict(data["cameras"])
    cameras[run.camera] = run.extrinsics.to_dict()
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps({"cameras": cameras}, indent=2) + "\n", encoding="utf-8")
    partial.replace(path)  # a crash mid-write leaves the old file, not half a new one


def _joint_poses(path: str) -> list[Any]:
    """Taught joint poses for a calibration: ``poses = [[q1..q7], ...]`` in a TOML or JSON file."""
    import tomllib

    import numpy as np

    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8")
        data = tomllib.loads(text) if file.suffix == ".toml" else json.loads(text)
    except (OSError, UnicodeDecodeError, ValueError) as err:
        raise ConfigError(f"--joint-poses {path}: cannot read it: {err}") from None
    poses = data.get("poses") if isinstance(data, dict) else None
    if not isinstance(poses, list) or not all(
        isinstance(q, list) and q and all(isinstance(v, int | float) and not isinstance(v, bool) for v in q)
        for q in poses
    ):
        raise ConfigError(f"--joint-poses {path}: needs poses = [[joint angles, rad], ...]")
    return [np.array(q, dtype=float) for q in poses]


def _merge_uncalibrated(args: argparse.Namespace, overrides: dict[str, Any]) -> dict[str, Any]:
    """A composite's cameras are calibrated before they have extrinsics, and the composite refuses a
    camera without them. The rig never reads a frame's pose, so for the calibration (never for the
    daemon) every mount of the config file gets the identity and the stored file is not read."""
    from feedd.config import DEFAULT_CONFIG_PATH, read_config_file

    raw = read_config_file(Path(args.config) if args.config else DEFAULT_CONFIG_PATH)
    driver = raw.get("driver", {}) if isinstance(raw.get("driver"), dict) else {}
    name = args.driver or driver.get("name")
    settings = driver.get("settings", {}) if isinstance(driver.get("settings"), dict) else {}
    mounts = settings.get("mounts", {}) if isinstance(settings.get("mounts"), dict) else {}
    if name != "composite" or not mounts:
        return overrides
    identity = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    placeholders = {"extrinsics": {camera: identity for camera in mounts}, "calibration": None}
    return {**overrides, "driver": {**overrides.get("driver", {}), "settings": placeholders}}


async def _calibrate_on_driver(config: Config, args: argparse.Namespace, camera: str) -> Any:
    """The calibration over the configured driver: the arm moved through the taught poses."""
    import numpy as np

    from feedd.drivers.calibration_rig import calibrate
    from feedd.drivers.protocol import DriverOptions
    from feedd.drivers.registry import load_driver_factory

    poses = _joint_poses(args.joint_poses)
    factory = load_driver_factory(config.driver.name)
    options = DriverOptions(realtime=True, seed=config.driver.seed, settings=config.driver.settings)
    driver = await factory(options)
    try:
        return await calibrate(
            driver, args.method, camera, poses, np.array(args.ball_offset), args.ball_radius
        )
    finally:
        driver.arm.halt()
        await driver.close()


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Run a calibration: on a simulator its scene (against its truth), on a robot the taught poses."""
    from importlib.metadata import entry_points

    from feedd.drivers.protocol import DriverError
    from feedd.vision.calibration import CalibrationError

    if args.poses < 3:
        print("--poses: at least three poses are needed", file=sys.stderr)
        return 2
    overrides: dict[str, Any] = {"driver": {"name": args.driver}} if args.driver else {}
    if args.joint_poses is not None:
        overrides = _merge_uncalibrated(args, overrides)
    config = _config_from_args(args, overrides)
    driver = config.driver.name
    rigs = {entry.name: entry for entry in entry_points(group=CALIBRATION_RIGS)}
    camera = args.camera or ("spoon" if args.method == "hand-eye" else "scene")
    try:
        if driver in rigs:
            run = rigs[driver].load()(args.method, args.poses, args.seed)
            if args.camera:
                run = type(run)(args.camera, run.extrinsics, run.truth_error, run.summary)
        elif args.joint_poses is None:
            print(
                f"driver {driver!r} is a robot: give the taught poses to move through with --joint-poses "
                "FILE (poses = [[joint angles, rad], ...]); clear the table and keep people away",
                file=sys.stderr,
            )
            return 2
        else:
            run = asyncio.run(_calibrate_on_driver(config, args, camera))
    except (CalibrationError, DriverError) as err:
        print(f"calibration failed (the arm is halted): {err}", file=sys.stderr)
        return 1
    extrinsics = run.extrinsics
    frame = "base_from_camera" if extrinsics.mount.value == "table" else "tool_from_camera"
    print(f"{args.method} calibration of camera {run.camera!r} ({extrinsics.mount.value}): {run.summary}")
    print(f"  fit error: {1000 * extrinsics.rms_m:.2f} mm rms over {extrinsics.poses} poses")
    if run.truth_error is not None:
        print(
            f"  against the simulator's truth: {1000 * run.truth_error.translation_m:.2f} mm, "
            f"{run.truth_error.rotation_deg:.3f} degrees"
        )
    print(f"  {frame}:")
    for row in extrinsics.pose:
        print("    " + " ".join(f"{v:9.5f}" for v in row))
    if args.out:
        _write_calibration(Path(args.out), run)
        print(f"  stored in {args.out} (cameras.{run.camera}): set driver.settings.calibration to it")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="feedd", description="Assistive feeding robot daemon")
    parser.add_argument("--log-level", default=os.environ.get("FEEDD_LOG_LEVEL", "WARNING"))
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="run a whole simulated meal (or drink, or hand-over) headless")
    demo.add_argument("--flow", choices=["feed", "drink", "give"], default="feed")
    demo.add_argument("--runs", type=int, default=1, help="drink: how many drinks, one after the other")
    demo.add_argument("--say", default=None, help='give: the words, e.g. "give me the red jar on the left"')
    demo.add_argument("--bites", type=int, default=3)
    demo.add_argument(
        "--food", choices=["rice", "peanuts", "peas"], default="rice", help="peas: from the second bowl"
    )
    demo.add_argument("--seed", type=int, default=1)
    demo.add_argument("--realtime", action="store_true", help="pace the sim to wall-clock time")
    demo.add_argument("--json", action="store_true", help="print the summary as JSON")
    demo.add_argument(
        "--head-motion",
        choices=["still", "drift", "look_around", "lean_in", "nod", "turn_away", "lunge"],
        default=None,
        help="the sim person's head motion (lunge: a spasm toward the spoon as it arrives)",
    )
    demo.add_argument("--autonomy", choices=["step", "bite", "auto"], default=None)
    demo.add_argument(
        "--portion",
        choices=["off", "2d", "3d", "auto"],
        default=None,
        help="portion control: stop each scoop when the spoon camera's estimate reaches --bite-grams",
    )
    demo.add_argument(
        "--bite-grams", type=float, default=None, help="the bite size portion control scoops to, g"
    )
    demo.add_argument("--config", default=None)
    demo.add_argument("--data-dir", default=None)
    demo.set_defaults(func=cmd_demo)

    run = sub.add_parser("run", help="run the daemon with its API and dashboard")
    run.add_argument("--config", default=None)
    run.add_argument("--host", default=None)
    run.add_argument("--port", type=int, default=None)
    run.add_argument("--data-dir", default=None)
    run.set_defaults(func=cmd_run)

    check = sub.add_parser("check-config", help="validate a config file and say what is wrong")
    check.add_argument("file")
    check.add_argument("--env", action="store_true", help="apply the FEEDD_* variables as run does")
    check.set_defaults(func=cmd_check_config)

    drivers = sub.add_parser("drivers", help="list the installed drivers (entry points feedd.drivers)")
    drivers.set_defaults(func=cmd_drivers)

    check_driver = sub.add_parser("check-driver", help="run the driver conformance suite against a driver")
    check_driver.add_argument("name")
    check_driver.add_argument("--config", default=None, help="its [driver.settings] (e.g. a robot's host)")
    check_driver.set_defaults(func=cmd_check_driver)

    calibrate = sub.add_parser("calibrate", help="calibrate a camera (ball, hand-eye, three-point)")
    calibrate.add_argument("method", choices=["ball", "hand-eye", "three-point"])
    calibrate.add_argument("--driver", default=None, help="whose rig (default: the config's driver)")
    calibrate.add_argument("--config", default=None)
    calibrate.add_argument("--out", default=None, help="the setup's calibration file (JSON), merged into")
    calibrate.add_argument("--camera", default=None, help="store it under this camera name")
    calibrate.add_argument("--poses", type=int, default=10, help="sim: arm poses (ball, hand-eye)")
    calibrate.add_argument("--seed", type=int, default=1, help="sim: the calibration scene's seed")
    calibrate.add_argument("--joint-poses", default=None, help="robot: TOML/JSON file, poses = [[q...]]")
    calibrate.add_argument(
        "--ball-offset",
        type=float,
        nargs=3,
        default=[0.0, 0.0, 0.0],
        help="robot: ball centre in the tool frame, m",
    )
    calibrate.add_argument("--ball-radius", type=float, default=0.025, help="robot: m")
    calibrate.set_defaults(func=cmd_calibrate)

    from feedd.eval.main import add_arguments as add_eval_arguments
    from feedd.eval.main import run_eval

    evaluate = sub.add_parser("eval", help="reproduce a paper's table in the sim (no name: list them)")
    add_eval_arguments(evaluate)
    evaluate.set_defaults(func=run_eval)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    level = logging.getLevelName(str(args.log_level).upper())
    if not isinstance(level, int):
        print(f"--log-level (or FEEDD_LOG_LEVEL): unknown level {args.log_level!r}", file=sys.stderr)
        return 2
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args))
    except (ConfigError, MealLogInUse) as err:
        print(err.message, file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
