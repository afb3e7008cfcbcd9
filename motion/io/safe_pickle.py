"""A pickle reader that trusts nothing: what PBHC's joblib motion files need, and no more.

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
"""

from __future__ import annotations

import io
import math
import os
import pickle
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from motion.format import MotionValidationError

__all__ = ["SafeUnpickler", "UnsafePickleError", "safe_load_pickle"]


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
