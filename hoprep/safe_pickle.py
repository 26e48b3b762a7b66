"""A restricted unpickler for the data pickles the toolkit reads (MANO models, ObMan meta files).

A pickle is a program: loading one with :func:`pickle.load` may call any importable function
(``os.system`` included). :func:`restricted_load` resolves only an allow-list of globals, the ones
that numpy arrays, numpy scalars, dtypes, scipy sparse matrices and plain containers need, plus
inert stand-ins for chumpy classes (the official MANO pickles hold chumpy objects, and chumpy
does not import on NumPy >= 1.24). Any other global raises :class:`UnsafePickleError` naming it.

Python-2 pickles are read with ``encoding="latin1"``, which is how numpy's own byte buffers
survive the str/bytes split.

Memory: a pickle can ask an allowed constructor for memory it does not carry
(``bytearray(300_000_000)``, ``list(range(10**9))``, an empty array reconstructed with a huge
shape). The allowed callables are wrapped so that no call allocates more than its arguments,
read from the file, hold: an integer size, a lazy ``range`` turned into a container, or a
numpy reconstruction with a non-empty shape is refused as :class:`UnsafePickleError`.
Shared references cost nothing in the file and everything later: a list holding one list
twice, sixty levels deep, is a few hundred bytes that ``np.asarray`` expands into 2**60
values. So what a load returns is measured before anyone converts it
(:func:`check_expansion`): every object reachable from it counted as often as it is
reached (an array by its size), and the nesting depth. More than the file's own size plus
:data:`MAX_SHARED_EXPANSION` values, containers nested deeper than :data:`MAX_DEPTH`, or a
container that holds itself, is refused as :class:`UnsafePickleError`: a few milliseconds
for the hostile file, a pass over the objects (not their values) for a real one.
"""

from __future__ import annotations

import codecs
import copyreg
import io
import os
import pickle
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import scipy.sparse

from hoprep.errors import InputError, UnsafePickleError

# Modules whose Python-2 names differ; pickle's fix_imports handles the builtins but not these.
_MODULE_ALIASES = {"__builtin__": "builtins", "copy_reg": "copyreg"}

_BUILTINS = {"set", "frozenset", "complex", "slice", "range", "bytearray", "object",
             "list", "dict", "tuple", "int", "float", "bool", "str", "bytes"}

# numpy moved numpy.core to numpy._core in 2.0; old pickles name the former, new ones the latter.
_NUMPY_CORE_GLOBALS = {("multiarray", "_reconstruct"), ("multiarray", "scalar"),
                       ("numeric", "_frombuffer")}

_SPARSE_CLASSES = {"csc_matrix", "csr_matrix", "coo_matrix", "lil_matrix", "dok_matrix",
                   "bsr_matrix", "dia_matrix", "csc_array", "csr_array", "coo_array"}


#: Values a load may return beyond the pickle's own size (a value in a pickle takes at least one
#: byte, so data without shared references never exceeds that size): 4M, 32 MB as float64.
#: What sharing adds in real files is far less (the MANO and ObMan files share no array).
MAX_SHARED_EXPANSION = 1 << 22
#: Deepest nesting of containers a load may return: real files nest 4 deep (a dict of chumpy
#: objects whose state holds arrays), numpy refuses more than 64 dimensions.
MAX_DEPTH = 32


class ChumpyStub:
    """Inert stand-in for any chumpy class: it only keeps the pickled state.

    ``chumpy_name`` is the ``module.Class`` the pickle asked for; ``state`` is the dict passed
    to ``__setstate__`` (for ``reordering.Select``: ``a``, ``idxs``, ``preferred_shape``; for
    ``ch.Ch``: ``x``).
    """

    chumpy_name = "chumpy.Ch"

    def __init__(self, *args: Any, **kwargs: Any):
        self.state: dict = {}
        self.args = args

    def __setstate__(self, state: Any) -> None:
        self.state = state if isinstance(state, dict) else {"state": state}

    def __repr__(self) -> str:
        return f"<{self.chumpy_name} stub, keys={sorted(self.state)}>"


