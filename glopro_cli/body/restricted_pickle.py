"""A restricted unpickler for the pickles this project must read but not trust: official SMPL
model files (Python 2 pickles of chumpy arrays and a scipy sparse matrix) and 3DPW sequence files.

Only numpy array reconstruction is allowed as a callable. Classes from ``chumpy`` become
:class:`ChumpyStub` (their pickled state is a dict whose ``x`` holds the array) and scipy sparse
matrices become :class:`SparseStub`; every other global is refused, so a pickle that tries to run
code (``os.system``, ``builtins.eval`` ...) fails before anything is called.
"""

from __future__ import annotations

import io
import pickle
from typing import Any

import numpy as np


class RefusedPickle(pickle.UnpicklingError):
    """The pickle asked for a global this reader does not allow."""


class ChumpyStub:
    """Stands in for a ``chumpy.Ch`` array; keeps only the numeric value ``x``."""

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, dict) or "x" not in state:
            raise RefusedPickle("a chumpy object without an array value 'x'")
        self.x = state["x"]


class SparseStub:
    """Stands in for a scipy.sparse matrix; rebuilt from its arrays by :func:`_plain`."""

    fmt = "csc"

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, dict):
            raise RefusedPickle("a sparse matrix with an unexpected state")
        self.state = state


def _sparse_class(fmt: str):
    class _Sparse(SparseStub):
        pass

    _Sparse.fmt = fmt
    _Sparse.__name__ = f"SparseStub_{fmt}"
    return _Sparse


_SPARSE_FORMATS = {"csc_matrix": "csc", "csr_matrix": "csr", "coo_matrix": "coo"}
_SPARSE_CLASSES = {name: _sparse_class(fmt) for name, fmt in _SPARSE_FORMATS.items()}
_ALLOWED_CLASSES = (ChumpyStub, *_SPARSE_CLASSES.values())


def _numpy_reconstruct(cls, shape, dtype):
    if cls is not np.ndarray:
        raise RefusedPickle("array reconstruction of a class other than numpy.ndarray")
    return np.ndarray.__new__(np.ndarray, shape, dtype)


def _numpy_scalar(dtype, data=None):
    if not isinstance(dtype, np.dtype):
        raise RefusedPickle("numpy scalar with a non-dtype")
    return np.frombuffer(data if isinstance(data, bytes) else bytes(data, "latin-1"), dtype=dtype)[0]


def _reconstructor(cls, base, state):
    # copyreg._reconstructor(cls, object, None): protocol 0/1 object creation
    if cls not in _ALLOWED_CLASSES or base is not object or state is not None:
        raise RefusedPickle("object reconstruction of a disallowed class")
    return cls.__new__(cls)


def _newobj(cls, *args):
    if cls not in _ALLOWED_CLASSES:
        raise RefusedPickle("object creation of a disallowed class")
    return cls.__new__(cls)


def _codecs_encode(text, encoding="utf-8"):
    # Python 3 writes bytes into protocol-2 pickles as _codecs.encode(str, "latin1")
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise RefusedPickle("_codecs.encode other than str -> latin1 bytes")
    return text.encode("latin1")


def _dtype(*args):
    return np.dtype(*args)


_ALLOWED_GLOBALS = {
    ("numpy.core.multiarray", "_reconstruct"): _numpy_reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _numpy_reconstruct,
    ("numpy.core.multiarray", "scalar"): _numpy_scalar,
    ("numpy._core.multiarray", "scalar"): _numpy_scalar,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): _dtype,
    ("copy_reg", "_reconstructor"): _reconstructor,
    ("copyreg", "_reconstructor"): _reconstructor,
    ("copyreg", "__newobj__"): _newobj,
    ("_codecs", "encode"): _codecs_encode,
    ("__builtin__", "object"): object,
    ("builtins", "object"): object,
}


class RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str):
        if (module, name) in _ALLOWED_GLOBALS:
            return _ALLOWED_GLOBALS[(module, name)]
        if module == "chumpy" or module.startswith("chumpy."):
            return ChumpyStub
        if module.startswith("scipy.sparse") and name in _SPARSE_CLASSES:
            return _SPARSE_CLASSES[name]
        raise RefusedPickle(f"refused to load global '{module}.{name}'")


def _plain(obj: Any) -> Any:
    """Replace stubs by numpy arrays / scipy matrices, recursively through dicts and lists."""
    if isinstance(obj, ChumpyStub):
        return np.asarray(_plain(obj.x))
    if isinstance(obj, SparseStub):
        import scipy.sparse as sp

        s = obj.state
        shape = tuple(s.get("_shape") or s.get("shape"))
        if obj.fmt == "coo":
            return sp.coo_matrix((s["data"], (s["row"], s["col"])), shape=shape)
        ctor = sp.csc_matrix if obj.fmt == "csc" else sp.csr_matrix
        return ctor((s["data"], s["indices"], s["indptr"]), shape=shape)
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_plain(v) for v in obj)
    return obj


def load_restricted(data: bytes) -> Any:
    """Unpickle ``data`` (latin-1 for Python 2 pickles) allowing only arrays and the stubs."""
    return _plain(RestrictedUnpickler(io.BytesIO(data), encoding="latin1").load())
