"""Frame sources: replay from folders and video files, the grab timeout, frozen/black/dead detection."""

import threading
import time

import cv2
import numpy as np
import pytest

from core.protocols import CameraError
from vision.camera import (
    CallableSource,
    FrameSource,
    HealthLimits,
    ImageFolderSource,
    OpenCVSource,
    VideoFileSource,
    check_frame,
    open_source,
)


def _frames(n, h=120, w=160):
    rng = np.random.default_rng(3)
    return [rng.integers(30, 220, (h, w, 3), dtype=np.uint8) for _ in range(n)]


def test_image_folder_replays_in_name_order_then_ends(tmp_path):
    frames = _frames(3)
    for i, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"frame_{i:03d}.png"), f)
    (tmp_path / "notes.txt").write_text("not an image")
    src = open_source(str(tmp_path))
    assert isinstance(src, ImageFolderSource) and isinstance(src, FrameSource)
    for f in frames:
        np.testing.assert_array_equal(src.read(timeout_s=5), f)
    with pytest.raises(CameraError, match="end of replay after 3 images"):
        src.read(timeout_s=5)
    src.close()


def test_image_folder_loops_and_rejects_an_empty_folder(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), _frames(1)[0])
    with ImageFolderSource(tmp_path, loop=True) as src:
        a, b = src.read(5), src.read(5)
        np.testing.assert_array_equal(a, b)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(CameraError, match="holds no images"):
        ImageFolderSource(empty)


def test_video_file_written_by_videowriter_replays(tmp_path):
    path = tmp_path / "clip.avi"
    frames = []
    for i in range(5):  # smooth pictures: MJPG keeps them nearly intact, unlike random pixels
        f = np.full((96, 128, 3), (60 + 30 * i, 120, 200 - 30 * i), np.uint8)
        cv2.rectangle(f, (10 + 20 * i, 20), (40 + 20 * i, 60), (250, 250, 250), -1)
        frames.append(f)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 10.0, (128, 96))
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()
    src = open_source(str(path))
    assert isinstance(src, VideoFileSource)
    got = [src.read(5) for _ in range(5)]
    for i, g in enumerate(got):
        assert g.shape == frames[i].shape and g.dtype == np.uint8
        errors = [np.abs(g.astype(int) - other.astype(int)).mean() for other in frames]
        assert int(np.argmin(errors)) == i and min(errors) < 6
    with pytest.raises(CameraError, match="end of video"):
        src.read(5)
    src.close()


def test_frozen_stream_is_detected():
    frame = _frames(1)[0]
    src = CallableSource(lambda: frame, name="stuck cam", health=HealthLimits(frozen_reads=3))
    src.read(5)
    src.read(5)
    with pytest.raises(CameraError, match="stuck cam: frozen: the same frame came 3 reads"):
        src.read(5)


def test_live_noise_is_not_frozen():
    frames = iter(_frames(10))
    src = CallableSource(lambda: next(frames), health=HealthLimits(frozen_reads=2))
    for _ in range(10):
        src.read(5)


def test_black_frame_is_detected():
    rng = np.random.default_rng(0)
    src = CallableSource(lambda: rng.integers(0, 6, (90, 120, 3), dtype=np.uint8), name="cap on")
    with pytest.raises(CameraError, match="cap on: black frame"):
        src.read(5)


def test_a_blocking_grab_times_out_and_the_source_recovers():
    release = threading.Event()
    frame = _frames(1)[0]

    def grab():
        release.wait()
        return frame

    src = CallableSource(grab, name="slow cam")
    with pytest.raises(CameraError, match=r"slow cam: no frame within 0\.1 s: the capture is blocked"):
        src.read(timeout_s=0.1)
    with pytest.raises(CameraError, match="capture still blocked"):
        src.read(timeout_s=0.1)
    release.set()
    np.testing.assert_array_equal(src.read(timeout_s=5), frame)
    src.close()


def test_an_exception_in_the_grab_reaches_the_caller():
    def grab():
        raise CameraError("driver said no")

    with pytest.raises(CameraError, match="driver said no"):
        CallableSource(grab).read(5)


@pytest.mark.parametrize("bad, message", [
    (np.zeros((0, 10, 3), np.uint8), "is empty"),
    (np.zeros((10, 10, 3), np.float32), "dtype uint8"),
    (np.zeros((10, 10), np.uint8), r"shape \(H, W, 3\)"),
    ([[1, 2, 3]], "numpy array"),
])
def test_malformed_frames_are_rejected_clearly(bad, message):
    with pytest.raises(ValueError, match=message):
        check_frame(bad)
    with pytest.raises(CameraError, match=message):
        CallableSource(lambda: bad, name="weird").read(5)


