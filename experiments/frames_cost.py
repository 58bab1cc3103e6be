"""What keeping the particles of every frame costs the compiled loop (``--frames 1``), and what writing them costs.

    python experiments/frames_cost.py      # about 3 minutes on 2 cores

Case 1 at dr = 0.004 to 0.42 s, alternately without and with a snapshot at every 5 ms frame, three times each
(one process, one compilation each); ``Result.runtime_s`` is the loop's wall time without compilation. Writes
``experiments/results/frames_cost.json``.
"""

import json
import os
import statistics
import tempfile
import time

import jax

jax.config.update("jax_enable_x64", True)

from jaxsph import koshizuka_oka, simulate  # noqa: E402
from jaxsph.frames import frame_times, write_frames, write_movie  # noqa: E402
from jaxsph.simulate import setup  # noqa: E402

OUT = os.path.join(os.path.dirname(__file__), "results", "frames_cost.json")


def main(repeats: int = 3):
    scene = koshizuka_oka(dr=0.004)
    every = frame_times(scene.t_end, setup(scene, scene.t_end)[0], 1)
    plain, kept = [], []
    for _ in range(repeats):
        plain.append(simulate(scene, progress=False).runtime_s)
        r = simulate(scene, progress=False, snapshot_times=every)
        kept.append(r.runtime_s)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        write_frames(r, os.path.join(tmp, "frames"))
        t_frames = time.perf_counter() - t0
        t0 = time.perf_counter()
        movie = write_movie(r, os.path.join(tmp, "run.mp4"))
        t_movie = time.perf_counter() - t0
    out = {"case": "koshizuka-oka dr=0.004 to 0.42 s", "frames": len(r.snapshots), "runtime_plain_s": plain,
           "runtime_frames_s": kept, "median_ratio": statistics.median(kept) / statistics.median(plain),
           "write_frames_s": t_frames, "write_movie_s": t_movie, "movie": os.path.basename(movie)}
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    with open(OUT, "w") as f:
        json.dump(out, f, indent=1)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
