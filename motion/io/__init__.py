"""Motion file formats: ``load_motion`` / ``save_motion`` dispatch on the file extension.

* ``.npz``: :class:`motion.format.RobotMotion`'s own format (no pickle).
* ``.pkl``: PBHC / joblib motion pickles, read with a restricted unpickler
  (:mod:`motion.io.pbhc`).
* ``.csv``: retargeted-LAFAN / BeyondMimic CSV rows (:mod:`motion.io.csv`).

A name that is not an existing path is looked up among the built-in motions,
``assets/motions/<name>.npz``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from motion.format import MotionValidationError, RobotMotion
from motion.io.csv import read_csv, write_csv
from motion.io.pbhc import UnsafePickleError, read_pbhc, read_pbhc_arrays, write_pbhc
from robot.config import assets_dir

__all__ = [
    "MotionNotFoundError",
    "MotionValidationError",
    "UnsafePickleError",
    "builtin_motions",
    "load_motion",
    "save_motion",
    "read_csv",
    "write_csv",
    "read_pbhc",
    "read_pbhc_arrays",
    "write_pbhc",
]

SUFFIXES = (".npz", ".pkl", ".csv")


class MotionNotFoundError(FileNotFoundError):
    """Neither an existing file nor a built-in motion name."""


def builtin_motions() -> list[str]:
    """Names of the motions shipped in ``assets/motions/`` (without ``.npz``)."""
    folder = assets_dir() / "motions"
    return sorted(p.stem for p in folder.glob("*.npz")) if folder.is_dir() else []


def _builtin_path(name: str) -> Path:
    return assets_dir() / "motions" / f"{name.removesuffix('.npz')}.npz"


def load_motion(path_or_name: str | Path, **kwargs: Any) -> RobotMotion:
    """Load a motion file by extension, or a built-in motion by name.

    ``kwargs`` go to the reader: ``key=`` / ``clip_to_limits=`` for ``.pkl``, ``fps=`` /
    ``contact_mask=`` for ``.csv``.
    """
    path = Path(path_or_name)
    if not path.exists():
        text = str(path_or_name)
        is_name = "/" not in text and "\\" not in text and path.suffix.lower() in ("", ".npz")
        if is_name and _builtin_path(text).is_file():
            path = _builtin_path(text)
        else:
            available = ", ".join(builtin_motions()) or "(none installed)"
            what = "built-in motion" if is_name and not path.suffix else "motion file"
            raise MotionNotFoundError(f"{path_or_name}: no such {what}; built-in motions: {available}")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return RobotMotion.load(path)
    if suffix == ".pkl":
        return read_pbhc(path, **kwargs)
    if suffix == ".csv":
        return read_csv(path, **kwargs)
    raise MotionValidationError(
        f"{path}: unknown motion file extension {suffix!r}; expected one of {SUFFIXES}"
    )


def save_motion(motion: RobotMotion, path: str | Path, **kwargs: Any) -> Path:
    """Save by extension: ``.npz`` (RobotMotion.save), ``.pkl`` (PBHC), ``.csv`` (``dof=23|29``)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        if kwargs:
            raise TypeError(f"RobotMotion.save takes no options, got {sorted(kwargs)}")
        return motion.save(path)
    if suffix == ".pkl":
        return write_pbhc(motion, path, **kwargs)
    if suffix == ".csv":
        return write_csv(motion, path, **kwargs)
    raise MotionValidationError(
        f"{path}: unknown motion file extension {suffix!r}; expected one of {SUFFIXES}"
    )
