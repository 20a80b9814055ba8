"""Set-up results kept on disk (sims/diskmemo.py): the X-Cell trims.

A result read back must be the same bits as the result computed; a key must depend on the
arguments' values only (a trim's ``guess`` is a previous trim, computed or read back) and on the
code that computes it; a failure the function reports (a trim that does not converge) is kept
as such; a cache that cannot be written costs time, never the result.
"""

from __future__ import annotations

import numpy as np
import pytest

from barlift.sims import xcell
from barlift.sims.diskmemo import disk_memo


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("BARLIFT_CACHE_DIR", str(d))
    monkeypatch.delenv("BARLIFT_MEMO", raising=False)
    return d


def _counted(code, errors=()):
    calls = []

    @disk_memo("t", code=(code,), errors=errors)
    def f(x, *, scale=1.0, extra=None):
        calls.append(x)
        if x < 0:
            raise RuntimeError(f"negative: {x}")
        if x == 0:
            raise ZeroDivisionError("zero")
        return {"y": np.arange(3.0) * x * scale, "n": len(calls)}

    return f, calls


def test_a_result_is_computed_once_and_read_back_the_same(cache, tmp_path):
    code = tmp_path / "code.py"
    code.write_text("v1")
    f, calls = _counted(code)
    a = f(2.0, scale=0.1)
    b = f(2.0, scale=0.1)
    assert calls == [2.0]
    assert b["y"].tobytes() == a["y"].tobytes() and b["n"] == 1
    f(3.0, scale=0.1)
    assert calls == [2.0, 3.0]
    # a new process (a new decoration) reads the file
    g, calls_g = _counted(code)
    assert g(2.0, scale=0.1)["y"].tobytes() == a["y"].tobytes() and calls_g == []


def test_the_key_is_the_values_not_the_objects(cache, tmp_path):
    """A dict argument in another key order, an array as a view or as a copy, a numpy float
    for a float: the same key."""
    code = tmp_path / "code.py"
    code.write_text("v1")
    f, calls = _counted(code)
    base = np.arange(6.0)
    f(1.0, extra={"a": 1.5, "b": base[::2].copy()})
    f(1.0, extra={"b": base[::2], "a": np.float64(1.5)})
    assert calls == [1.0]
    f(1.0, extra={"a": 1.5, "b": base[1::2]})  # another value
    assert calls == [1.0, 1.0]


def test_editing_the_code_recomputes(cache, tmp_path):
    code = tmp_path / "code.py"
    code.write_text("v1")
    f, calls = _counted(code)
    f(2.0)
    code.write_text("v2")
    g, calls_g = _counted(code)
    g(2.0)
    assert calls == [2.0] and calls_g == [2.0]


def test_a_reported_failure_is_kept_any_other_is_not(cache, tmp_path):
    code = tmp_path / "code.py"
    code.write_text("v1")
    f, calls = _counted(code, errors=(RuntimeError,))
    for _ in range(2):
        with pytest.raises(RuntimeError, match="negative: -1.0"):
            f(-1.0)
    assert calls == [-1.0]
    for _ in range(2):
        with pytest.raises(ZeroDivisionError):
            f(0.0)
    assert calls == [-1.0, 0.0, 0.0]


def test_off_and_unwritable(cache, tmp_path, monkeypatch, capsys):
    code = tmp_path / "code.py"
    code.write_text("v1")
    monkeypatch.setenv("BARLIFT_MEMO", "0")
    f, calls = _counted(code)
    f(2.0)
    f(2.0)
    assert calls == [2.0, 2.0] and not cache.exists()
    monkeypatch.setenv("BARLIFT_MEMO", "1")
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("BARLIFT_CACHE_DIR", str(blocker / "sub"))  # under a file: cannot be made
    g, calls_g = _counted(code)
    assert g(2.0)["y"][1] == 2.0 and g(2.0)["y"][1] == 2.0
    assert calls_g == [2.0, 2.0]
    err = capsys.readouterr().err
    assert err.count("cannot keep t results") == 1


def test_xcell_trims_read_back_are_the_trims_computed(cache):
    """The trims of an autopilot's table (a continuation: each one's guess is the previous
    trim) and a trim with a load and wind: from the file, the same bits as the solve's."""
    p = xcell.XCellParams()
    prev = None
    for v in (0.0, 2.5, 5.0):
        try:  # as adaptation_xcell.trim_table: from the previous trim, else from hover
            ref = xcell.trim.uncached(p, rho=1.151, g=9.7917, airspeed=v, guess=prev)
        except RuntimeError:
            for _ in range(2):  # the failure is kept, and raised again
                with pytest.raises(RuntimeError, match="did not converge"):
                    xcell.trim(p, rho=1.151, g=9.7917, airspeed=v, guess=prev)
            prev = None
            ref = xcell.trim.uncached(p, rho=1.151, g=9.7917, airspeed=v, guess=prev)
        got = xcell.trim(p, rho=1.151, g=9.7917, airspeed=v, guess=prev)
        again = xcell.trim(p, rho=1.151, g=9.7917, airspeed=v, guess=prev)
        for out in (got, again):
            assert out.keys() == ref.keys()
            for k, r in ref.items():
                assert np.asarray(out[k]).tobytes() == np.asarray(r).tobytes(), k
        prev = again
    kw = dict(rho=1.2, g=9.81, airspeed=1.0, f_ext_ned=np.array([0.0, 0.0, 25.0]), wind_ned=np.array([2.0, -1.0, 0.0]))
    a, b = xcell.trim(p, **kw), xcell.trim.uncached(p, **kw)
    assert a["state"].tobytes() == b["state"].tobytes() and a["collective"] == b["collective"]
    assert len(list(cache.glob("xcell-trim-*.pkl"))) >= 4
