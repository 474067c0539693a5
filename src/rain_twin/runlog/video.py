"""Every mp4 of the twin: fragmented H.264, so a killed run leaves a playable file."""

from __future__ import annotations

import math
import queue
import threading
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from rain_twin.core.errors import UserError

VIDEO_QUEUE_FRAMES = 4          # chosen: frames waiting for the encoder thread before write() blocks


class VideoWriter:
    """An H.264 MP4 that a killed process leaves playable: ``VideoWriter(path, fps, (w, h))``,
    :meth:`write` RGB frames, :meth:`close` (idempotent; also a context manager).

    The file is a fragmented MP4 (``movflags=frag_keyframe+empty_moov``): a keyframe every
    second of video starts a fragment, and every packet is flushed to the OS at once, so
    after a SIGKILL the file plays up to its last whole fragment (at most ~1 s lost; the run's
    MCAP holds every frame anyway, and ``rain-twin recover`` rebuilds the video from it).
    x264 with ``tune=zerolatency`` holds no frames back. Frames of odd width or height are
    cropped by one pixel (4:2:0 needs even sizes).

    Encoding runs in a worker thread (PyAV releases the GIL while x264 works), so the caller's
    next frame goes on while this one is encoded: :meth:`write` queues a copy of the frame (at
    most VIDEO_QUEUE_FRAMES wait), in order; an error of the encoder is raised by the next
    :meth:`write` or by :meth:`close`. A killed process loses the queued frames besides the
    unfinished fragment.
    """

    def __init__(self, path: Path | str, fps: float, size: tuple[int, int]) -> None:
        try:
            import av
        except ImportError:
            raise UserError("writing video needs PyAV: `pip install av` (a dependency of rain-twin)") from None
        self.path = Path(path)
        self.frames = 0
        self._w, self._h = int(size[0]) // 2 * 2, int(size[1]) // 2 * 2
        if self._w < 2 or self._h < 2 or not (math.isfinite(fps) and fps > 0):
            raise UserError(f"{self.path}: cannot write a {size[0]}x{size[1]} video at {fps} fps")
        rate = Fraction(fps).limit_denominator(1001)
        try:
            self._container = av.open(str(self.path), "w", format="mp4", options={
                "movflags": "frag_keyframe+empty_moov+default_base_moof", "flush_packets": "1"})
        except OSError as exc:
            raise UserError(f"{self.path}: cannot create the video ({exc.strerror or exc})") from None
        self._stream = self._container.add_stream("libx264", rate=rate)
        self._stream.width, self._stream.height, self._stream.pix_fmt = self._w, self._h, "yuv420p"
        self._stream.gop_size = max(1, round(fps))            # one fragment per second of video
        # ultrafast: 1.7 ms a 640x480 frame here against 2.6 for veryfast (cv2's mp4v: 1.1), files ~1.4x
        self._stream.options = {"preset": "ultrafast", "tune": "zerolatency", "crf": "23"}
        self._closed = False
        self._error: BaseException | None = None     # the encoder thread's first error (then it drains)
        self._reported = False
        self._queue: queue.Queue[tuple[int, np.ndarray] | None] = queue.Queue(VIDEO_QUEUE_FRAMES)
        self._worker = threading.Thread(target=self._encode_loop, name="video-encoder", daemon=True)
        self._worker.start()

    def _encode_loop(self) -> None:
        import av
        while (item := self._queue.get()) is not None:
            if self._error is not None:
                continue                    # drain: write() raises the first error
            try:
                frame = av.VideoFrame.from_ndarray(item[1], format="rgb24")
                frame.pts = item[0]
                for packet in self._stream.encode(frame):
                    self._container.mux(packet)
            except BaseException as exc:    # noqa: BLE001 -- handed to the caller's thread
                self._error = exc

    def _raise_error(self) -> None:
        if self._error is not None:
            self._reported = True
            raise self._error

    def write(self, rgb: np.ndarray) -> None:
        """Append one HxWx3 RGB uint8 frame (cropped to the writer's even size)."""
        if self._closed:
            raise ValueError(f"{self.path}: write to a closed VideoWriter")
        self._raise_error()
        frame = np.array(rgb[:self._h, :self._w, :3], dtype=np.uint8, order="C")   # a copy: the caller may reuse rgb
        self._queue.put((self.frames, frame))
        self.frames += 1

    def close(self) -> None:
        """Encode what is queued, flush the encoder and close the file."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._worker.join()
        try:
            if self._error is None:
                for packet in self._stream.encode():
                    self._container.mux(packet)
            elif not self._reported:
                self._raise_error()
        finally:
            self._container.close()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def count_video_frames(path: Path | str) -> int:
    """How many frames OpenCV decodes from a video file (0 if it cannot open it)."""
    cap = cv2.VideoCapture(str(path))
    try:
        n = 0
        while cap.isOpened() and cap.grab():
            n += 1
        return n
    finally:
        cap.release()


