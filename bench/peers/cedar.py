"""cedar-solve (a tetra3 fork, PyPI ``cedar-solve``) as a peer: same frames, its own venv.

cedar-solve pins numpy < 2, so it never enters the project's environment: :func:`ensure_venv`
creates ``bench/peers/.venv-cedar`` (``python -m venv`` + ``pip install cedar-solve``; needs the
network once) and :func:`run_frames` sends the frames to ``_cedar_worker.py`` running in that
venv through a ``.npz`` file, getting back per-frame boresight RA/Dec, roll and solve time.
cedar's own default database (``default_database``, FOV 10-30 deg) and defaults are used, with
``fov_estimate`` set to the camera's horizontal FOV.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["VENV", "CedarUnavailableError", "ensure_venv", "run_frames"]

HERE = Path(__file__).resolve().parent
VENV = HERE / ".venv-cedar"
WORKER = HERE / "_cedar_worker.py"


class CedarUnavailableError(RuntimeError):
    """cedar-solve could not be installed or run; the message holds the exact error."""


def _python() -> Path:
    return VENV / "bin" / "python"


def ensure_venv() -> Path:
    """The venv's python, creating the venv and installing cedar-solve if needed."""
    py = _python()
    if py.exists() and subprocess.run([str(py), "-c", "import tetra3"], capture_output=True).returncode == 0:
        return py
    steps = [[sys.executable, "-m", "venv", str(VENV)],
             [str(py), "-m", "pip", "install", "--quiet", "cedar-solve"]]
    for cmd in steps:
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise CedarUnavailableError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return py


def run_frames(xy_list: list[np.ndarray], width: int, height: int, fov_deg: float) -> dict[str, np.ndarray]:
    """Solve every frame with cedar-solve. ``xy_list``: per-frame (N, 2) centroids in this
    project's pixel convention (pixel centres at integers), brightest first.

    Returns arrays ``solved`` (bool), ``boresight_icrf`` (F, 3), ``roll_deg``, ``time_s`` (wall
    time of ``solve_from_centroids`` measured inside the worker) and ``t_solve_ms`` (cedar's own).
    """
    py = ensure_venv()
    counts = np.array([len(x) for x in xy_list], dtype=np.int64)
    flat = np.concatenate([np.asarray(x, float).reshape(-1, 2) for x in xy_list]) if len(xy_list) else np.zeros((0, 2))
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "frames.npz", Path(tmp) / "result.npz"
        np.savez(src, xy=flat, counts=counts, width=width, height=height, fov_deg=fov_deg)
        proc = subprocess.run([str(py), str(WORKER), str(src), str(dst)], capture_output=True, text=True)
        if proc.returncode != 0:
            raise CedarUnavailableError(f"cedar worker failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
        with np.load(dst) as res:
            out = {k: res[k] for k in res.files}
    ra, dec = np.deg2rad(out["ra_deg"]), np.deg2rad(out["dec_deg"])
    out["boresight_icrf"] = np.stack([np.cos(dec) * np.cos(ra), np.cos(dec) * np.sin(ra), np.sin(dec)], axis=1)
    return out
