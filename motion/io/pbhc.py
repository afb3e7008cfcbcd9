"""PBHC motion pickles (``.pkl``) without joblib and without trusting the pickle.

A PBHC motion file is a joblib pickle of ``{motion_name: dict}``; each dict holds
``root_trans_offset (N, 3)`` world root position, ``root_rot (N, 4)`` root orientation
**xyzw**, ``dof (N, 23)`` joint angles in the config's order, ``pose_aa (N, 27, 3)``,
``smpl_joints (N, 27, 3)``, ``contact_mask (N, 2)`` and ``fps``.

joblib stores each array as a ``joblib.numpy_pickle.NumpyArrayWrapper`` object
(GLOBAL + NEWOBJ + BUILD with a state dict) and writes the raw array bytes straight into
the file right after that BUILD opcode, outside the pickle frames. This module reads
those files with :class:`SafeUnpickler`, a subclass of the pure-Python
``pickle._Unpickler`` that

* resolves only an allow-list of globals (numpy arrays, dtypes and scalars, and the
  joblib wrapper, which maps to an inert placeholder); anything else -- ``os.system``,
  ``builtins.eval``, any ``__reduce__`` payload -- raises :class:`UnsafePickleError`
  before it is called;
* only calls the allow-listed constructors (REDUCE) and only instantiates the
  placeholder (NEWOBJ), and only runs BUILD on arrays, dtypes and the placeholder;
* refuses object dtypes (they would smuggle pickled Python objects into arrays);
* after building a wrapper, reads the array bytes from the file (optional 1-byte
  alignment padding length + padding, then ``count * itemsize`` bytes; order ``'F'``
  means the shape is reversed, then transposed) and replaces the wrapper on the stack.

:func:`write_pbhc` writes a plain protocol-4 pickle of ndarrays in the same layout, which
this reader (and ``joblib.load``) read back.
"""

from __future__ import annotations

import io
import math
import os
import pickle
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from motion.format import QUAT_NORM_TOL, MotionValidationError, RobotMotion
from robot import rotations
from robot.config import load_robot_config

__all__ = [
    "UnsafePickleError",
    "SafeUnpickler",
    "safe_load_pickle",
    "read_pbhc_arrays",
    "read_pbhc",
    "write_pbhc",
    "pose_aa_from_motion",
]

PBHC_FPS_DEFAULT = 30
NUM_AUGMENT_JOINTS = 3  # PBHC's pose_aa: root + 23 joints + 3 extended links (zero rotation)


class UnsafePickleError(MotionValidationError):
    """A pickle that asks for something outside the allow-list (a global, a call, a dtype)."""


class _JoblibArrayWrapper:
    """Inert stand-in for ``joblib.numpy_pickle.NumpyArrayWrapper``; never escapes the loader."""

    __slots__ = ()


def _np_attr(*candidates: str) -> Any:
    """First of ``module:attr`` names that exists (numpy 1.x ``core`` vs 2.x ``_core``)."""
    import importlib

    for cand in candidates:
        module_name, attr = cand.split(":")
        try:
            return getattr(importlib.import_module(module_name), attr)
        except (ImportError, AttributeError):
            continue
    raise ImportError(f"none of {candidates} found in this numpy")


_np_reconstruct = _np_attr("numpy._core.multiarray:_reconstruct", "numpy.core.multiarray:_reconstruct")
_np_scalar = _np_attr("numpy._core.multiarray:scalar", "numpy.core.multiarray:scalar")


class _Refused(Exception):
    """Internal: raised inside the loader, turned into UnsafePickleError naming the file."""


def _check_dtype(dt: Any) -> np.dtype:
    if not isinstance(dt, np.dtype):
        raise _Refused(f"expected a numpy dtype, got {type(dt).__name__}")
    if dt.hasobject:
        raise _Refused(f"object dtype {dt!r} refused (it would unpickle arbitrary Python objects)")
    return dt


def _safe_dtype(obj: Any, align: bool = False, copy: bool = False) -> np.dtype:
    if not isinstance(obj, str):
        raise _Refused(f"numpy.dtype built from {type(obj).__name__} refused (only type strings)")
    return _check_dtype(np.dtype(obj, align, copy))


