"""Speed and accuracy of ``fast`` and ``tracking`` on synthetic paper-grid frames.

Prints correct %, false positives, frames with fewer than 4 real stars, median/p99 time per
condition, tracking time at ~20 stars and through a 1 deg/s slew at 10 Hz, and the attitude
error against the per-frame theoretical bound (QUEST covariance with sigma = noise_px / focal_px),
cross-boresight and roll separately. Times are wall clock (perf_counter) and, because the machine
is shared, this thread's CPU time (thread_time) beside it. Writes bench/out/starid_speed.png.

    PYTHONPATH=. .venv/bin/python bench/starid_speed.py [--frames 1000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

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
        ts, cs = [], []
        for _ in range(args.frames):
            sc = make_scene(stars, cam, rng, noise_px=args.noise_px, n_false=n_false, n_missing=n_missing)
            few += sc.n_true < 4
            c0 = time.thread_time()
            t0 = time.perf_counter()
            sol = fast.identify(sc.xy, sc.brightness)
            ts.append(time.perf_counter() - t0)
            cs.append(time.thread_time() - c0)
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
        ts, cs = np.array(ts) * 1e3, np.array(cs) * 1e3
        times[name] = cs
        print(f"fast  {name:20s} correct {100 * ok / args.frames:6.2f} %  false+ {fp}  none {args.frames - ok - fp}"
              f" (<4 stars: {few}; correct of the others"
              f" {100 * ok / max(args.frames - few, 1):6.2f} %)"
              f"  wall median {np.median(ts):.3f} p99 {np.percentile(ts, 99):.3f} ms"
              f"  cpu median {np.median(cs):.3f} p99 {np.percentile(cs, 99):.3f} max {cs.max():.2f} ms")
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
    tr.n_fallbacks = 0
    tt, tc, lost, wrong = [], [], 0, 0
    for _ in range(args.frames):
        att = Rotation.from_rotvec(-w * 0.1) * att
        s2 = make_scene(stars, cam, rng, noise_px=args.noise_px, sensor_from_icrf=att)
        c0 = time.thread_time()
        t0 = time.perf_counter()
        sol = tr.identify(s2.xy, s2.brightness, rate_sensor_rad_s=w, dt_s=0.1)
        tt.append(time.perf_counter() - t0)
        tc.append(time.thread_time() - c0)
        lost += sol is None and s2.n_true >= 4
        if sol is not None:
            wrong += np.degrees(np.arccos(np.clip(sol.boresight_icrf() @ s2.boresight_icrf(), -1, 1))) * 3600 >= 60
    fixed, fixed_c = [], []
    prior = sc.sensor_from_icrf
    for _ in range(args.frames):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        tr.identify(sc.xy, sc.brightness, prior=prior)
        fixed.append(time.perf_counter() - t0)
        fixed_c.append(time.thread_time() - c0)
    tt, tc, fixed, fixed_c = (np.array(x) * 1e3 for x in (tt, tc, fixed, fixed_c))
    print(f"tracking 1 deg/s slew @10 Hz ({args.frames} frames): lost {lost}, wrong {wrong}, fallbacks {tr.n_fallbacks}"
          f"  wall median {np.median(tt):.3f} p99 {np.percentile(tt, 99):.3f} ms"
          f"  cpu median {np.median(tc):.3f} p99 {np.percentile(tc, 99):.3f} ms")
    print(f"tracking {len(sc.xy)} stars (prior given): wall median {np.median(fixed):.3f} p99 "
          f"{np.percentile(fixed, 99):.3f} ms  cpu median {np.median(fixed_c):.3f}"
          f" p99 {np.percentile(fixed_c, 99):.3f} ms")
    out = Path(__file__).resolve().parent / "out"
    out.mkdir(exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.boxplot(list(times.values()) + [fixed_c, tc], tick_labels=list(times) + ["tracking 20", "tracking slew"],
               showfliers=False, whis=(1, 99))
    ax.axhline(0.25, color="g", lw=0.8, ls="--", label="fast median target")
    ax.axhline(1.0, color="r", lw=0.8, ls="--", label="fast p99 target")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_ylabel("CPU time per frame (ms; whiskers 1-99 %)")
    ax.set_title(f"fast / tracking, noise {args.noise_px} px")
    plt.setp(ax.get_xticklabels(), rotation=30, ha="right")
    fig.tight_layout()
    fig.savefig(out / "starid_speed.png", dpi=100)
    print(f"plot: {out / 'starid_speed.png'}")


if __name__ == "__main__":
    main()
