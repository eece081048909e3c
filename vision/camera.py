"""Frame sources behind one interface: OpenCV capture devices, video files, image folders, callables.

Every source returns BGR uint8 frames from ``read(timeout_s)`` and raises
:class:`core.protocols.CameraError` when no usable frame came, saying why: the device is dead or
missing, the grab blocked past the timeout, the stream froze (the same frame again and again), or the
frame is black.  The grab itself runs in a worker thread, so a driver call that never returns cannot
hang the caller: ``read`` gives up after ``timeout_s``.

The digital twin's camera lives in ``robot.sim`` and vision may not import robot
(docs/ARCHITECTURE.md), so the console plugs it in as ``SimulatedSource(camera_render_fn)``;
``open_source("twin")`` says so.  A simulated camera has no wall-clock deadline: its frames come on the
simulation's clock (:class:`SimulatedSource`).
"""

from __future__ import annotations

import re
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import cv2
import numpy as np

from core.protocols import CameraError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mkv", ".mov", ".webm", ".m4v", ".mjpg", ".mjpeg")


def check_frame(frame: object, what: str = "frame") -> np.ndarray:
    """``frame`` if it is a non-empty H x W x 3 uint8 array, else a ValueError saying what is wrong."""
    if not isinstance(frame, np.ndarray):
        raise ValueError(f"{what} must be a numpy array (BGR uint8), got {type(frame).__name__}")
    if frame.size == 0:
        raise ValueError(f"{what} is empty (shape {frame.shape})")
    if frame.dtype != np.uint8:
        raise ValueError(f"{what} must have dtype uint8 (BGR 0..255), got {frame.dtype}")
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"{what} must have shape (H, W, 3) for BGR, got {frame.shape}")
    return frame


def is_black(image: np.ndarray, level: int = 12) -> bool:
    """True when under 1 % of the pixels have any channel above ``level`` (grey levels 0..255)."""
    bright = image.max(axis=2) > level if image.ndim == 3 else image > level
    return np.count_nonzero(bright) < 0.01 * bright.size


@dataclass(frozen=True)
class HealthLimits:
    """When a stream counts as frozen or black.

    ``frozen_reads``: this many consecutive identical frames (compared on a strided sample; a live
    sensor's noise makes two real frames differ) mean the stream froze; None turns the check off (a
    replay of still images).  ``black_level``: a frame with under 1 % of its pixels above this grey level
    is black (lens cap, lights off, a camera streaming zeros).
    """

    frozen_reads: int | None = 5
    black_level: int = 12
    sample_stride: int = 8


class FrameHealth:
    """Checks each frame of one stream for the frozen and black failures."""

    def __init__(self, limits: HealthLimits, name: str):
        if limits.frozen_reads is not None and limits.frozen_reads < 2:
            raise ValueError(f"HealthLimits.frozen_reads must be >= 2 or None, got {limits.frozen_reads}")
        self.limits = limits
        self.name = name
        self._last_sample: np.ndarray | None = None
        self._repeats = 1

    def check(self, frame: np.ndarray) -> None:
        s = self.limits.sample_stride
        sample = frame[::s, ::s]
        if is_black(sample, self.limits.black_level):
            raise CameraError(f"{self.name}: black frame (over 99 % of pixels at or below grey "
                              f"level {self.limits.black_level}): lens covered, lights off or sensor not "
                              "streaming")
        if self._last_sample is not None and self._last_sample.shape == sample.shape and \
                np.array_equal(self._last_sample, sample):
            self._repeats += 1
        else:
            self._repeats = 1
        self._last_sample = sample.copy()
        n = self.limits.frozen_reads
        if n is not None and self._repeats >= n:
            raise CameraError(f"{self.name}: frozen: the same frame came {self._repeats} reads in a row")


