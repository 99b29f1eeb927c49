"""Gyro benchmark: Allan deviation of 1 h of emulated STIM210 output, the fitted angle random
walk (ARW) and bias instability (B) against the configured values.

Run: ``.venv/bin/python bench/gyro.py [--hours 1] [--seeds 1] [--wire] [--arw N] [--bias-instability B]``
(prints the figures, writes bench/out/gyro_allan.png).

The error model (``emulator.sensor.gyro``) is stepped in lockstep at the flight output rate
(10 Hz, one sample per 100 ms datagram), seeded, with the spacecraft at rest, exactly as the
emulator samples it for each datagram. ``--wire`` also sends every sample through the STIM210
device model in the flight configuration (``d j``, ``u m``, ``m 0``) and decodes the bytes, so
the curve is the one a flight computer would measure.

The estimator (``emulator.sensor.allan.fit_noise_terms``): the overlapping AVAR at log-spaced
taus from 3 s to half the record, pooled over the three axes (below ~2 s the emulated flicker,
a sum of Gauss-Markov processes with correlation times from 0.1 s, is 3-13 % under its floor:
the band's edge; so quantisation, a 0.1 s term, is not resolved and fits to ~0), fitted with the full IEEE
952 / 1554 model AVAR = 3 Q^2/tau^2 + N^2/tau + (2 ln2/pi) B^2 + K^2 tau/3 by iteratively
reweighted non-negative least squares, each point weighted by its AVAR variance under the
current model (equivalent degrees of freedom per noise type and cluster count). Two variants:
"Q, N, B, K" (every term free) and "Q, N, B" (K = 0: a 1 h record hardly resolves the
configured RRW, which at tau = 1800 s is 0.06 deg/h against the 0.2 deg/h flicker floor). With
``--seeds`` it prints each estimate's mean, its seed spread (the honest 1-sigma of one 1 h run;
the fit's formal sigma is optimistic because neighbouring taus are correlated) and the
standard error of the mean.

What 1 h can resolve: the ARW line N/sqrt(tau) meets the bias-instability floor 0.664 B only
near tau = (N / 0.664 B)^2 = 900 s, where 1 h holds four independent clusters; B is then known
to about 20 % (1 sigma) from one 1 h run, whatever the estimator. ``--arw`` / ``--bias-instability``
configure other values: with the crossover at tens of seconds (e.g. ``--arw 0.01``) 1 h resolves
B to a few per cent, which checks the model's flicker generator where the statistics allow it.
The model's B is a flicker coefficient (the floor is 0.664 B); a first-order Gauss-Markov bias of
sigma s and correlation time T instead has an Allan peak of 0.617 s at tau = 1.89 T (printed below).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import matplotlib
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from emulator.sensor.allan import (  # noqa: E402
    FLICKER_FLOOR,
    GM_PEAK_ADEV,
    GM_PEAK_TAU,
    NoiseFit,
    allan_deviation,
    cluster_sizes,
    fit_noise_terms,
)
from emulator.sensor.gyro import GyroErrorConfig, GyroModel  # noqa: E402
from emulator.sensor.whittle import cramer_rao_bound, fit_whittle  # noqa: E402
from protocol.stim210 import FORMAT_BY_LETTER, decode_datagram, encode_command  # noqa: E402
from protocol.stim210_device import GyroReading, Stim210Config, Stim210Device  # noqa: E402

OUT = ROOT / "bench" / "out"
TAU0_NS = 100_000_000
TAU0_S = TAU0_NS * 1e-9
RAD = 180.0 / math.pi
ARW_UNIT = RAD * 60.0  # rad/sqrt(s) -> deg/sqrt(h)
B_UNIT = RAD * 3600.0  # rad/s -> deg/h
K_UNIT = RAD * 3600.0 * 60.0  # rad/s/sqrt(s) -> deg/h/sqrt(h)
FIT_FROM_S = 3.0  # below ~2 s the model's flicker band (correlation times from 0.1 s) has not reached its floor


def emulate(cfg: GyroErrorConfig, seed: int, n: int, wire: bool) -> tuple[np.ndarray, float]:
    """``n`` lockstep samples at 10 Hz; returns (rates rad/s (n, 3), seconds per sample)."""
    model = GyroModel(cfg, np.random.default_rng(seed))
    rest = np.zeros(3)
    out = np.empty((n, 3))
    t0 = time.perf_counter()
    if not wire:
        for k in range(n):
            out[k] = model.sample((k + 1) * TAU0_NS, rest).rate_rad_s
        return out, (time.perf_counter() - t0) / n
    dev = Stim210Device(Stim210Config(trigger_wired=True))
    dev.receive(b"".join(encode_command(c) for c in ("SERVICEMODE", "d j", "u m", "m 0", "x N")), 0)
    fmt = FORMAT_BY_LETTER["j"]

    def measure(t_ns: int) -> GyroReading:
        s = model.sample(t_ns, rest)
        return GyroReading(tuple(s.rate_rad_s), tuple(s.angle_rad), tuple(s.temperature_c))

    # the first datagram is the reference of the first average; trigger one 100 ms early
    start = 5 * 1_000_000_000
    dev.trigger(start)
    dev.poll(start + 10**6, measure)
    for k in range(n):
        t = start + (k + 1) * TAU0_NS
        dev.trigger(t)
        ((_, data),) = dev.poll(t + 10**6, measure)
        out[k] = np.array(decode_datagram(data, fmt).rate_deg_s) / RAD
    return out, (time.perf_counter() - t0) / n


def fit(rates: np.ndarray, rrw: bool = True) -> tuple[np.ndarray, np.ndarray, NoiseFit, list[NoiseFit]]:
    n = rates.shape[0]
    m = cluster_sizes(n, per_decade=10, max_fraction=0.5)
    m = m[2 * m < n]
    tau, adev = allan_deviation(rates, TAU0_S, m)
    pooled = np.sqrt((adev**2).mean(axis=1))
    sel = tau >= FIT_FROM_S
    per_axis = [fit_noise_terms(tau[sel], adev[sel, a], n, TAU0_S, rrw=rrw) for a in range(3)]
    return tau, adev, fit_noise_terms(tau[sel], pooled[sel], n, TAU0_S, rrw=rrw), per_axis


def _line(label: str, f: NoiseFit, want: tuple[float, float, float]) -> tuple[float, float]:
    arw, b = f.arw * ARW_UNIT, f.bias_instability * B_UNIT
    verdict = ["within 10 %" if abs(g / w - 1.0) <= 0.10 else "NOT within 10 %"
               for g, w in zip((arw, b), want[:2], strict=True)]
    print(f"  {label}: ARW {arw:.4f} ({_pct(arw, want[0])}, {verdict[0]})  "
          f"B {b:.4f} +- {f.sigma[2] * B_UNIT:.4f} formal ({_pct(b, want[1])}, {verdict[1]})  "
          f"RRW {f.rrw * K_UNIT:.4f}")
    return arw, b


def _pct(got: float, want: float) -> str:
    return f"{100.0 * (got / want - 1.0):+6.1f} %" if want else "   n/a"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--seeds", type=int, default=1, help="repeat with seeds 0..N-1 and print the spread")
    ap.add_argument("--wire", action="store_true", help="through the STIM210 device model and its bytes")
    ap.add_argument("--arw", type=float, default=None, help="configured ARW, deg/sqrt(h) (default: the STIM210's)")
    ap.add_argument("--bias-instability", type=float, default=None,
                    help="configured bias instability, deg/h (default: the STIM210's)")
    ap.add_argument("--whittle", action="store_true",
                    help="also the Whittle maximum-likelihood fit of the periodogram, and the Cramer-Rao bound")
    ap.add_argument("--quick", action="store_true", help="skip the each-term-alone runs and the plot")
    args = ap.parse_args()
    n = int(round(args.hours * 3600.0 / TAU0_S))
    overrides = {k: v for k, v in (("arw_deg_sqrt_h", args.arw), ("bias_instability_deg_h", args.bias_instability))
                 if v is not None}
    cfg = dataclasses.replace(GyroErrorConfig(), **overrides)
    want = (cfg.arw_deg_sqrt_h, cfg.bias_instability_deg_h, cfg.rrw_deg_h_sqrt_h)
    print(f"gyro Allan bench: {args.hours:g} h at 10 Hz lockstep ({n} samples/axis), "
          f"{'STIM210 config with ' + str(overrides) if overrides else 'default STIM210 config'}, "
          f"{'via the wire (flight format 0xA0, u m)' if args.wire else 'error model directly'}")
    print(f"configured: ARW {want[0]:.4f} deg/sqrt(h)  B {want[1]:.4f} deg/h  RRW {want[2]:.4f} deg/h/sqrt(h)")
    results: dict[str, list[tuple[float, float]]] = {"Q, N, B, K": [], "Q, N, B": []}
    if args.whittle:
        results.update({"Whittle N, B, K": [], "Whittle N, B": []})
        si = (want[0] / ARW_UNIT, want[1] / B_UNIT, want[2] / K_UNIT)
        for label, free in (("N, B, K free", ("arw", "bias_instability", "rrw")),
                            ("N, B free, K known", ("arw", "bias_instability"))):
            crb = cramer_rao_bound(n, TAU0_S, *si, n_axes=3, free=free)
            print(f"Cramer-Rao bound (Whittle Fisher information, {n} samples x 3 axes, {label}): "
                  f"ARW 1-sigma >= {100 * crb['arw'] / si[0]:.2f} %, B 1-sigma >= "
                  f"{100 * crb['bias_instability'] / si[1]:.1f} % of configured; an unbiased B with that sigma "
                  f"lands within 10 % in {100 * math.erf(0.1 / (crb['bias_instability'] / si[1]) / math.sqrt(2)):.0f} %"
                  f" of runs")
    first = None
    for seed in range(args.seeds):
        rates, per_sample = emulate(cfg, seed, n, args.wire)
        print(f"seed {seed} ({per_sample * 1e6:.0f} us/sample wall), pooled over X, Y, Z:")
        for label, rrw in (("Q, N, B, K", True), ("Q, N, B", False)):
            tau, adev, pooled, axes = fit(rates, rrw)
            results[label].append(_line(f"fit {label:10s}", pooled, want))
            print("      per axis: " + "  ".join(f"{'XYZ'[a]}: ARW {f.arw * ARW_UNIT:.4f} B "
                                               f"{f.bias_instability * B_UNIT:.4f}" for a, f in enumerate(axes)))
            if first is None:
                first = (tau, adev, pooled)
        if args.whittle:
            for label, rrw in (("Whittle N, B, K", True), ("Whittle N, B", False)):
                w = fit_whittle(rates, TAU0_S, rrw=rrw)
                results[label].append(_line(f"fit {label:10s}", NoiseFit(w.arw, w.bias_instability, w.rrw,
                                                                          sigma=(0.0, w.sigma["arw"],
                                                                                 w.sigma["bias_instability"], 0.0)),
                                            want))
    if args.seeds > 1:
        for label, rows in results.items():
            r = np.array(rows)
            for name, col, w in (("ARW", 0, want[0]), ("B", 1, want[1])):
                inside = np.mean(np.abs(r[:, col] / w - 1.0) <= 0.10)
                mean, std = r[:, col].mean(), r[:, col].std(ddof=1)
                print(f"over {args.seeds} seeds, fit {label}: {name} mean {mean:.4f} ({_pct(mean, w)}) "
                      f"+- {std / math.sqrt(args.seeds):.4f} (standard error), one run's spread {std:.4f} "
                      f"({100 * std / w:.1f} % of configured), within 10 % in {100 * inside:.0f} % of runs")
    print(f"Gauss-Markov relation: a GM rate of sigma s, correlation time T peaks at ADEV {GM_PEAK_ADEV:.4f} s "
          f"at tau = {GM_PEAK_TAU:.3f} T; flicker of coefficient B has the floor {FLICKER_FLOOR:.4f} B")
    if args.quick:
        return
    print("each term alone (seed 0, same length; checks the generators apart from the ARW/B overlap):")
    quiet = dict(arw_deg_sqrt_h=0.0, bias_instability_deg_h=0.0, rrw_deg_h_sqrt_h=0.0, quantum_deg_s=0.0)
    for name, key, idx in (("ARW", "arw_deg_sqrt_h", 0), ("B", "bias_instability_deg_h", 1)):
        alone = dataclasses.replace(cfg, **{**quiet, key: getattr(cfg, key)})
        _, _, f, _ = fit(emulate(alone, 0, n, False)[0], rrw=False)
        got = (f.arw * ARW_UNIT, f.bias_instability * B_UNIT)[idx]
        print(f"    {name} alone: {got:.4f} vs {want[idx]:.4f} ({_pct(got, want[idx])})")
    tau, adev, pooled = first
    OUT.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    for a in range(3):
        ax.loglog(tau, adev[:, a] * B_UNIT, lw=1.0, alpha=0.7, label=f"emulated, axis {'XYZ'[a]}")
    configured = NoiseFit(want[0] / ARW_UNIT, want[1] / B_UNIT, want[2] / K_UNIT)
    ax.loglog(tau, configured.adev(tau) * B_UNIT, "k--", lw=1.5, label="configured (N, B, K)")
    ax.loglog(tau, pooled.adev(tau) * B_UNIT, "r:", lw=1.5, label="fit Q, N, B, K (pooled)")
    ax.axhline(FLICKER_FLOOR * want[1], color="grey", lw=0.8, label="0.664 B")
    ax.set_xlabel("tau [s]")
    ax.set_ylabel("Allan deviation [deg/h]")
    ax.set_title(f"STIM210 emulated output, {args.hours:g} h at 10 Hz (seed 0)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = OUT / "gyro_allan.png"
    fig.savefig(path, dpi=120)
    print(f"plot: {path}")


if __name__ == "__main__":
    main()