def _safe_reconstruct(subtype: Any, shape: Any, typecode: Any) -> np.ndarray:
    if subtype is not np.ndarray:
        raise _Refused(f"array subclass {subtype!r} refused (only numpy.ndarray)")
    return _np_reconstruct(np.ndarray, shape, typecode)


def _safe_scalar(dtype: Any, data: Any = None) -> Any:
    _check_dtype(dtype)
    if not isinstance(data, bytes):
        raise _Refused("numpy scalar without raw bytes refused")
    return _np_scalar(dtype, data)


def _safe_frombuffer(buf: Any, dtype: Any, shape: Any, order: Any) -> np.ndarray:
    _check_dtype(dtype)
    if not isinstance(buf, (bytes, bytearray)) or order not in ("C", "F"):
        raise _Refused("numpy _frombuffer with an unexpected buffer or order refused")
    return np.frombuffer(bytearray(buf), dtype=dtype).reshape(shape, order=order)


# module.name -> the object the pickle gets instead. Callables here are the only ones
# REDUCE may call.
_ALLOWED_GLOBALS: dict[tuple[str, str], Any] = {
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): _safe_dtype,
    ("numpy.core.multiarray", "_reconstruct"): _safe_reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _safe_reconstruct,
    ("numpy.core.multiarray", "scalar"): _safe_scalar,
    ("numpy._core.multiarray", "scalar"): _safe_scalar,
    ("numpy.core.numeric", "_frombuffer"): _safe_frombuffer,
    ("numpy._core.numeric", "_frombuffer"): _safe_frombuffer,
    ("joblib.numpy_pickle", "NumpyArrayWrapper"): _JoblibArrayWrapper,
}
_CALLABLE = frozenset({_safe_dtype, _safe_reconstruct, _safe_scalar, _safe_frombuffer})


class _Truncated(Exception):
    pass