_chumpy_stub_classes: dict[str, type] = {}


def chumpy_stub_class(module: str, name: str) -> type:
    """The (cached) :class:`ChumpyStub` subclass standing in for chumpy's ``module.name``."""
    full = f"{module}.{name}"
    if full not in _chumpy_stub_classes:
        _chumpy_stub_classes[full] = type(name, (ChumpyStub,), {"chumpy_name": full})
    return _chumpy_stub_classes[full]


def _latin1_encode(text: str, encoding: str = "utf-8", errors: str = "strict") -> bytes:
    """``_codecs.encode`` as Python 3 protocol-2 pickles use it for bytes; only text codecs."""
    if encoding.lower().replace("-", "").replace("_", "") not in ("latin1", "iso88591", "utf8", "ascii"):
        raise pickle.UnpicklingError(f"codec {encoding!r} is not allowed")
    return codecs.encode(text, encoding, errors)


def _numpy_global(module: str, name: str) -> Any:
    for prefix in ("numpy.core.", "numpy._core."):
        if module.startswith(prefix):
            sub = module[len(prefix):]
            if (sub, name) == ("multiarray", "_reconstruct"):
                return _reconstruct
            if (sub, name) in _NUMPY_CORE_GLOBALS:
                return _numpy_core(sub, name)
    if module == "numpy" and name in ("ndarray", "dtype"):
        return getattr(np, name)
    return None


def _refuse(what: str) -> UnsafePickleError:
    return UnsafePickleError(None, f"pickle asks {what}: memory the file does not carry "
                                   "(refused by the restricted unpickler)")


def _sizes_in(args: tuple) -> bool:
    """Whether ``args`` hold an integer (a size request) or a lazy range (bool excluded)."""
    return any((isinstance(a, int) and not isinstance(a, bool)) or isinstance(a, range) for a in args)


_CONTAINERS = {"set", "frozenset", "list", "dict", "tuple"}
_SIZED = {"bytes", "bytearray"}


def _guarded_builtin(name: str) -> Any:
    """The builtin ``name``, wrapped when a call of it could allocate beyond its arguments."""
    fn = getattr(__import__("builtins"), name)
    if name not in _CONTAINERS | _SIZED:
        return fn  # scalars, str, slice, range, object: sized by what they are given

    def call(*args: Any, **kwargs: Any) -> Any:
        if (name in _SIZED and _sizes_in(args)) or (name in _CONTAINERS and any(isinstance(a, range) for a in args)):
            raise _refuse(f"for {name}({', '.join(type(a).__name__ for a in args)})")
        return fn(*args, **kwargs)

    call.__name__ = call.__qualname__ = name
    call.__wrapped__ = fn  # type: ignore[attr-defined]
    return call


def _empty_size(shape: Any) -> bool:
    try:
        return int(np.prod(np.asarray(shape, dtype=np.int64))) == 0
    except (TypeError, ValueError, OverflowError):
        return False


def _reconstruct(subtype: Any, shape: Any, dtype: Any) -> Any:
    """numpy's ``_reconstruct``: pickled arrays start empty (shape (0,)) and get their data
    from the file in ``__setstate__``; a non-empty start would allocate uncarried memory."""
    if not _empty_size(shape):
        raise _refuse(f"for an array of shape {shape!r} before its data")
    return _numpy_core("multiarray", "_reconstruct")(subtype, shape, dtype)


def _copyreg_reconstructor(cls: Any, base: Any, state: Any) -> Any:
    if isinstance(state, (int, range)) and not isinstance(state, bool):
        raise _refuse(f"for {getattr(cls, '__name__', cls)}({type(state).__name__})")
    return copyreg._reconstructor(_unwrapped(cls), _unwrapped(base), state)