def test_open_source_parses_specs_and_refuses_unknown_ones(tmp_path):
    with pytest.raises(ValueError, match="digital twin's camera: the console wires it"):
        open_source("twin")
    with pytest.raises(ValueError, match="not understood"):
        open_source("rtsp-or-whatever")
    with pytest.raises(ValueError, match="empty"):
        open_source("  ")
    with pytest.raises(ValueError, match="video file not found"):
        open_source(str(tmp_path / "missing.mp4"))
    (tmp_path / "x.txt").write_text("x")
    with pytest.raises(ValueError, match="not a video"):
        open_source(str(tmp_path / "x.txt"))
    with pytest.raises(ValueError, match="mode @WxH applies only"):
        open_source(f"{tmp_path}@640x480")


def test_a_missing_capture_device_is_a_camera_error():
    with pytest.raises(CameraError, match="camera 97: could not be opened"):
        open_source("97@640x480@15")
    with pytest.raises(CameraError, match="could not be opened"):
        OpenCVSource("/dev/video-does-not-exist")
    with pytest.raises(ValueError, match="index must be >= 0"):
        OpenCVSource(-1)


def test_read_after_close_and_bad_health_limits_are_refused(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), _frames(1)[0])
    src = ImageFolderSource(tmp_path)
    src.close()
    with pytest.raises(CameraError, match="read after close"):
        src.read(1)
    with pytest.raises(ValueError, match="frozen_reads must be >= 2 or None"):
        CallableSource(lambda: _frames(1)[0], health=HealthLimits(frozen_reads=1))


def test_two_reader_threads_each_get_a_frame_grabbed_after_they_asked():
    """The preview and a calibration (or a measurement) read one source from two threads: every read
    returns a whole, checked frame whose grab started after that read began, and none fails."""
    lock = threading.Lock()
    starts = []  # perf_counter at each grab's start, by grab number
    rng = np.random.default_rng(5)

    def grab():
        with lock:
            n = len(starts)
            starts.append(time.perf_counter())
        time.sleep(0.002)  # a grab takes time: readers overlap with grabs in flight
        frame = rng.integers(30, 220, (24, 32, 3), dtype=np.uint8)
        frame[0, 0] = (n % 256, n // 256, 0)  # which grab it was
        return frame

    src = CallableSource(grab, name="shared cam", health=HealthLimits(frozen_reads=2))
    reads: dict[str, list[tuple[float, int]]] = {"a": [], "b": []}
    errors = []
    go = threading.Barrier(2)

    def reader(key: str) -> None:
        go.wait()
        try:
            for _ in range(40):
                asked = time.perf_counter()
                frame = src.read(timeout_s=10)
                reads[key].append((asked, int(frame[0, 0, 0]) + 256 * int(frame[0, 0, 1])))
                assert not frame.flags.writeable  # shared between readers: nobody may draw on it
        except BaseException as exc:  # reported below, from the test's thread
            errors.append(exc)

    threads = [threading.Thread(target=reader, args=(k,)) for k in reads]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    src.close()
    assert not errors, errors
    for key, got in reads.items():
        assert len(got) == 40, key
        grabs = [n for _, n in got]
        assert grabs == sorted(grabs) and len(set(grabs)) == 40, f"{key}: a frame came twice or out of order"
        for asked, n in got:
            assert starts[n] >= asked, f"{key}: grab {n} started before the read that returned it"
    assert len(starts) <= 80  # each read starts at most one grab; readers that asked together share one


def test_a_reader_behind_a_blocked_grab_waits_for_it_then_for_its_own():
    """While one reader's grab blocks, a second reader neither takes that grab's frame (taken before it
    asked) nor fails as long as the blocked grab returns within its timeout."""
    release, started = threading.Event(), threading.Event()
    made = _frames(3)
    frames = iter(made)

    def grab():
        started.set()
        release.wait(10)
        return next(frames)

    src = CallableSource(grab, name="slow cam")
    got: dict[str, object] = {}

    def reader(key: str) -> None:
        try:
            got[key] = src.read(timeout_s=30)
        except BaseException as exc:  # reported below, from the test's thread
            got[key] = exc

    t = threading.Thread(target=reader, args=("first",))
    t.start()
    assert started.wait(30)
    u = threading.Thread(target=reader, args=("second",))
    u.start()
    release.set()
    t.join(60)
    u.join(60)
    src.close()
    assert all(isinstance(got.get(k), np.ndarray) for k in ("first", "second")), got
    # the second reader's frame is not the blocked grab's, which began before it asked (the first
    # reader may get that one or, waking late, the newer one: both began after it asked)
    assert not np.array_equal(got["second"], made[0])
    assert any(np.array_equal(got["first"], f) for f in made[:2])
