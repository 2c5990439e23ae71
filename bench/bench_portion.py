"""Per-frame cost of portion control's estimators (the portion-control paper), on synthetic frames.

    .venv/bin/python bench/bench_portion.py [--repeats 200] [--threads 1]
    .venv/bin/python bench/bench_portion.py --sim 40 [--scoops 3] [--food rice] [--seed 5]

- 2D food area (static mask, Eq. 4 HSV filter, largest contour): the median per frame at 640x480 and
  at the sim's 160x120, against one ``cv2.cvtColor`` RGB->HSV of the whole frame as a baseline. Goal:
  under 1 ms at 640x480 (the paper's camera gives 60 Hz).
- 3D food volume (depth -> cloud, cylinder crop, decimation, merge with pcd_init, Delaunay mesh
  volume): the median per frame and its rate at 640x480 and 160x120, for both volume methods. Goal:
  at least 30 Hz (the paper: 10 Hz).

The 2D spoon is feedd/vision/synthetic.py's (its bowl fills about a third of the frame, more than
the sim's spoon camera shows, so the crop to the mask helps it less); the 3D frames are ray-cast from
the sim's spoon-camera pose (sim/spoon.py) onto a 4 cm x 3 cm bowl holding a spherical cap of food.
Medians hide other processes' load on a shared machine; the load average is printed with them.

``--stop N`` measures the stop latency in the real feed flow (the daemon in lockstep, portion control
on, ``--portion 2d|3d``, ``--bite-grams``): for each of N bites, from the spoon frame whose estimate
reached the target to the stop (the scoop's goal frozen: sim time, and the estimator's wall time per
frame, which a real robot adds), and on to the spoon standing still (its tool point moving under
1 mm/s), with how far the spoon went after the crossing frame.

``--sim N`` checks both estimators in the real sim (about 2 s of wall time a sample): the spoon held
where the controller checks it above the bowl, N times a random number of grains from the pile laid
on it (sim/spoon_dataset.py), and ``--scoops K`` real scoops (the demo replayed at 1/5 speed, about
20 s each), rendered by the spoon camera's own spec (it gives depth now: sim/scene.py). f2D and f3D are
fitted on the even samples and judged on the odd ones: the mean relative error in grams.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import cv2
import numpy as np
import scipy

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from feedd.drivers.protocol import Driver, FloatArray, Frame
from feedd.errors import BadInput
from feedd.vision.portion import (
    VolumeMethod,
    VolumeParams,
    cylinder_in_camera,
    empty_spoon_cloud,
    food_area,
    food_volume,
    spoon_head_mask,
)
from feedd.vision.portion.synthetic import (
    SpoonView,
    bowl_spoon,
    camera_intrinsics,
    render_depth,
    with_cap,
)
from feedd.vision.synthetic import spoon_image
from sim.spoon import SPOON_CAMERA_EYE, spoon_camera_rotation

SIZES = ((640, 480), (160, 120))


def median_ms(run: Callable[[], object], repeats: int) -> float:
    run()  # warm up: first calls allocate
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    return 1000.0 * statistics.median(times)


def bench_2d(repeats: int) -> None:
    print("2D food area per frame (median ms)")
    print(f"  {'size':>9} {'food area':>10} {'cvtColor':>9} {'ratio':>6} {'area px':>8} {'tool px':>8}")
    for width, height in SIZES:
        head = spoon_head_mask(spoon_image(width, height, seed=0).rgb)
        frame = spoon_image(width, height, seed=0, rice=width // 2).rgb
        area_ms = median_ms(partial(food_area, frame, head), repeats)
        hsv_ms = median_ms(partial(cv2.cvtColor, frame, cv2.COLOR_RGB2HSV), repeats)
        print(
            f"  {width:>4}x{height:<4} {area_ms:>10.3f} {hsv_ms:>9.3f} {area_ms / hsv_ms:>6.1f} "
            f"{food_area(frame, head):>8} {head.tool_area_px:>8}"
        )


def bench_3d(repeats: int) -> None:
    print("3D food volume per frame (median ms, rate)")
    print(f"  {'size':>9} {'method':>13} {'ms':>7} {'Hz':>6} {'points':>7} {'stride':>6} {'cm^3':>6}")
    view = SpoonView(SPOON_CAMERA_EYE, spoon_camera_rotation())
    pose = view.camera_in_tool
    for width, height in SIZES:
        intrinsics = camera_intrinsics(width, height)
        cylinder = cylinder_in_camera((0.0, 0.0, 0.005), (0.0, 0.0, 1.0), 0.024, 0.03, pose)
        empty_depth = render_depth(bowl_spoon, view, intrinsics)
        depth = render_depth(with_cap(bowl_spoon, 0.010, 0.008), view, intrinsics)
        for method in VolumeMethod:
            empty = empty_spoon_cloud(empty_depth, intrinsics, cylinder, VolumeParams(method=method))
            ms = median_ms(partial(food_volume, depth, empty), repeats)
            print(
                f"  {width:>4}x{height:<4} {method.value:>13} {ms:>7.2f} {1000.0 / ms:>6.0f} "
                f"{empty.points.shape[0]:>7} {empty.stride:>6} {food_volume(depth, empty):>6.2f}"
            )


SPOON_CYLINDER_IN_TOOL = ((0.001, 0.0, 0.008), (0.0, 0.0, 1.0), 0.024, 0.024)  # centre, axis, r, h


async def sim_samples(food: str, count: int, scoops: int, seed: int) -> list[tuple[str, float, Frame]]:
    """(kind, true grams, RGB-D frame) of the spoon above the bowl, empty first."""
    from feedd.drivers.protocol import DriverOptions
    from feedd.motion.scoop import load_scoop_demo
    from sim import operations
    from sim.cameras import CameraSpec
    from sim.driver import create_driver
    from sim.scoop_demo import move_to_pose, replay_demo
    from sim.spoon_dataset import (
        CollectionPlan,
        SpoonCollector,
        check_poses,
        collector_settings,
        hold,
        lift_onto_spoon,
        put_back,
        scoop_point,
        tipped,
    )

    poses, _ = check_poses(food)
    driver = await create_driver(DriverOptions(realtime=False, seed=seed, settings=collector_settings(food)))
    spoon = config_spoon_camera(driver)
    spec = CameraSpec("spoon", spoon[0], spoon[1], spoon[2], near=0.01, far=1.5, with_depth=True)
    rng = np.random.default_rng(seed)
    out: list[tuple[str, float, Frame]] = []
    try:
        collector = SpoonCollector(driver, poses, CollectionPlan(), seed=seed)
        engine = collector.engine
        await driver.arm.enable()

        async def shot(kind: str) -> None:
            frame, grams = await engine.run(operations.render_spoon_camera, spec)
            out.append((kind, float(grams), frame))
            print(f"  {len(out):3d} {kind}: {grams:.2f} g", flush=True)

        await move_to_pose(driver, poses.above_bowl, 1.5)
        await hold(driver, 0.3)
        await shot("empty")
        for _ in range(count):
            grains = int(rng.integers(1, collector.max_grains + 1))
            loan = await engine.run(lift_onto_spoon, grains, int(rng.integers(2**32)))
            await hold(driver, 0.4)
            try:
                await shot("placed")
            finally:
                await engine.run(put_back, loan)
        demo = load_scoop_demo()
        for _ in range(scoops):
            await replay_demo(driver, demo, scoop_point(poses, rng), slowdown=5.0)
            await move_to_pose(driver, poses.above_bowl, 1.0)
            await hold(driver, 0.3)
            await shot("scooped")
            await move_to_pose(driver, tipped(poses.above_bowl), 1.0)
            await hold(driver, 0.5)
            await move_to_pose(driver, poses.above_bowl, 1.0)
    finally:
        await driver.close()
    return out


def config_spoon_camera(driver: Driver) -> tuple[int, int, float]:
    """The sim's spoon camera: width, height and vertical field of view."""
    intrinsics = driver.cameras["spoon"].intrinsics
    fov = 2.0 * np.degrees(np.arctan((intrinsics.height / 2.0) / intrinsics.fy))
    return intrinsics.width, intrinsics.height, float(fov)


