"""Type stubs of the native module (``multicapture._native``); use the names
re-exported by ``multicapture``, whose functions are documented there."""

from typing import Any, Callable, Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

__version__: str

Progress = Optional[Callable[[str, int, int], Any]]

class MulticaptureError(ValueError):
    """Bad input or a failed step: the message is the line ``multicapture``
    prints after ``error:``."""

class Stack:
    """A capture stack: ``data`` float32 ``(N+1, rows, cols)`` (frame 0 the
    reset read) and its sidecar fields as attributes (read-only).

    ``Stack(data, meta, truth=None, motion_field=None)``: ``meta`` is the
    sidecar as a dict (or JSON text), checked as the CLI checks NAME.json; a
    float32 ``data`` is kept as it is (no copy, any layout); float64, uint16
    and uint8 are converted to float32.
    """

    def __init__(
        self,
        data: npt.ArrayLike,
        meta: Union[dict, str],
        truth: Optional[npt.ArrayLike] = None,
        motion_field: Optional[npt.ArrayLike] = None,
    ) -> None: ...
    @property
    def data(self) -> npt.NDArray[np.float32]: ...
    @property
    def truth(self) -> Optional[npt.NDArray[np.float32]]: ...
    @property
    def motion_field(self) -> Optional[npt.NDArray[np.float32]]: ...
    @property
    def meta(self) -> dict: ...
    @property
    def captures(self) -> int: ...
    @property
    def rows(self) -> int: ...
    @property
    def cols(self) -> int: ...
    @property
    def mode(self) -> str: ...
    @property
    def units(self) -> str: ...
    @property
    def tau_s(self) -> float: ...
    @property
    def read_noise_e(self) -> float: ...
    @property
    def gain_e_per_dv(self) -> float: ...
    @property
    def adc_bits(self) -> Optional[int]: ...
    @property
    def full_well_e(self) -> Optional[float]: ...
    @property
    def cds_applied(self) -> bool: ...
    @property
    def adc_rounding(self) -> str: ...
    @property
    def adc_clips(self) -> bool: ...
    @property
    def dark_current_e_per_s(self) -> float: ...
    def save(self, path: str) -> None:
        """Writes NAME.npy, NAME.json (and NAME.truth.npy, NAME.motion.npy)
        atomically, as ``multicapture simulate`` does."""

class Result:
    """What ``reconstruct`` returns; arrays are float32, C order."""

    @property
    def image(self) -> npt.NDArray[np.float32]: ...
    @property
    def variance(self) -> Optional[npt.NDArray[np.float32]]: ...
    @property
    def kept(self) -> npt.NDArray[np.float32]: ...
    @property
    def chi2(self) -> Optional[npt.NDArray[np.float32]]: ...
    @property
    def dof(self) -> Optional[npt.NDArray[np.float32]]: ...
    @property
    def motion(self) -> Optional[npt.NDArray[np.float32]]: ...
    @property
    def estimator(self) -> str: ...
    @property
    def motion_method(self) -> str: ...
    def save(
        self,
        out: str,
        *,
        variance: Optional[str] = None,
        chi2: Optional[str] = None,
        kept: Optional[str] = None,
        motion_field: Optional[str] = None,
        preview: Optional[str] = None,
    ) -> None:
        """Writes the image and the diagnostics named, the bytes of
        ``multicapture reconstruct --out ... --variance ...``."""

def load(path: str, meta: Optional[str] = None) -> Stack: ...
def stacks_in(folder: str) -> list[str]: ...
def reconstruct(
    stack: Stack,
    motion: Optional[str] = None,
    estimator: str = "blue",
    progress: Progress = None,
) -> Result: ...
def evaluate(image: npt.ArrayLike, stack: Stack) -> dict: ...
def write_image(path: str, image: npt.ArrayLike) -> None: ...
def read_image(path: str) -> npt.NDArray[np.float32]: ...
def simulate(
    scene: Optional[str] = None,
    *,
    scene_frames: Optional[str] = None,
    window: Union[str, Sequence[int], None] = None,
    border: Optional[int] = None,
    motion: str = "none",
    substeps: int = 1,
    captures: int = 16,
    tau: float = 0.01,
    photons_per_level: float = 30.0,
    qe: float = 0.25,
    read_noise: float = 60.0,
    dark_current: float = 0.0,
    full_well: Optional[float] = None,
    adc_bits: int = 8,
    adc_gain: Union[str, float, None] = None,
    no_noise: bool = False,
    no_adc: bool = False,
    mode: str = "nondestructive",
    seed: int = 0,
    progress: Progress = None,
) -> Stack: ...