def _unwrapped(cls: Any) -> Any:
    """The builtin behind a :func:`_guarded_builtin` wrapper (a class argument of copyreg)."""
    return getattr(cls, "__wrapped__", cls)


def _copyreg_newobj(cls: Any, *args: Any) -> Any:
    cls = _unwrapped(cls)
    if isinstance(cls, type) and issubclass(cls, np.ndarray) and not (args and _empty_size(args[0])):
        raise _refuse(f"for a {cls.__name__} of shape {args[0] if args else '()'!r}")
    if _sizes_in(args) and isinstance(cls, type) and issubclass(cls, (bytes, bytearray, list, set,
                                                                        frozenset, dict, tuple)):
        raise _refuse(f"for {cls.__name__}.__new__ with a size")
    return copyreg.__newobj__(cls, *args)


def _numpy_core(sub: str, name: str) -> Any:
    core = getattr(np, "_core", None) or np.core
    return getattr(getattr(core, sub), name)


class RestrictedUnpickler(pickle.Unpickler):
    """An unpickler whose ``find_class`` only returns allow-listed globals."""

    def __init__(self, file: BinaryIO, source: str | Path | None = None):
        super().__init__(file, encoding="latin1")
        self._source = source

    def find_class(self, module: str, name: str) -> Any:
        module = _MODULE_ALIASES.get(module, module)
        if module == "builtins" and name in _BUILTINS:
            return _guarded_builtin(name)
        if module == "copyreg" and name == "_reconstructor":
            return _copyreg_reconstructor
        if module == "copyreg" and name == "__newobj__":
            return _copyreg_newobj
        if module == "_codecs" and name == "encode":
            return _latin1_encode
        if module == "collections" and name == "OrderedDict":
            from collections import OrderedDict
            return OrderedDict
        found = _numpy_global(module, name)
        if found is not None:
            return found
        # scipy.sparse.csc / scipy.sparse._csc / scipy.sparse: same classes, moved over versions.
        if (module == "scipy.sparse" or module.startswith("scipy.sparse.")) and name in _SPARSE_CLASSES:
            return getattr(scipy.sparse, name)
        if module == "chumpy" or module.startswith("chumpy."):
            return chumpy_stub_class(module, name)
        raise UnsafePickleError(self._source, f"pickle refers to the global {module}.{name}, "
                                              "which the restricted unpickler does not allow")


def restricted_load(file_or_path: str | os.PathLike | BinaryIO) -> Any:
    """Unpickle a data file, constructing only arrays, containers and chumpy stand-ins.

    Parameters
    ----------
    file_or_path : str, path-like or binary file object
        The pickle (Python 2 or 3, any protocol).

    Returns
    -------
    object
        The unpickled object (typically a dict of numpy arrays, scalars, strings, lists).

    Raises
    ------
    InputError
        The file is missing or is not a readable pickle (the message names the file).
    UnsafePickleError
        The pickle names a global outside the allow-list (the message names the global).
    """
    if isinstance(file_or_path, (str, os.PathLike)):
        path = Path(file_or_path)
        if not path.is_file():
            raise InputError(path, "file not found")
        try:
            f = open(path, "rb")
        except OSError as exc:  # e.g. no read permission
            raise InputError(path, f"cannot read file ({exc.strerror or exc})") from exc
        with f:
            return _load(f, path)
    source = getattr(file_or_path, "name", None)
    return _load(file_or_path, source if isinstance(source, (str, Path)) else None)


def _load(f: BinaryIO, source: str | Path | None) -> Any:
    start = _position(f)
    try:
        obj = RestrictedUnpickler(f, source).load()
    except UnsafePickleError as exc:
        if exc.path is None and source is not None:
            raise UnsafePickleError(source, exc.problem) from None
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError,
            IndexError, KeyError, ImportError, UnicodeDecodeError, RecursionError) as exc:
        raise InputError(source, f"not a readable pickle ({type(exc).__name__}: {exc})") from exc
    except OSError as exc:  # the device, a network share
        raise InputError(source, f"cannot read file ({exc.strerror or exc})") from exc
    end = _position(f)
    size = end - start if start is not None and end is not None else 0
    check_expansion(obj, size + MAX_SHARED_EXPANSION, source)
    return obj