def bench_sim(food: str, count: int, scoops: int, seed: int, repeats: int) -> None:
    import asyncio

    from feedd.vision.portion import fit_monotone

    started = time.perf_counter()
    samples = asyncio.run(sim_samples(food, count, scoops, seed))
    wall = time.perf_counter() - started
    empty_frame = samples[0][2]
    assert empty_frame.depth is not None
    intrinsics = empty_frame.intrinsics
    # The spoon camera rides on the hand: its pose in the tool frame is fixed (sim/spoon.py).
    camera_in_tool = SpoonView(SPOON_CAMERA_EYE, spoon_camera_rotation()).camera_in_tool
    cylinder = cylinder_in_camera(*SPOON_CYLINDER_IN_TOOL, camera_in_tool)
    head = spoon_head_mask(empty_frame.rgb)
    empty = empty_spoon_cloud(empty_frame.depth, intrinsics, cylinder)
    rows: list[tuple[str, float, int, float]] = []
    for kind, true_grams, frame in samples[1:]:
        assert frame.depth is not None
        rows.append((kind, true_grams, food_area(frame.rgb, head), food_volume(frame.depth, empty)))
    print(
        f"Real sim, {food}, seed {seed}: {len(rows)} samples in {wall:.0f} s; spoon camera "
        f"{intrinsics.width}x{intrinsics.height}, tool area {head.tool_area_px} px, "
        f"empty cloud {empty.points.shape[0]} points"
    )
    grams = np.array([r[1] for r in rows])
    for name, column, unit in (("f2D area", 2, "px"), ("f3D volume", 3, "cm3")):
        x = np.array([r[column] for r in rows], dtype=float)
        fit, held = slice(0, None, 2), slice(1, None, 2)
        try:
            calibration = fit_monotone(x[fit], grams[fit], unit=unit)
        except BadInput as exc:
            print(f"  {name}: calibration refused: {exc.message}")
            continue
        predicted = np.array([calibration.grams(v) for v in x[held]])
        truth = grams[held]
        useful = truth > 0.0
        error = np.abs(predicted[useful] - truth[useful]) / truth[useful]
        print(
            f"  {name}: r {np.corrcoef(x, grams)[0, 1]:.3f}; held-out mean |error| "
            f"{100 * error.mean():.1f} %, worst {100 * error.max():.1f} % ({useful.sum()} samples); "
            f"knots {np.round(calibration.knots_x, 3).tolist()} -> "
            f"{np.round(calibration.knots_grams, 2).tolist()}"
        )
    for kind, g, a, v in rows:
        if kind == "scooped":
            print(f"  scooped: {g:.2f} g true, area {a} px, volume {v:.2f} cm^3")
    frame = samples[-1][2]
    assert frame.depth is not None
    area_ms = median_ms(partial(food_area, frame.rgb, head), repeats)
    volume_ms = median_ms(partial(food_volume, frame.depth, empty), repeats)
    print(
        f"  per frame on sim frames: 2D {area_ms:.3f} ms, 3D {volume_ms:.2f} ms ({1000 / volume_ms:.0f} Hz)"
    )