class SafeUnpickler(pickle._Unpickler):
    """Restricted pure-Python unpickler for numpy/joblib pickles (see the module docstring)."""

    dispatch = dict(pickle._Unpickler.dispatch)

    def __init__(self, file: BinaryIO, source: str = "<pickle>"):
        self._source = source
        self._raw = file
        try:
            self._size: int | None = os.fstat(file.fileno()).st_size
        except (AttributeError, OSError, io.UnsupportedOperation):
            self._size = None
        super().__init__(file)
        # Every read the pickle machinery does must be complete: a short read is truncation.
        self._file_read = self._read_exact

    def _read_exact(self, n: int) -> bytes:
        if n < 0:
            raise _Refused("negative read length")
        if self._size is not None and n > self._size - self._raw.tell():
            raise _Truncated(f"needs {n} more bytes at offset {self._raw.tell()}, file has {self._size}")
        data = self._raw.read(n)
        if len(data) < n:
            raise _Truncated(f"needs {n} bytes at offset {self._raw.tell() - len(data)}, got {len(data)}")
        return data

    def find_class(self, module: str, name: str) -> Any:
        try:
            return _ALLOWED_GLOBALS[(module, name)]
        except KeyError:
            raise _Refused(f"global '{module}.{name}' is not allowed") from None

    # --- opcodes that could run code: only allow-listed targets --------------------------
    def _load_reduce(self) -> None:
        stack = self.stack
        args = stack.pop()
        func = stack[-1]
        if func not in _CALLABLE or not isinstance(args, tuple):
            raise _Refused(f"call of {_describe(func)} is not allowed")
        stack[-1] = func(*args)

    dispatch[pickle.REDUCE[0]] = _load_reduce

    def _load_newobj(self) -> None:
        args = self.stack.pop()
        cls = self.stack.pop()
        if cls is not _JoblibArrayWrapper:
            raise _Refused(f"instantiation of {_describe(cls)} is not allowed")
        self.append(_JoblibArrayWrapper())
        del args

    dispatch[pickle.NEWOBJ[0]] = _load_newobj

    def _load_newobj_ex(self) -> None:
        kwargs = self.stack.pop()
        args = self.stack.pop()
        cls = self.stack.pop()
        if cls is not _JoblibArrayWrapper:
            raise _Refused(f"instantiation of {_describe(cls)} is not allowed")
        self.append(_JoblibArrayWrapper())
        del args, kwargs

    dispatch[pickle.NEWOBJ_EX[0]] = _load_newobj_ex

    def _load_build(self) -> None:
        stack = self.stack
        state = stack.pop()
        inst = stack[-1]
        if type(inst) is _JoblibArrayWrapper:
            stack[-1] = self._read_wrapped_array(state)
        elif type(inst) is np.ndarray:
            if isinstance(state, tuple):
                for item in state:
                    if isinstance(item, np.dtype):
                        _check_dtype(item)
            inst.__setstate__(state)
            _check_dtype(inst.dtype)
        elif isinstance(inst, np.dtype):
            inst.__setstate__(state)
            _check_dtype(inst)
        else:
            raise _Refused(f"BUILD (setstate) on {_describe(inst)} is not allowed")

    dispatch[pickle.BUILD[0]] = _load_build

    def _load_refused_instantiation(self) -> None:
        raise _Refused("protocol 0/1 object instantiation (INST/OBJ) is not allowed")

    dispatch[pickle.INST[0]] = _load_refused_instantiation
    dispatch[pickle.OBJ[0]] = _load_refused_instantiation

    def persistent_load(self, pid: Any) -> Any:
        raise _Refused("persistent ids are not allowed")

    # --- joblib array payload ------------------------------------------------------------
    def _read_wrapped_array(self, state: Any) -> np.ndarray:
        if not isinstance(state, dict):
            raise _Refused("joblib array wrapper without a state dict")
        if state.get("subclass", np.ndarray) is not np.ndarray:
            raise _Refused(f"joblib array of subclass {_describe(state.get('subclass'))} refused")
        dtype = _check_dtype(state.get("dtype"))
        shape = state.get("shape")
        if not isinstance(shape, tuple) or not all(type(s) is int and s >= 0 for s in shape):
            raise _Refused(f"joblib array with a bad shape {shape!r}")
        order = state.get("order", "C")
        if order not in ("C", "F"):
            raise _Refused(f"joblib array with a bad order {order!r}")
        # The payload sits in the file right after the frame holding this BUILD.
        frame = self._unframer.current_frame
        if frame is not None and frame.tell() != len(frame.getbuffer()):
            raise _Refused("joblib array data expected at a frame boundary")
        if "numpy_array_alignment_bytes" in state:
            padding = self._read_exact(1)[0]
            self._read_exact(padding)
        nbytes = math.prod(shape) * dtype.itemsize
        buf = bytearray(self._read_exact(nbytes))
        array = np.frombuffer(buf, dtype=dtype)
        if order == "F":
            return array.reshape(shape[::-1]).transpose()
        return array.reshape(shape)


def _describe(obj: Any) -> str:
    if isinstance(obj, type):
        return f"'{obj.__module__}.{obj.__qualname__}'"
    if callable(obj) and hasattr(obj, "__qualname__"):
        return f"'{getattr(obj, '__module__', '?')}.{obj.__qualname__}'"
    return f"a {type(obj).__name__} object"


def safe_load_pickle(path: str | Path) -> Any:
    """Unpickle ``path`` with :class:`SafeUnpickler`; errors name the file."""
    path = Path(path)
    with open(path, "rb") as f:
        try:
            return SafeUnpickler(f, str(path)).load()
        except _Refused as exc:
            raise UnsafePickleError(f"{path}: unsafe pickle refused: {exc}") from None
        except (_Truncated, EOFError) as exc:
            detail = f" ({exc})" if str(exc) else ""
            raise MotionValidationError(f"{path}: file is truncated{detail}") from None
        except KeyError as exc:  # the dispatch table or the memo has no such entry
            raise MotionValidationError(
                f"{path}: not a readable pickle (corrupt: unknown opcode or memo key {exc})"
            ) from None
        except Exception as exc:  # bad array states, ...
            raise MotionValidationError(
                f"{path}: not a readable pickle ({type(exc).__name__}: {exc})"
            ) from None