def _position(f: BinaryIO) -> int | None:
    try:
        return f.tell()
    except (AttributeError, OSError, ValueError):
        return None


# Values that hold nothing else (counted as one).
_ATOMS = (type(None), bool, int, float, complex, str, bytes, bytearray, np.generic, np.dtype,
          range, slice, type)


_PLAIN = frozenset({type(None), bool, int, float, str, bytes})


def _children(obj: Any) -> Any:
    """What a returned object refers to, or None for an atom or a numeric array."""
    if isinstance(obj, dict):
        return [x for kv in obj.items() for x in kv]
    if isinstance(obj, (list, tuple, set, frozenset)):
        return obj
    if isinstance(obj, np.ndarray):
        return obj.ravel().tolist() if obj.dtype.hasobject else None
    if isinstance(obj, _ATOMS):
        return None
    return list(vars(obj).values()) if hasattr(obj, "__dict__") else []  # stubs, sparse matrices


def check_expansion(obj: Any, limit: int, source: str | Path | None = None) -> int:
    """The number of values ``obj`` expands to, every shared object counted as often as it is
    reached (an array by its size); raise when that exceeds ``limit``.

    Each object is visited once (its count is memoised), so a hostile graph costs its number
    of distinct objects, not its expansion.

    Raises
    ------
    UnsafePickleError
        More than ``limit`` values, containers nested deeper than :data:`MAX_DEPTH`, or a
        container that holds itself; the message names ``source``.
    """
    counts: dict[int, int] = {}
    on_path: set[int] = set()

    def atom_count(x: Any) -> int | None:
        kind = type(x)
        if kind in _PLAIN:
            return 1
        if (kind is list or kind is tuple) and set(map(type, x)) <= _PLAIN:
            return len(x) + 1  # a flat list of numbers (a vertex): counted without a visit
        if isinstance(x, _ATOMS):
            return 1
        if isinstance(x, np.ndarray) and not x.dtype.hasobject:
            return max(int(x.size), 1)
        return counts.get(id(x))

    first = atom_count(obj)
    if first is not None:
        return _within(first, limit, source)
    stack = [(obj, iter(_children(obj) or ()), 1)]
    on_path.add(id(obj))
    while stack:
        node, kids, total = stack[-1]
        for kid in kids:
            n = atom_count(kid)
            if n is None:
                if id(kid) in on_path:
                    raise UnsafePickleError(source, f"pickle holds a {type(kid).__name__} that "
                                                    "contains itself (refused by the restricted "
                                                    "unpickler)")
                if len(stack) >= MAX_DEPTH:
                    raise UnsafePickleError(source, f"pickle nests containers more than "
                                                    f"{MAX_DEPTH} deep (refused by the restricted "
                                                    "unpickler)")
                stack[-1] = (node, kids, total)
                stack.append((kid, iter(_children(kid) or ()), 1))
                on_path.add(id(kid))
                break
            total = _within(total + n, limit, source)
        else:
            stack.pop()
            on_path.discard(id(node))
            counts[id(node)] = total
            if stack:
                parent, pkids, ptotal = stack[-1]
                stack[-1] = (parent, pkids, _within(ptotal + total, limit, source))
    return counts[id(obj)]


def _within(n: int, limit: int, source: str | Path | None) -> int:
    if n > limit:
        raise UnsafePickleError(source, f"pickle expands to more than {limit:,} values (shared "
                                        "references repeat one object; an array counts its "
                                        "size): memory the file does not carry (refused by the "
                                        "restricted unpickler)")
    return n


def restricted_loads(data: bytes) -> Any:
    """:func:`restricted_load` for a pickle held in memory."""
    return _load(io.BytesIO(data), None)