class _GrabWorker:
    """Runs a blocking grab function in a daemon thread, so a caller can give up after a timeout, and
    serves any number of reader threads at once.

    Each ``call`` returns the result of a grab that *started after the call began* (never a frame
    taken before it was asked for: the coverage measured after a fling must not see the garment in
    motion).  Readers that ask together share one grab; a reader that asks while a grab is in flight
    waits for that one to return (at most ``timeout_s``: "still blocked"), then for the next (at most
    ``timeout_s`` again: "no frame within").  A grab that timed out keeps its thread and its result
    goes to nobody.  Daemon thread: a driver call that never returns does not keep the process alive.
    """

    def __init__(self, fn: Callable[[], np.ndarray], name: str, on_exit: Callable[[], None]):
        self._fn = fn
        self._name = name
        self._on_exit = on_exit
        self._cond = threading.Condition()
        self._requested = 0  # the highest grab number a reader waits for
        self._started = 0  # grabs started so far (grab n is the n-th)
        self._done = 0  # the newest grab that returned, and its outcome
        self._result: tuple[bool, object] = (False, None)
        self._closing = self._exited = False
        self._thread = threading.Thread(target=self._loop, name=f"grab-{name}", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while True:
            with self._cond:
                while self._requested <= self._started and not self._closing:
                    self._cond.wait()
                if self._closing:
                    break
                self._started += 1
                n = self._started
            try:
                result = (True, self._fn())
            except BaseException as exc:  # handed to the readers' threads, re-raised there
                result = (False, exc)
            with self._cond:
                self._done, self._result = n, result
                self._cond.notify_all()
        self._on_exit()  # here, after any grab in flight: never release a device mid-read
        with self._cond:
            self._exited = True
            self._cond.notify_all()

    def call(self, timeout_s: float) -> np.ndarray:
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        with self._cond:
            need = self._started + 1  # the next grab to start: it starts after this call
            self._requested = max(self._requested, need)
            self._cond.notify_all()
            in_flight = self._done < self._started  # a grab from before this call
            if in_flight and not self._wait_for(lambda: self._started >= need, timeout_s):
                raise CameraError(f"{self._name}: capture still blocked: the previous grab has not "
                                      f"returned after a further {timeout_s:g} s")
            if not self._wait_for(lambda: self._done >= need, timeout_s):
                raise CameraError(f"{self._name}: no frame within {timeout_s:g} s: the capture is blocked "
                                  "(camera frozen, unplugged or busy)")
            ok, value = self._result
        if not ok:
            raise value  # type: ignore[misc]
        return value  # type: ignore[return-value]

    def _wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Under the lock: wait until ``predicate`` holds (True) or ``timeout_s`` passes or the worker
        has exited (False)."""
        return self._cond.wait_for(lambda: predicate() or self._exited, timeout_s) and predicate()

    def close(self) -> None:
        """Stop the thread once any grab in flight returns, then call ``on_exit``."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()


@runtime_checkable
class FrameSource(Protocol):
    def read(self, timeout_s: float = 2.0) -> np.ndarray:
        """The next frame, BGR uint8 (H, W, 3); raises CameraError when none usable came in time."""
        ...

    def close(self) -> None:
        ...


class _ThreadedSource:
    """Common machinery: grab in a worker thread, validate, check health."""

    name = "source"

    def __init__(self, health: HealthLimits):
        self._health = FrameHealth(health, self.name)
        self._worker = _GrabWorker(self._checked_grab, self.name, self._release)
        self._closed = False

    def _grab(self) -> np.ndarray:
        raise NotImplementedError

    def _checked_grab(self) -> np.ndarray:
        """One grab, validated and health-checked once (in the grab thread), whoever shares it."""
        frame = self._grab()
        try:
            check_frame(frame, f"{self.name}: frame")
        except ValueError as exc:
            raise CameraError(str(exc)) from exc
        self._health.check(frame)
        frame.flags.writeable = False  # readers that share a grab share the array: none may draw on it
        return frame

    def read(self, timeout_s: float = 2.0) -> np.ndarray:
        """The next frame (read-only: copy it to draw on it); any number of threads may read at once."""
        if self._closed:
            raise CameraError(f"{self.name}: read after close()")
        return self._worker.call(timeout_s)

    def _release(self) -> None:
        """Free the underlying device; runs once in the grab thread after close()."""

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._worker.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class OpenCVSource(_ThreadedSource):
    """A capture device by index (0) or path (/dev/video2) at a requested resolution, fps and codec.

    UVC cameras such as the Logitech Brio give 3840x2160 only as MJPG, hence the default fourcc.  The
    resolution the driver actually granted is in ``resolution`` (it may differ from the request).
    """

    def __init__(self, device: int | str, width: int = 3840, height: int = 2160, fps: float = 30.0,
                 fourcc: str | None = "MJPG", health: HealthLimits | None = None):
        if isinstance(device, int) and device < 0:
            raise ValueError(f"camera index must be >= 0, got {device}")
        if width <= 0 or height <= 0 or fps <= 0:
            raise ValueError(f"camera mode must be positive, got {width}x{height} at {fps} fps")
        if fourcc is not None and len(fourcc) != 4:
            raise ValueError(f"fourcc must have 4 characters, got {fourcc!r}")
        self.name = f"camera {device}"
        self._cap = cv2.VideoCapture(device)
        if not self._cap.isOpened():
            self._cap.release()
            raise CameraError(f"{self.name}: could not be opened (dead, missing or in use by another "
                              "process)")
        if fourcc is not None:
            self._cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*fourcc))
        self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self._cap.set(cv2.CAP_PROP_FPS, fps)
        self._cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # the newest frame, not one queued seconds ago
        self.requested = (width, height, fps)
        self.resolution = (int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                           int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        super().__init__(health or HealthLimits())

    def _grab(self) -> np.ndarray:
        ok, frame = self._cap.read()
        if not ok or frame is None:
            raise CameraError(f"{self.name}: returned no frame (dead or disconnected)")
        return frame

    def _release(self) -> None:
        self._cap.release()


class VideoFileSource(_ThreadedSource):
    """Replays a video file frame by frame; at the end it loops or raises CameraError."""

    def __init__(self, path: str | Path, loop: bool = False, health: HealthLimits | None = None):
        self.path = Path(path)
        self.name = f"video {self.path}"
        if not self.path.is_file():
            raise CameraError(f"{self.name}: no such file")
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            self._cap.release()
            raise CameraError(f"{self.name}: OpenCV cannot decode this file")
        self.loop = loop
        self.frame_count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        super().__init__(health or HealthLimits(frozen_reads=None))

    def _grab(self) -> np.ndarray:
        ok, frame = self._cap.read()
        if not ok and self.loop:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self._cap.read()
        if not ok or frame is None:
            raise CameraError(f"{self.name}: end of video (or an undecodable frame)")
        return frame

    def _release(self) -> None:
        self._cap.release()


class ImageFolderSource(_ThreadedSource):
    """Replays the images of a folder in name order (png/jpg/...); loops or raises at the end."""

    def __init__(self, folder: str | Path, loop: bool = False, health: HealthLimits | None = None):
        self.folder = Path(folder)
        self.name = f"image folder {self.folder}"
        if not self.folder.is_dir():
            raise CameraError(f"{self.name}: no such folder")
        self.files = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise CameraError(f"{self.name}: holds no images ({', '.join(IMAGE_SUFFIXES)})")
        self.loop = loop
        self._next = 0
        super().__init__(health or HealthLimits(frozen_reads=None))

    def _grab(self) -> np.ndarray:
        if self._next >= len(self.files):
            if not self.loop:
                raise CameraError(f"{self.name}: end of replay after {len(self.files)} images")
            self._next = 0
        path = self.files[self._next]
        self._next += 1
        frame = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if frame is None:
            raise CameraError(f"{self.name}: cannot read image {path.name}")
        return frame


class CallableSource(_ThreadedSource):
    """Frames from a function, e.g. the twin's ``lambda: camera.render(world.scene(), rng)``."""

    def __init__(self, fn: Callable[[], np.ndarray], name: str = "callable source",
                 health: HealthLimits | None = None):
        if not callable(fn):
            raise ValueError(f"CallableSource needs a callable, got {type(fn).__name__}")
        self.name = name
        self._fn = fn
        super().__init__(health or HealthLimits())

    def _grab(self) -> np.ndarray:
        return self._fn()


class SimulatedSource:
    """Frames rendered by a simulation, e.g. the twin's ``lambda: camera.render(world.scene(), rng)``.

    A simulated camera runs on the simulation's clock: the frame shows the scene as it is when the
    render is asked for, however long the CPU then takes to draw it, so ``read`` renders in the
    caller's thread and has no wall-clock deadline (``timeout_s`` is accepted for the
    :class:`FrameSource` interface and ignored).  A deadline there would measure the machine's load,
    not the camera: on a busy machine it failed twin trials that were then redone.  The frames are still
    validated and checked for black and frozen streams, as a real camera's are; the real sources keep
    their grab deadline (``_GrabWorker``).
    """

    def __init__(self, fn: Callable[[], np.ndarray], name: str = "simulated camera",
                 health: HealthLimits | None = None):
        if not callable(fn):
            raise ValueError(f"SimulatedSource needs a callable, got {type(fn).__name__}")
        self.name = name
        self._fn = fn
        self._health = FrameHealth(health or HealthLimits(), name)
        self._health_lock = threading.Lock()  # readers may render at once; the stream's checks take turns
        self._closed = False

    def read(self, timeout_s: float = 2.0) -> np.ndarray:
        """A frame rendered now, in this thread; any number of threads may read at once."""
        if timeout_s <= 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        if self._closed:
            raise CameraError(f"{self.name}: read after close()")
        frame = self._fn()
        try:
            check_frame(frame, f"{self.name}: frame")
        except ValueError as exc:
            raise CameraError(str(exc)) from exc
        with self._health_lock:
            self._health.check(frame)
        return frame

    def close(self) -> None:
        self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_MODE = re.compile(r"^(?P<dev>.+?)@(?P<w>\d+)x(?P<h>\d+)(?:@(?P<fps>\d+(?:\.\d+)?))?$")


def open_source(spec: str, **kwargs) -> FrameSource:
    """Open a source from the CLI's ``--camera`` text.

    ``"0"`` or ``"/dev/video2"``: a capture device, optionally with a mode ``"0@1920x1080@30"``;
    a folder: image replay; a video file (.mp4, .avi, ...): video replay.  ``"twin"`` is the digital
    twin's camera, which the console wires itself (``SimulatedSource``).  Keyword arguments go to the
    source's constructor (e.g. ``loop=True``, ``health=HealthLimits(...)``).
    """
    spec = spec.strip()
    if not spec:
        raise ValueError("camera spec is empty: give a device index, /dev path, video file or image folder")
    if spec == "twin":
        raise ValueError("camera 'twin' is the digital twin's camera: the console wires it as "
                         "vision.camera.SimulatedSource(render_fn); open_source cannot open it")
    device, mode = spec, {}
    m = _MODE.match(spec)
    if m:
        device = m["dev"]
        mode = {"width": int(m["w"]), "height": int(m["h"])}
        if m["fps"]:
            mode["fps"] = float(m["fps"])
    if device.isdigit():
        return OpenCVSource(int(device), **mode, **kwargs)
    if device.startswith("/dev/"):
        return OpenCVSource(device, **mode, **kwargs)
    if mode:
        raise ValueError(f"camera spec {spec!r}: a mode @WxH applies only to a device index or /dev path")
    path = Path(device)
    if path.is_dir():
        return ImageFolderSource(path, **kwargs)
    if path.suffix.lower() in VIDEO_SUFFIXES:
        if not path.is_file():
            raise ValueError(f"camera spec {spec!r}: video file not found")
        return VideoFileSource(path, **kwargs)
    if path.exists():
        raise ValueError(f"camera spec {spec!r}: not a video ({', '.join(VIDEO_SUFFIXES)}) or an image "
                         "folder")
    raise ValueError(f"camera spec {spec!r} not understood: expected 'twin', a device index ('0'), a /dev "
                     "path ('/dev/video2', optionally '@3840x2160@30'), a video file or an image folder")
