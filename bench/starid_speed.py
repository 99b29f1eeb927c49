"""Speed and accuracy of ``fast`` and ``tracking`` on synthetic paper-grid frames.

Prints correct %, false positives, median/p99 time per condition, tracking time at ~20 stars,
and the attitude error against the per-frame theoretical bound (QUEST covariance with
sigma = noise_px / focal_px), cross-boresight and roll separately. Writes bench/out/starid_speed.png.

    .venv/bin/python bench/starid_speed.py [--frames 1000]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

import catalog  # noqa: E402
from emulator.attitude import fisher_covariance  # noqa: E402
from emulator.camera import Camera  # noqa: E402
from emulator.starid import make_identifier, make_scene  # noqa: E402

CONDITIONS = {"none": (0, 0), "1 false": (1, 0), "3 false": (3, 0), "1 missing": (0, 1),
              "2 missing": (0, 2), "1 false + 1 missing": (1, 1)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--noise-px", type=float, default=0.5)
    args = ap.parse_args()
    stars = catalog.load(mag_limit=6.0, epoch=2026.0)
    cam = Camera.preset("paper")
    f = cam.focal_length_px
    fast = make_identifier("fast", stars, cam, centroid_sigma_px=args.noise_px)
    rng = np.random.default_rng(2026)
    times = {}
    ratios_xb, ratios_roll = [], []
    for name, (n_false, n_missing) in CONDITIONS.items():
        ok = fp = few = 0
        ts = []
        for _ in range(args.frames):
            sc = make_scene(stars, cam, rng, noise_px=args.noise_px, n_false=n_false, n_missing=n_missing)
            few += sc.n_true < 4
            t0 = time.perf_counter()
            sol = fast.identify(sc.xy, sc.brightness)
            ts.append(time.perf_counter() - t0)
            if sol is None:
                continue
            err = np.degrees(np.arccos(np.clip(sol.boresight_icrf() @ sc.boresight_icrf(), -1, 1))) * 3600
            if err >= 60:
                fp += 1
                continue
            ok += 1
            if name == "none":
                e = (sc.sensor_from_icrf * sol.sensor_from_icrf.inv()).as_rotvec()
                true_rows = [stars.index_of(i) for i in sol.matches[:, 1]]
                b = sc.sensor_from_icrf.apply(np.asarray(stars.unit_icrf[true_rows]))
                p = fisher_covariance(b, np.full(len(b), args.noise_px / f))
                ratios_xb.append((e[0] ** 2 + e[1] ** 2) / (p[0, 0] + p[1, 1]))
                ratios_roll.append(e[2] ** 2 / p[2, 2])
        ts = np.array(ts) * 1e3
        times[name] = ts
        print(f"fast  {name:22s} correct {100 * ok / args.frames:6.2f} %  false+ {fp}  none {args.frames - ok - fp}"
              f"  (<4 stars: {few})  median {np.median(ts):.3f} ms  p99 {np.percentile(ts, 99):.3f} ms"
              f"  max {ts.max():.3f} ms")
    print(f"attitude error / bound (RMS ratio, 'none' cell): cross-boresight "
          f"{np.sqrt(np.mean(ratios_xb)):.3f}  roll {np.sqrt(np.mean(ratios_roll)):.3f}")
    # tracking at ~20 stars
    tr = make_identifier("tracking", stars, cam)
    while True:
        sc = make_scene(stars, cam, rng, noise_px=args.noise_px)
        if 19 <= len(sc.xy) <= 21:
            break
    w = np.deg2rad([0.6, 0.8, 0.0])
    att = sc.sensor_from_icrf
    tr.identify(sc.xy, sc.brightness)
    tt, lost = [], 0
    for _ in range(args.frames):
        att = Rotation.from_rotvec(-w * 0.1) * att
        s2 = make_scene(stars, cam, rng, noise_px=args.noise_px, sensor_from_icrf=att)
        t0 = time.perf_counter()
        sol = tr.identify(s2.xy, s2.brightness, rate_sensor_rad_s=w, dt_s=0.1)
        tt.append(time.perf_counter() - t0)
        lost += sol is None and s2.n_true >= 4
    fixed = []
    prior = sc.sensor_from_icrf
    for _ in range(args.frames):
        t0 = time.perf_counter()
        tr.identify(sc.xy, sc.brightness, prior=prior)
        fixed.append(time.perf_counter() - t0)
    tt, fixed = np.array(tt) * 1e3, np.array(fixed) * 1e3
    print(f"tracking 1 deg/s slew @10 Hz: lost {lost}, fallbacks {tr.n_fallbacks}, median {np.median(tt):.3f} ms"
          f"  p99 {np.percentile(tt, 99):.3f} ms")
    print(f"tracking {len(sc.xy)} stars: median {np.median(fixed):.3f} ms  p99 {np.percentile(fixed, 99):.3f} ms")
    out = Path(__file__).resolve().parent / "out"
    out.mkdir(exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.boxplot(list(times.values()) + [fixed], tick_labels=list(times) + ["tracking"], showfliers=False)
    ax.set_ylabel("time per frame (ms)")
    ax.set_title(f"fast / tracking, noise {args.noise_px} px")
    plt.setp(ax.get_xticklabels(), rotation=30, ha="right")
    fig.tight_layout()
    fig.savefig(out / "starid_speed.png", dpi=100)
    print(f"plot: {out / 'starid_speed.png'}")


if __name__ == "__main__":
    main()