async def stop_latency(bites: int, seed: int, portion: str, bite_grams: float) -> None:
    """The stop latency of portion-controlled scoops in the real feed flow (see the module's doc)."""
    import tempfile

    from feedd.commands import Command, CommandKind, CommandSource
    from feedd.config import load_config
    from feedd.daemon import Daemon
    from feedd.events import Event, EventKind
    from feedd.flows import State

    with tempfile.TemporaryDirectory() as data_dir:
        config = load_config(
            environ={},
            overrides={
                "driver": {"realtime": False, "seed": seed},
                # The longest watchdog the config takes: on a loaded 2-core machine the default 0.25 s
                # tripped while the daemon waited for the CPU; this measures the stop, in sim time.
                "control": {"watchdog_s": 1.0},
                "meal": {"portion": portion, "bite_grams": bite_grams, "autonomy": "bite"},
                "store": {"data_dir": data_dir},
                "inputs": {"udp": {"enabled": False}, "lsl": {"enabled": False}},
            },
        )
        daemon = Daemon(config)
        await daemon.start()
        events: list[Event] = []
        detach = daemon.bus.listen(events.append)
        controller = daemon.controller
        track: list[tuple[float, str, FloatArray]] = []
        tick = 1.0 / config.control.tick_hz
        try:
            await daemon.submit(Command(CommandKind.START_MEAL, CommandSource.CLI))
            while sum(e.kind is EventKind.BITE for e in events) < bites:
                assert controller.state is not State.FAULT, controller.fault_message
                motion = controller.motion
                q = controller.driver.arm.joint_state().positions
                track.append(
                    (
                        controller.clock.now(),
                        motion.name if motion else "",
                        controller.kin.tool_pose(q)[:3, 3],
                    )
                )
                if controller.state is State.AWAITING_GO or (
                    controller.state is State.IDLE and controller.meal
                ):
                    await daemon.submit(Command(CommandKind.GO, CommandSource.CLI))
                await controller.timers.next_tick()
        finally:
            detach()
            await daemon.stop()
    stops = [e.data for e in events if e.kind is EventKind.PERCEPTION and e.data.get("action") == "stop"]
    scoops = [e.data for e in events if e.kind is EventKind.SCOOP]
    print(
        f"Stop latency, real feed flow, portion {portion}, {bite_grams} g, seed {seed}: "
        f"{len(scoops)} scoops, {len(stops)} stopped by the estimate (control tick {1000 * tick:.1f} ms)"
    )
    print(f"  {'frame->stop':>12} {'stop->still':>12} {'travel':>8} {'est g':>6} {'true g':>7}")
    times = np.array([t for t, _, _ in track])
    stopped = [s for s in scoops if s.get("portion_stopped")]
    for stop, scoop in zip(stops, stopped, strict=False):
        crossed = stop["frame_stamp"]
        decided = crossed + stop["stop_latency_s"]
        i = int(np.searchsorted(times, crossed))
        still = None
        for k in range(i + 1, len(track)):
            speed = float(np.linalg.norm(track[k][2] - track[k - 1][2])) / tick
            if times[k] >= decided and speed < 0.001:
                still = times[k]
                break
        end = int(np.searchsorted(times, still if still is not None else decided))
        travel = max(float(np.linalg.norm(track[k][2] - track[i][2])) for k in range(i, max(i + 1, end + 1)))
        truth = scoop.get("true_grams")
        print(
            f"  {1000 * stop['stop_latency_s']:>9.1f} ms "
            f"{'' if still is None else f'{1000 * (still - decided):>9.1f} ms'} {1000 * travel:>5.1f} mm "
            f"{stop['estimated_grams']:>6.2f} {truth if truth is not None else float('nan'):>7.2f}"
        )
    print("  (sim time; the estimate itself takes the per-frame wall time above on a real robot)")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--threads", type=int, default=1, help="OpenCV threads (0: OpenCV's default)")
    parser.add_argument(
        "--sim", type=int, default=0, metavar="N", help="check in the real sim with N samples"
    )
    parser.add_argument("--scoops", type=int, default=0, help="real scoops in the --sim check")
    parser.add_argument("--stop", type=int, default=0, metavar="N", help="stop latency over N real bites")
    parser.add_argument("--portion", choices=["2d", "3d", "auto"], default="2d")
    parser.add_argument("--bite-grams", type=float, default=4.0)
    parser.add_argument("--food", default="rice")
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args()
    if args.threads > 0:
        cv2.setNumThreads(args.threads)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"OpenCV {cv2.__version__} ({cv2.getNumThreads()} thread(s)), numpy {np.__version__}, "
        f"scipy {scipy.__version__}; {os.cpu_count()} cores, load average {load:.1f}; "
        f"medians of {args.repeats} runs"
    )
    if args.stop > 0:
        import asyncio

        asyncio.run(stop_latency(args.stop, args.seed, args.portion, args.bite_grams))
        return
    if args.sim > 0:
        bench_sim(args.food, args.sim, args.scoops, args.seed, min(args.repeats, 50))
        return
    bench_2d(args.repeats)
    bench_3d(args.repeats)


if __name__ == "__main__":
    main()