# ------------------------------------------------------------------------------------------
# PBHC layout
# ------------------------------------------------------------------------------------------


def _plain_value(value: Any) -> np.ndarray | float | Any:
    if isinstance(value, np.ndarray):
        return value
    if isinstance(value, (bool, np.bool_)):
        return value
    if isinstance(value, (int, float, np.integer, np.floating)):
        return float(value)
    return value


def read_pbhc_arrays(path: str | Path) -> dict[str, dict[str, np.ndarray | float]]:
    """All motions of a PBHC pickle: ``{motion_name: {field: array or float}}``.

    Arrays keep their stored dtype (PBHC stores float32); numbers (``fps``) become floats.
    Use this for fields :func:`read_pbhc` does not carry (``smpl_joints``, ``pose_aa``).
    """
    path = Path(path)
    data = safe_load_pickle(path)
    if not isinstance(data, dict) or not data:
        raise MotionValidationError(
            f"{path}: expected a non-empty dict {{motion_name: dict}}, got {type(data).__name__}"
            + (" (empty)" if isinstance(data, dict) else "")
        )
    out: dict[str, dict[str, np.ndarray | float]] = {}
    for name, fields in data.items():
        if not isinstance(name, str) or not isinstance(fields, dict):
            raise MotionValidationError(
                f"{path}: entry {name!r} must map a motion name to a dict of arrays, "
                f"got {type(fields).__name__}"
            )
        out[name] = {str(k): _plain_value(v) for k, v in fields.items()}
    return out


_FIELD_TO_PBHC = {"root_pos": "root_trans_offset", "root_quat": "root_rot (xyzw)", "dof_pos": "dof"}


def read_pbhc(path: str | Path, key: str | None = None, *, clip_to_limits: bool = False) -> RobotMotion:
    """One motion of a PBHC pickle as a validated :class:`RobotMotion`.

    ``key`` picks the motion when the file holds several (default: the first). The root
    quaternion is converted xyzw -> wxyz and renormalised when its norm is within
    ``QUAT_NORM_TOL`` of 1 (otherwise validation reports the frame). Joint angles are kept
    as stored; validation admits ``JOINT_LIMIT_TOL`` beyond the URDF limits. With
    ``clip_to_limits=True`` they are clipped to the limits and the largest clip is recorded
    in ``meta['clipped_max_rad']``. A missing ``contact_mask`` becomes zeros
    (``meta['contact_mask'] = 'missing'``). ``meta['pbhc_key']`` holds the motion's key.
    """
    path = Path(path)
    motions = read_pbhc_arrays(path)
    if key is None:
        key = next(iter(motions))
    elif key not in motions:
        raise MotionValidationError(f"{path}: no motion {key!r}; the file holds {list(motions)}")
    fields = motions[key]
    src = f"{path} [{key}]"
    cfg = load_robot_config()

    def fail(name: str, message: str) -> None:
        raise MotionValidationError(f"{src}: field '{name}' {message}")

    for name in ("root_trans_offset", "root_rot", "dof", "fps"):
        if name not in fields:
            fail(name, f"is missing (fields present: {sorted(fields)})")
    fps = fields["fps"]
    if not isinstance(fps, float):
        fail("fps", f"must be a number, got {type(fps).__name__}")
    arrays: dict[str, np.ndarray] = {}
    n = None
    widths = {"root_trans_offset": 3, "root_rot": 4, "dof": cfg.num_dof, "contact_mask": 2}
    for name, width in widths.items():
        if name not in fields:
            continue
        value = fields[name]
        if not isinstance(value, np.ndarray) or value.dtype.kind not in "fiub":
            fail(name, f"must be a numeric array, got {type(value).__name__}")
        if value.ndim != 2 or value.shape[1] != width:
            fail(name, f"must have shape (N, {width}), got {value.shape}")
        if n is None:
            n = value.shape[0]
        elif value.shape[0] != n:
            fail(name, f"has {value.shape[0]} frames, root_trans_offset has {n}")
        arrays[name] = value.astype(np.float64)

    meta: dict[str, Any] = {"source_format": "pbhc", "pbhc_key": key}
    quat = rotations.xyzw_to_wxyz(arrays["root_rot"])
    norm = np.linalg.norm(quat, axis=1, keepdims=True)
    if np.all(np.abs(norm - 1.0) <= QUAT_NORM_TOL):
        quat = quat / norm
    dof = arrays["dof"]
    if clip_to_limits:
        clipped = np.clip(dof, cfg.dof_lower, cfg.dof_upper)
        meta["clipped_max_rad"] = float(np.max(np.abs(clipped - dof), initial=0.0))
        dof = clipped
    if "contact_mask" in arrays:
        contact = arrays["contact_mask"]
    else:
        contact = np.zeros((len(dof), 2))
        meta["contact_mask"] = "missing"
    motion = RobotMotion(
        fps=fps,
        root_pos=arrays["root_trans_offset"],
        root_quat=quat,
        dof_pos=dof,
        contact_mask=contact,
        joint_names=cfg.joint_names,
        name=path.stem if len(motions) == 1 else Path(key).name,
        meta=meta,
    )
    try:
        return motion.validate(src)
    except MotionValidationError as exc:
        msg = str(exc)
        for ours, theirs in _FIELD_TO_PBHC.items():
            msg = msg.replace(f"field '{ours}'", f"field '{ours}' (PBHC '{theirs}')")
        raise MotionValidationError(msg) from None


