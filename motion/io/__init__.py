"""Motion file formats: ``load_motion`` / ``save_motion`` dispatch on the file extension.

* ``.npz``: :class:`motion.format.RobotMotion`'s own format (no pickle), or BeyondMimic's
  motion npz (:mod:`motion.io.beyondmimic`; told apart by its ``joint_pos`` and
  ``body_pos_w`` arrays).
* ``.pkl``: PBHC / joblib motion pickles (:mod:`motion.io.pbhc`) or GMR's retargeted
  robot-motion pickle (:mod:`motion.io.gmr`; a flat dict with ``root_pos``,
  ``root_rot`` and ``dof_pos``), both read with a restricted unpickler.
* ``.csv``: retargeted-LAFAN / BeyondMimic CSV rows (:mod:`motion.io.csv`).

``save_motion(..., format=)`` writes any of them: ``npz``, ``pbhc``, ``csv``, ``gmr``,
``beyondmimic`` (default: by extension, ``.pkl`` meaning PBHC).

A name that is not an existing path is looked up among the built-in motions,
``assets/motions/<name>.npz``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from motion.format import MotionValidationError, RobotMotion, read_npz
from motion.io.beyondmimic import is_beyondmimic, read_beyondmimic, write_beyondmimic
from motion.io.csv import read_csv, write_csv
from motion.io.gmr import is_gmr, read_gmr, write_gmr
from motion.io.pbhc import UnsafePickleError, read_pbhc, read_pbhc_arrays, write_pbhc
from motion.io.safe_pickle import safe_load_pickle
from robot.config import assets_dir

__all__ = [
    "MotionNotFoundError",
    "MotionValidationError",
    "UnsafePickleError",
    "builtin_motions",
    "load_motion",
    "save_motion",
    "read_beyondmimic",
    "read_csv",
    "read_gmr",
    "write_beyondmimic",
    "write_csv",
    "write_gmr",
    "read_pbhc",
    "read_pbhc_arrays",
    "write_pbhc",
]

SUFFIXES = (".npz", ".pkl", ".csv")
FORMATS = {"npz": ".npz", "pbhc": ".pkl", "csv": ".csv", "gmr": ".pkl", "beyondmimic": ".npz"}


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

    ``kwargs`` go to the reader: ``key=`` / ``clip_to_limits=`` for PBHC ``.pkl``, ``fps=``
    / ``contact_mask=`` for ``.csv``, ``order=`` for a BeyondMimic ``.npz``.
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
        arrays = read_npz(path, "motion")
        if is_beyondmimic(arrays):
            return read_beyondmimic(path, arrays, **kwargs)
        return RobotMotion.load(path, arrays)
    if suffix == ".pkl":
        data = safe_load_pickle(path)
        if is_gmr(data):
            return read_gmr(path, data)
        return read_pbhc(path, data=data, **kwargs)
    if suffix == ".csv":
        return read_csv(path, **kwargs)
    raise MotionValidationError(
        f"{path}: unknown motion file extension {suffix!r}; expected one of {SUFFIXES}"
    )


def save_motion(motion: RobotMotion, path: str | Path, format: str | None = None, **kwargs: Any) -> Path:
    """Save in ``format`` (``FORMATS``), by default by extension: ``.npz`` (RobotMotion.save),
    ``.pkl`` (PBHC), ``.csv``. ``kwargs`` go to the writer: ``dof=23|29`` for csv and gmr,
    ``order=mjlab|isaac`` for beyondmimic, ``key=`` for pbhc."""
    path = Path(path)
    if format is not None:
        if format not in FORMATS:
            raise ValueError(f"unknown motion format {format!r}; known: {', '.join(FORMATS)}")
        if format == "gmr":
            return write_gmr(motion, path, **kwargs)
        if format == "beyondmimic":
            return write_beyondmimic(motion, path, **kwargs)
        suffix = FORMATS[format]
    else:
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
