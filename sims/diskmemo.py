"""Results of pure, expensive set-up computations kept on disk across processes and runs.

A run's processes each compute the same set-up values (the X-Cell trims: 13 solves for an
autopilot's trim table, one per vehicle's initial trim) and importing the solver alone
(``scipy.optimize``) takes 0.15–0.3 s of every process's start. :func:`disk_memo` keeps a
function's result in a file named by a hash of its arguments *and* of the source files and
library versions that decide it, so that a result is reused only where the same code computes
it; the file holds the pickled result, so a result read back is the same bits as the result
computed. A missing, unreadable or stale file is recomputed and rewritten (atomically: a
temporary file renamed over it, so processes that race write whole files). ``BARLIFT_MEMO=0``
turns it off; ``BARLIFT_CACHE_DIR`` (default ``$XDG_CACHE_HOME/barlift`` or
``~/.cache/barlift``) is where the files go; like numba's cache they are pickles, so that
directory is trusted as code is.

A library (``joblib.Memory``) does this too, but its import costs a good part of what it saves
here, and it keys by the function's own source only, not by the model code it calls.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import sys
import tempfile
from pathlib import Path

import msgspec
import numpy as np


def _canonical(obj):
    """msgpack's missing types, in a form that depends only on the value: an array as its dtype,
    shape and C-order bytes; a numpy scalar as the Python number."""
    if isinstance(obj, np.ndarray):
        return ["ndarray", obj.dtype.str, list(obj.shape), np.ascontiguousarray(obj).tobytes()]
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"no canonical form for {type(obj).__name__}")


#: the key of a call: its arguments' values, whatever objects hold them (a dict read back from a
#: file and the dict computed give the same bytes; dict keys sorted)
_KEY = msgspec.msgpack.Encoder(enc_hook=_canonical, order="deterministic")


def cache_dir() -> Path:
    """Where memoised results go (module docstring)."""
    d = os.environ.get("BARLIFT_CACHE_DIR")
    if d:
        return Path(d)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "barlift"


def fingerprint(*files: str | Path, modules: tuple[str, ...] = ()) -> bytes:
    """A hash of the bytes of ``files`` and of the versions of ``modules`` (imported ones)."""
    h = hashlib.sha256()
    for f in files:
        h.update(Path(f).read_bytes())
    for m in modules:
        mod = sys.modules.get(m)
        h.update(f"{m}={getattr(mod, '__version__', '?')};".encode())
    h.update(f"python={sys.version_info[:2]}".encode())
    return h.digest()


_warned: set[str] = set()


def _keep(name: str, path: Path, out) -> None:
    """Write ``out`` to ``path`` whole or not at all; a failure is reported once per ``name``."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{name}-")
        with os.fdopen(fd, "wb") as fh:
            pickle.dump(out, fh, protocol=4)
        os.replace(tmp, path)
        tmp = None
    except Exception as e:  # noqa: BLE001 - a cache that cannot be written only costs time
        if name not in _warned:
            _warned.add(name)
            print(f"barlift: cannot keep {name} results in {path.parent} ({type(e).__name__}: {e}); "
                  "computing them each time", file=sys.stderr)
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def disk_memo(name: str, code: tuple[str | Path, ...], modules: tuple[str, ...] = ("numpy", "scipy"),
              errors: tuple[type[BaseException], ...] = ()):
    """Decorator: memoise ``f(*args, **kwargs)`` on disk (module docstring).

    ``name``: the files' prefix; ``code``: the source files whose text decides the result (their
    hash is part of every key: edit one and every result is recomputed); ``modules``: libraries
    whose versions are part of the key. The key hashes the arguments' values (msgpack, dict keys
    sorted, arrays by dtype, shape and bytes: equal values, equal key, whichever objects hold
    them); the result must pickle. An exception of a type in ``errors`` (the function's own
    verdict on its arguments, e.g. a solve that does not converge) is kept too and raised again,
    of the same type with the same arguments; any other is raised as it is, not kept."""

    def deco(f):
        fp: list[bytes] = []

        @functools.wraps(f)
        def memo(*args, **kwargs):
            if os.environ.get("BARLIFT_MEMO", "1") == "0":
                return f(*args, **kwargs)
            if not fp:
                fp.append(fingerprint(*code, modules=modules))
            try:
                key = hashlib.sha256(fp[0] + _KEY.encode([args, kwargs])).hexdigest()
            except Exception:  # noqa: BLE001 - an argument with no canonical form: no memo
                return f(*args, **kwargs)
            path = cache_dir() / f"{name}-{key[:40]}.pkl"
            try:
                with open(path, "rb") as fh:
                    kind, out = pickle.load(fh)
            except Exception:  # noqa: BLE001 - missing, partial or from another version: recompute
                pass
            else:
                if kind == "raised":
                    raise out[0](*out[1])
                return out
            try:
                out = f(*args, **kwargs)
            except errors as e:
                _keep(name, path, ("raised", (type(e), e.args)))
                raise
            _keep(name, path, ("returned", out))
            return out

        memo.uncached = f
        return memo

    return deco