def _joint_axes() -> np.ndarray:
    """(23, 3) joint axes from the URDF, in config order."""
    cfg = load_robot_config()
    root = ET.parse(cfg.urdf_path).getroot()
    axes = {}
    for joint in root.findall("joint"):
        axis = joint.find("axis")
        if axis is not None:
            axes[joint.get("name")] = [float(v) for v in axis.get("xyz").split()]
    return np.array([axes[name] for name in cfg.joint_names], dtype=float)


def pose_aa_from_motion(motion: RobotMotion) -> np.ndarray:
    """PBHC's ``pose_aa`` (T, 27, 3): root rotation vector, joint axis * angle, 3 zero links."""
    root = rotations.log(motion.root_quat)[:, None, :]
    joints = motion.dof_pos[:, :, None] * _joint_axes()[None]
    extra = np.zeros((motion.num_frames, NUM_AUGMENT_JOINTS, 3))
    return np.concatenate([root, joints, extra], axis=1)


def write_pbhc(
    motion: RobotMotion,
    path: str | Path,
    key: str | None = None,
    *,
    extra: dict[str, np.ndarray] | None = None,
) -> Path:
    """Write ``motion`` as a PBHC pickle ``{key: {...}}`` (plain protocol-4 pickle of ndarrays).

    Fields: ``root_trans_offset``, ``root_rot`` (xyzw), ``dof``, ``contact_mask``,
    ``pose_aa`` (derived, see :func:`pose_aa_from_motion`) as float64, and ``fps`` (an int
    when integral, as in PBHC's files). ``extra`` adds arrays such as ``smpl_joints``.
    ``key`` defaults to ``motion.meta['pbhc_key']`` or ``motion.name``.
    """
    path = Path(path)
    motion.validate(str(path))
    if key is None:
        key = str(motion.meta.get("pbhc_key", motion.name))
    fps: int | float = int(motion.fps) if float(motion.fps).is_integer() else float(motion.fps)
    fields: dict[str, Any] = {
        "root_trans_offset": np.ascontiguousarray(motion.root_pos, dtype=np.float64),
        "pose_aa": pose_aa_from_motion(motion),
        "dof": np.ascontiguousarray(motion.dof_pos, dtype=np.float64),
        "root_rot": np.ascontiguousarray(rotations.wxyz_to_xyzw(motion.root_quat), dtype=np.float64),
        "contact_mask": np.ascontiguousarray(motion.contact_mask, dtype=np.float64),
    }
    for name, value in (extra or {}).items():
        value = np.asarray(value)
        if value.dtype.hasobject:
            raise MotionValidationError(f"{path}: extra field '{name}' has an object dtype")
        fields[name] = value
    fields["fps"] = fps
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        pickle.dump({key: fields}, f, protocol=4)
    return path
