"""Runs inside bench/peers/.venv-cedar: solve frames from a .npz with cedar-solve (tetra3).

Usage: python _cedar_worker.py FRAMES.npz RESULT.npz. Input: ``xy`` (sum N, 2) centroids in the
project's convention (pixel centre at integer coordinates), ``counts`` per frame, ``width``,
``height``, ``fov_deg``. tetra3 takes (y, x) measured from the image's top-left corner, so the
project's coordinates are shifted by +0.5 px. Not imported by the project (numpy < 2 here).
"""

import logging
import sys
import time

import numpy as np
import tetra3


def main(src: str, dst: str) -> None:
    logging.disable(logging.INFO)
    data = np.load(src)
    xy, counts = data["xy"], data["counts"]
    width, height, fov = int(data["width"]), int(data["height"]), float(data["fov_deg"])
    solver = tetra3.Tetra3()
    n = len(counts)
    ra = np.full(n, np.nan)
    dec = np.full(n, np.nan)
    roll = np.full(n, np.nan)
    t_wall = np.zeros(n)
    t_solve = np.zeros(n)
    starts = np.concatenate([[0], np.cumsum(counts)])
    for f in range(n):
        pts = xy[starts[f]:starts[f + 1]]
        yx = np.column_stack([pts[:, 1] + 0.5, pts[:, 0] + 0.5])
        t0 = time.perf_counter()
        res = solver.solve_from_centroids(yx, (height, width), fov_estimate=fov)
        t_wall[f] = time.perf_counter() - t0
        t_solve[f] = res.get("T_solve") or 0.0
        if res.get("RA") is not None:
            ra[f], dec[f], roll[f] = res["RA"], res["Dec"], res["Roll"]
    np.savez(dst, ra_deg=ra, dec_deg=dec, roll_deg=roll, time_s=t_wall, t_solve_ms=t_solve,
             solved=np.isfinite(ra))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
