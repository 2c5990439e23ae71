"""Fit the Discriminative Optimization maps for the sim's head and write feedd/data/head_do_maps.npz.

    .venv/bin/python bench/fit_head_do.py [--seed 7] [--size 640x480] [--samples 3000] [--stages 12]
                                          [--out feedd/data/head_do_maps.npz]

The feeding paper's training (and the DO paper's): the head model is built from one real sim frame
(still head, the face box widened to the head, DBSCAN; feedd.vision.head_model), its mouth placed from
the face box and depth as on hardware. DO's model is that head on a 16 mm grid; the training scenes
are the head at the scene clouds' 8 mm, under random rotations (up to 35 degrees) and translations
(up to 9 cm), resampled, with depth noise, sometimes partly hidden, with the torso and other points
that stood near the head in that frame kept still. The maps D_k are learned one after the other by
ridge regression (feedd.vision.head_registration.train_do). Deterministic: the same seed writes the
same file.

--seed is both the sim's seed for the frame and the perturbations' seed. The choices here were made on
other seeds than the reported ones: sigma and the offset sampling on seed 1's look_around frames, the
8 mm training head (rather than the model's own points) on seed 8 (``bench_registration.py --seeds 8
--maps <file>``); bench/bench_registration.py reports on 101 and 102.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.bench_registration import capture
from feedd.vision.face import detect_faces
from feedd.vision.head_model import build_head_model, coarser_model
from feedd.vision.head_registration import DEFAULT_DO_MAPS, DoMaps, DoTrainingParams, save_do_maps, train_do
from feedd.vision.head_tracker import head_scene

# DO's feature has two entries per model point and each map is 6 x that: a 16 mm grid keeps a head at
# about 300 points, so the 12 maps are 6 x 600 each and 3,000 samples over-determine them.
DO_MODEL_VOXEL = 0.016  # m
# Scene points this far from every model point are not the head: the clutter kept still in training.
CLUTTER_GAP = 0.02  # m


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--samples", type=int, default=DoTrainingParams.samples)
    parser.add_argument("--stages", type=int, default=DoTrainingParams.stages)
    parser.add_argument("--out", type=Path, default=DEFAULT_DO_MAPS)
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    shot = asyncio.run(capture(args.seed, "still", 1, 10.0, width, height))[0]
    frame = shot.frame
    faces = detect_faces(frame.rgb)
    if not faces or frame.depth is None:
        sys.exit(f"no face in seed {args.seed}'s first frame")
    full = build_head_model(frame.depth, frame.intrinsics, faces[0])
    model = coarser_model(full, DO_MODEL_VOXEL)
    scene = head_scene(full, frame, full.centroid)
    gaps, _ = cKDTree(full.points + full.centroid).query(scene)
    clutter = scene[gaps > CLUTTER_GAP] - full.centroid
    bias = 100 * float(np.linalg.norm(full.mouth + full.centroid - shot.mouth_in_camera))
    print(
        f"seed {args.seed} {args.size}: head model {len(full.points)} points, DO model {len(model.points)}, "
        f"clutter {len(clutter)}; model mouth {bias:.2f} cm from the true mouth"
    )
    params = DoTrainingParams(samples=args.samples, stages=args.stages)
    began = time.perf_counter()
    maps = train_do(
        model,
        np.random.default_rng(args.seed),
        params,
        clutter=clutter,
        head_points=full.points,  # the 8 mm head: as dense as the scene clouds registered per frame
        progress=lambda k, e: print(
            f"  map {k + 1:2d}: training translation error {100 * e:.2f} cm RMS", flush=True
        ),
    )
    maps = DoMaps(
        maps.model,
        maps.maps,
        maps.sigma,
        maps.provenance
        | {
            "fit_seeds": [args.seed],
            "frame_size": args.size,
            "model_voxel_m": DO_MODEL_VOXEL,
            "sigma_m": params.sigma,
            "max_rotation_deg": math.degrees(params.max_rotation),
        },
    )
    save_do_maps(maps, args.out)
    print(
        f"trained in {time.perf_counter() - began:.0f} s; "
        f"wrote {args.out} ({args.out.stat().st_size // 1024} KiB)"
    )


if __name__ == "__main__":
    main()
