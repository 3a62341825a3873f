"""multicapture: motion-blur-free, low-noise, high-dynamic-range stills from
many fast captures of one exposure, with numpy in and out.

The same library as the ``multicapture`` command-line tool, and the same
results to the bit::

    import multicapture as mc
    stack = mc.simulate("chart:dead-leaves", window="60,60,100,100", border=16,
                        motion="linear:4,4", seed=1)
    result = mc.reconstruct(stack)                  # auto motion + blue
    print(mc.evaluate(result.image, stack))         # {'paper_std': ..., 'psnr_db': ...}
    mc.load("run/stack.npy")                        # NAME.npy + NAME.json sidecar

Arrays: stacks are float32 ``(N+1, rows, cols)`` (frame 0 the reset read,
axis order (capture, row, col)); a float32 array is used without a copy in
any memory layout (other dtypes the CLI reads, float64, uint16 and uint8, are
converted). Results are float32 C-order arrays. Images are in DV at the full
exposure N*tau. The GIL is released while the library works, so threads run
in parallel; do not change a stack's array while a call on it runs.

Errors: every bad input and failed step raises :class:`MulticaptureError`
(a ``ValueError``) whose message is the line the CLI prints after ``error:``.

Progress: the long calls take ``progress=``: ``True`` (or ``"tqdm"``) for a
tqdm bar (``pip install tqdm``), or a callable ``f(phase, done, total)``.
"""

from __future__ import annotations

import os
from typing import Any, Callable, Optional, Union

import numpy as np

from . import _native
from ._native import MulticaptureError, Result, Stack, __version__

__all__ = [
    "MulticaptureError",
    "Result",
    "Stack",
    "evaluate",
    "load",
    "read_image",
    "reconstruct",
    "simulate",
    "stacks_in",
    "write_image",
    "__version__",
]

PathLike = Union[str, "os.PathLike[str]"]
ProgressArg = Union[None, bool, str, Callable[[str, int, int], Any]]


class _TqdmProgress:
    """A tqdm bar per phase of the work, fed by the library's progress."""

    def __init__(self) -> None:
        try:
            from tqdm.auto import tqdm
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise MulticaptureError(
                "progress=True needs tqdm (pip install tqdm); or pass a callable f(phase, done, total)"
            ) from e
        self._tqdm = tqdm
        self._bar = None
        self._phase = None

    def __call__(self, phase: str, done: int, total: int) -> None:
        if self._bar is None or phase != self._phase or done < self._bar.n:
            self.close()
            self._bar = self._tqdm(total=total, desc=phase, unit="row", leave=False)
            self._phase = phase
        self._bar.update(done - self._bar.n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _progress(progress: ProgressArg):
    if progress is None or progress is False:
        return None
    if progress is True or progress == "tqdm":
        return _TqdmProgress()
    if callable(progress):
        return progress
    raise MulticaptureError(
        f"progress {progress!r}: valid: None, True, 'tqdm' or a callable f(phase, done, total)"
    )


def _run(call, progress: ProgressArg):
    cb = _progress(progress)
    try:
        return call(cb)
    finally:
        if isinstance(cb, _TqdmProgress):
            cb.close()


def load(path: PathLike, meta: Optional[PathLike] = None) -> Stack:
    """Reads a stack as ``multicapture reconstruct`` does.

    ``path`` is NAME.npy (its sidecar NAME.json beside it), NAME.json, a
    multi-page TIFF or a folder of frames (these two need ``meta``, a
    sidecar path). A simulated stack's truth image and motion field come
    along (``stack.truth``, ``stack.motion_field``). The frames are handed
    to numpy without a copy.
    """
    return _native.load(os.fspath(path), None if meta is None else os.fspath(meta))


def stacks_in(folder: PathLike) -> list:
    """The stacks of a folder: every NAME.npy with a sidecar NAME.json beside
    it, in natural order (what ``multicapture reconstruct --out-dir`` takes
    from a folder)."""
    return [os.fspath(p) for p in _native.stacks_in(os.fspath(folder))]


def simulate(
    scene: Optional[str] = None, *, progress: ProgressArg = None, **options: Any
) -> Stack:
    """Simulates a multi-capture exposure, as ``multicapture simulate`` does.

    ``scene`` is an image path or ``chart:NAME`` (checker, chirp-square,
    chirp-smooth, step-wedge, dead-leaves). The options are the CLI's flags
    with ``_`` for ``-`` and the same defaults (the paper's camera):
    ``scene_frames``, ``window`` ("ROW,COL,ROWS,COLS" or 4 ints),
    ``border``, ``motion`` ("none", "linear:DROW,DCOL", "circular:R,DEG",
    "path:FILE.csv", "shake:SIGMA[,SEED]", "rotation:DEG",
    "object:ROW,COL,ROWS,COLS,DROW,DCOL"), ``substeps``, ``captures`` (16),
    ``tau`` (0.01 s), ``photons_per_level`` (30), ``qe`` (0.25),
    ``read_noise`` (60 e-), ``dark_current`` (0), ``full_well`` (None),
    ``adc_bits`` (8), ``adc_gain`` ("auto" or e-/DV), ``no_noise``,
    ``no_adc``, ``mode`` ("nondestructive" or "destructive"), ``seed`` (0).

    Returns a :class:`Stack` with ``truth`` (and ``motion_field`` for
    rotation and object motion); ``stack.save("NAME.npy")`` writes the
    files the CLI writes, byte for byte.
    """
    return _run(lambda cb: _native.simulate(scene, progress=cb, **options), progress)


def reconstruct(
    stack: Stack,
    motion: Optional[str] = None,
    estimator: str = "blue",
    *,
    progress: ProgressArg = None,
) -> Result:
    """Estimates the photocurrent image, as ``multicapture reconstruct`` does
    (the same bits).

    ``estimator``: "blue" (best linear unbiased, with variance and
    chi-square), "paper" (the paper's eq. 2.2.15), "liu", "first", "last".
    ``motion``: "auto", "none", "paper", "oracle" (a simulated stack's
    truth); None means the CLI's default: auto with blue, paper with paper,
    none for the per-pixel estimators.

    Returns a :class:`Result`: ``image`` (DV at the full exposure N*tau),
    ``variance``, ``kept``, ``chi2``, ``dof`` and ``motion`` as float32
    C-order arrays (None where the estimator gives none);
    ``result.save("out.exr", variance="var.npy")`` writes the CLI's files.
    """
    if not isinstance(stack, Stack):
        raise MulticaptureError(
            f"stack: expected a multicapture.Stack (mc.load, mc.Stack or mc.simulate), got {type(stack).__name__}"
        )
    return _run(lambda cb: _native.reconstruct(stack, motion, estimator, cb), progress)


def evaluate(image: np.ndarray, stack: Stack) -> dict:
    """Scores an image (DV at the full exposure) against a simulated stack's
    truth, as ``multicapture evaluate --json`` does: a dict with the keys
    ``paper_std``, ``rmse``, ``psnr_db`` (None for a perfect image), ``ssim``."""
    return _native.evaluate(image, stack)


def write_image(path: PathLike, image: np.ndarray) -> None:
    """Writes a float32 ``(rows, cols)`` image atomically, format by extension:
    .exr, .tif/.tiff, .npy (f32), .png (16-bit, clipped): the bytes that
    ``multicapture reconstruct --out`` writes."""
    _native.write_image(os.fspath(path), image)


def read_image(path: PathLike) -> np.ndarray:
    """Reads an image (.png, .tif/.tiff, .exr, .npy) as float32 ``(rows, cols)``."""
    return _native.read_image(os.fspath(path))
