"""Compile an exported C controller into a shared library and call it from Python (ctypes).

For checking the C file on the machine that will run it (does it agree with the Python
controller?) and for timing it. The target itself needs only the ``.c`` file: see
:mod:`flinn.export.c_source`.
"""

from __future__ import annotations

import ctypes
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from ..errors import FlinnError

__all__ = ["CController", "compile_controller", "find_compiler"]

#: Flags of the shared library: position-independent, strict floating point (no -ffast-math,
#: so the law is the exported one to rounding), and -O3, under which gcc 12 vectorises the
#: dense layers (at -O2 it leaves them scalar: a default n = 2 controller took 9-17 us a call
#: instead of 3.5-5 us; benchmarks/RESULTS.md section 7).
CFLAGS = ("-O3", "-std=c99", "-shared", "-fPIC")


def find_compiler(cc: str | None = None) -> str:
    """The C compiler to use: ``cc`` if given, else ``cc`` or ``gcc`` or ``clang`` on PATH."""
    for name in [cc] if cc else ["cc", "gcc", "clang"]:
        path = shutil.which(name)
        if path:
            return path
    raise FlinnError(
        f"no C compiler found ({cc or 'cc, gcc or clang'}): install one, or compile "
        "the exported .c file on your target"
    )


def compile_controller(
    source: str | Path, out: str | Path | None = None, cc: str | None = None
) -> Path:
    """Compile ``source`` (a flinn C export) into a shared library; returns its path
    (default: ``source`` with the suffix ``.so``)."""
    source = Path(source)
    out = Path(out) if out is not None else source.with_suffix(".so")
    command = [find_compiler(cc), *CFLAGS, "-o", str(out), str(source), "-lm"]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        first = (done.stderr.strip().splitlines() or ["(no message)"])[0]
        raise FlinnError(f"compiling {source} failed: {first}")
    return out


class CController:
    """A compiled C controller: ``u, q_next, x_outside, u_outside, saturated = step(x, q)``.

    ``x`` ``(B, n)`` and ``q`` ``(B,)`` (``(B, m)`` for ``m >= 2`` inputs, and then ``u``,
    ``q_next``, ``u_outside``, ``saturated`` too) numpy arrays, cast to the file's C type;
    the flags come back as booleans. One ctypes call per :meth:`step`, however large ``B``.
    """

    def __init__(self, library: str | Path, source: str | Path | None = None) -> None:
        path = Path(library)
        text = Path(source).read_text() if source is not None else None
        self._lib = ctypes.CDLL(str(path.resolve()))
        self._fn = self._lib.flinn_controller_batch
        self._fn.restype = None
        self.n, self.m, self.dtype = _signature(text, path)

    def step(self, x: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(u, q_next, x_outside, u_outside, saturated)``; shapes as the numpy evaluator's."""
        with np.errstate(over="ignore"):  # beyond float32's range: infinity, a faulty sample
            x = np.ascontiguousarray(x, dtype=self.dtype)
            if x.ndim != 2 or x.shape[1] != self.n:
                raise FlinnError(f"x must have shape (batch, {self.n}), got {x.shape}")
            batch = x.shape[0]
            shape = (batch,) if self.m == 1 else (batch, self.m)
            q = np.ascontiguousarray(np.broadcast_to(q, shape), dtype=self.dtype)
        u, q_next = np.empty(shape, self.dtype), np.empty(shape, self.dtype)
        x_out = np.empty((batch, self.n), np.intc)
        u_out, sat = np.empty(shape, np.intc), np.empty(shape, np.intc)
        self._fn(ctypes.c_int(batch), *(_pointer(a) for a in (x, q, u, q_next, x_out, u_out, sat)))
        return u, q_next, x_out.astype(bool), u_out.astype(bool), sat.astype(bool)


def _pointer(array: np.ndarray) -> ctypes.c_void_p:
    return ctypes.c_void_p(array.ctypes.data)


def _signature(text: str | None, library: Path) -> tuple[int, int, type]:
    """``(n, m, dtype)`` from the source's ``FLINN_N``, ``FLINN_M`` and ``flinn_real`` (the
    source next to the library when none is named)."""
    if text is None:
        candidate = library.with_suffix(".c")
        if not candidate.exists():
            raise FlinnError(f"name the C source of {library} (its FLINN_N and flinn_real)")
        text = candidate.read_text()
    n = re.search(r"#define FLINN_N (\d+)", text)
    m = re.search(r"#define FLINN_M (\d+)", text)
    real = re.search(r"typedef (float|double) flinn_real;", text)
    if n is None or m is None or real is None:
        raise FlinnError("this is not a flinn C export (no FLINN_N, FLINN_M or flinn_real)")
    dtype = np.float32 if real.group(1) == "float" else np.float64
    return int(n.group(1)), int(m.group(1)), dtype
