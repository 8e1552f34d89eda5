"""Video files of a dataset: encode, append (remux), truncate, decode (PyAV).

Storage decisions (recorded per feature in info.json under `features[key]["info"]`):
- RGB views: AV1 (`libsvtav1`, yuv420p) in MP4, as LeRobot v3.0 writes them; `libx264`
  (no B-frames) is the fallback where the PyAV wheel lacks SVT-AV1. Lossy.
- Depth: FFV1 `gray16le` in MP4, LOSSLESS uint16 millimetres (`video.is_depth_map` true,
  `video.pix_fmt` "gray16le", `video.codec` "ffv1", `video.depth_unit` "mm").
  LeRobot's own video decoders return 8-bit RGB and cannot read these 16-bit frames; an
  omega0 reader (or PyAV with `to_ndarray(format="gray16le")`) reads them exactly.

Several episodes share one file: frames are concatenated, and an episode is located by
`from_timestamp` in the episode table (as in LeRobot v3.0). Appending an episode re-muxes
the existing packets and the new episode's packets into a temporary file that then replaces
the old one (no re-encoding), so a crash never leaves a half-written MP4 behind.
Encoders are run without frame reordering, so packet pts == dts and a file can be cut
between any two frames.
"""

from __future__ import annotations

import logging
import os
import weakref
from collections import OrderedDict
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from omega0.fileio import atomic_write

os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner to stderr unless told not to

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class VideoConfig:
    """How RGB views are encoded (depth is always FFV1 gray16le, lossless)."""

    codec: str = "libsvtav1"
    crf: int = 23
    gop: int = 4  # keyframe interval: short keeps random access cheap
    preset: int = 10  # SVT-AV1 speed preset (higher = faster)
    pix_fmt: str = "yuv420p"
    fallback_codec: str = "libx264"
    extra_options: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 0 <= self.crf <= 63:
            raise ValueError(f"VideoConfig.crf must be in [0, 63], got {self.crf}")
        if self.gop < 1:
            raise ValueError(f"VideoConfig.gop must be >= 1, got {self.gop}")


VIDEO_PRESETS: dict[str, VideoConfig] = {
    "default": VideoConfig(),
    "lerobot": VideoConfig(crf=30, gop=2, preset=12),  # LeRobot's own AV1 settings
    "h264": VideoConfig(codec="libx264", crf=18, gop=8),
    # Lossless RGB (FFV1, bgr0): decoded frames equal the rendered ones bit for bit. The
    # simulator records with it so that a policy trains on exactly the images it sees live.
    "lossless": VideoConfig(codec="ffv1", pix_fmt="bgr0", gop=1, fallback_codec="ffv1"),
}

DEPTH_CODEC = "ffv1"
DEPTH_PIX_FMT = "gray16le"


def _encoder_available(name: str) -> bool:
    try:
        av.codec.Codec(name, "w")
        return True
    except Exception:  # PyAV raises several kinds for an unknown codec
        return False


def resolve_codec(cfg: VideoConfig) -> str:
    if _encoder_available(cfg.codec):
        return cfg.codec
    if _encoder_available(cfg.fallback_codec):
        log.warning("video encoder %s is not in this PyAV build; using %s", cfg.codec, cfg.fallback_codec)
        return cfg.fallback_codec
    raise RuntimeError(f"neither {cfg.codec} nor {cfg.fallback_codec} is available in PyAV {av.__version__}")


def codec_family(encoder: str) -> str:
    """The codec name stored in info.json (what a decoder needs), e.g. libsvtav1 -> av1."""
    return {"libsvtav1": "av1", "libaom-av1": "av1", "libdav1d": "av1", "libx264": "h264", "libx265": "hevc"}.get(
        encoder, encoder
    )


def encode_video(path: str | Path, frames: np.ndarray, fps: int, depth: bool = False,
                 cfg: VideoConfig | None = None) -> dict:
    """Write frames (T, H, W, 3) uint8, or (T, H, W) uint16 for depth, to a new MP4 at `path`.

    Returns the `info` dict describing the encoding (for info.json).
    """
    path = Path(path)
    frames = np.asarray(frames)
    if depth:
        if frames.ndim != 3 or frames.dtype != np.uint16:
            raise ValueError(f"{path}: depth frames must be uint16 (T, H, W), got {frames.dtype} {frames.shape}")
        codec, pix_fmt, in_fmt, options = DEPTH_CODEC, DEPTH_PIX_FMT, "gray16le", {"level": "3", "g": "1"}
    else:
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
            raise ValueError(f"{path}: RGB frames must be uint8 (T, H, W, 3), got {frames.dtype} {frames.shape}")
        cfg = cfg or VideoConfig()
        codec, pix_fmt, in_fmt = resolve_codec(cfg), cfg.pix_fmt, "rgb24"
        options = {"g": str(cfg.gop), "crf": str(cfg.crf)}
        if codec == "ffv1":  # lossless: no rate control, every frame intra
            options = {}
        elif codec == "libsvtav1":
            options["preset"] = str(cfg.preset)
        elif codec == "libx264":
            options.update({"bf": "0", "preset": "veryfast"})
        options.update(cfg.extra_options)
    if len(frames) == 0:
        raise ValueError(f"{path}: no frames to encode")
    height, width = frames.shape[1:3]
    if pix_fmt == "yuv420p" and (height % 2 or width % 2):
        raise ValueError(f"{path}: {pix_fmt} video needs even width and height, got {width}x{height}")
    with av.open(str(path), "w", format="mp4") as container:
        stream = container.add_stream(codec, rate=fps, options=options)
        stream.width, stream.height, stream.pix_fmt = width, height, pix_fmt
        stream.codec_context.thread_count = 1
        for i, img in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format=in_fmt)
            if in_fmt != pix_fmt:  # convert here, single-threaded (see VideoReader._to_array)
                frame = frame.reformat(format=pix_fmt, threads=1)
            frame.pts = i
            frame.time_base = Fraction(1, fps)
            for packet in stream.encode(frame):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return {
        "video.height": int(height),
        "video.width": int(width),
        "video.codec": codec_family(codec),
        "video.pix_fmt": pix_fmt,
        "video.is_depth_map": bool(depth),
        "video.fps": int(fps),
        "video.channels": 1 if depth else 3,
        "has_audio": False,
        **({"video.depth_unit": "mm"} if depth else {}),
        **({"video.lossless": True} if depth or codec == "ffv1" else {}),
    }


def _packets(container) -> list:
    stream = container.streams.video[0]
    return [p for p in container.demux(stream) if p.pts is not None]


def _remux(out_path: Path, template_path: Path, segments: list[tuple]) -> None:
    """Write `out_path` from the packets of several files, each (path, shift_s, keep_until_s[, keep_from_s])."""
    with av.open(str(template_path)) as tpl, av.open(str(out_path), "w", format="mp4") as out:
        in_stream = tpl.streams.video[0]
        out_stream = out.add_stream_from_template(in_stream, opaque=True)
        for seg_path, shift_s, until_s, *since in segments:
            since_s = since[0] if since else None
            with av.open(str(seg_path)) as src:
                s = src.streams.video[0]
                tb = s.time_base
                tb_s = float(tb)  # float seconds per tick: Fraction arithmetic per packet is slow
                rescale = None if tb == out_stream.time_base else tb / out_stream.time_base
                shift = round(shift_s / tb_s)
                for p in _packets(src):
                    t = p.pts * tb_s
                    if (until_s is not None and t >= until_s - 1e-6) or (since_s is not None and t < since_s - 1e-6):
                        continue
                    pts, dts = p.pts + shift, (p.dts if p.dts is not None else p.pts) + shift
                    p.stream = out_stream
                    if rescale is not None:
                        pts, dts = round(pts * rescale), round(dts * rescale)
                    p.pts, p.dts = pts, dts
                    out.mux(p)


def append_video(dst: Path, episode_file: Path, dst_frames: int, fps: int) -> float:
    """Append the frames of `episode_file` to `dst` (which holds `dst_frames` frames).

    Returns the episode's `from_timestamp` in `dst`. Atomic: a temporary file replaces `dst`.
    """
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    from_ts = dst_frames / fps
    if not dst.exists() or dst_frames == 0:
        os.replace(episode_file, dst)
        return 0.0
    atomic_write(dst, lambda tmp: _remux(tmp, dst, [(dst, 0.0, from_ts), (episode_file, from_ts, None)]), suffix=".mp4")
    os.unlink(episode_file)
    return from_ts


def extract_video(src: Path, dst: Path, from_ts: float, n_frames: int, fps: int) -> None:
    """The `n_frames` frames of `src` from `from_ts` on into their own file `dst`, starting at 0:
    packets copied, nothing re-encoded. An episode's frames start at a keyframe (each episode is
    encoded on its own before it is appended), so cutting one out of a shared file is exact.
    (`DatasetWriter.add_episode(encoded=...)` checks the cut's frame count.)"""
    _remux(Path(dst), Path(src), [(Path(src), -from_ts, from_ts + n_frames / fps, from_ts)])


def truncate_video(path: Path, n_frames: int, fps: int) -> None:
    """Keep only the first `n_frames` frames of `path` (delete it when 0); atomic."""
    path = Path(path)
    if n_frames <= 0:
        path.unlink(missing_ok=True)
        return
    atomic_write(path, lambda tmp: _remux(tmp, path, [(path, 0.0, n_frames / fps)]), suffix=".mp4")


def count_frames(path: str | Path) -> int:
    """Number of video packets (one per frame for the codecs omega0 writes and LeRobot's AV1)."""
    with av.open(str(path)) as c:
        return len(_packets(c))


def frame_timestamps(path: str | Path) -> np.ndarray:
    """Presentation time (s) of every frame in file order."""
    with av.open(str(path)) as c:
        tb = c.streams.video[0].time_base
        return np.array(sorted(float(p.pts * tb) for p in _packets(c)))


# Decoder state (FFmpeg contexts, codec threads) must not be inherited by a forked process
# (DataLoader workers): a child that used it would hang. Every open reader is closed in the
# parent just before a fork; it reopens lazily, keeping its cache of decoded frames.
_OPEN_READERS: weakref.WeakSet[VideoReader] = weakref.WeakSet()


def _close_open_readers() -> None:
    for r in list(_OPEN_READERS):
        r.close()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(before=_close_open_readers)


class VideoReader:
    """Random and sequential access to one video file's frames by frame number in the file.

    Frame n is the frame shown at n / fps. Decoded frames are kept in a small LRU cache and the
    decoder keeps its position, so reading windows that slide forward decodes each frame once
    (sequential access is O(n), not O(n^2)); a jump seeks to the nearest keyframe before.
    Opened lazily and dropped on pickling, so each DataLoader worker gets its own decoder.
    """

    def __init__(self, path: str | Path, fps: float, depth: bool = False, cache_frames: int = 256):
        self.path, self.fps, self.depth = Path(path), float(fps), depth
        self.cache_frames = cache_frames
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._container = None
        self._iter = None
        self._last = -(10**9)  # frame number most recently decoded by the iterator
        self.decoded = 0  # frames decoded (for tests and benchmarks)

    def __getstate__(self):
        state = self.__dict__.copy()
        state.update(_container=None, _iter=None, _last=-(10**9), _cache=OrderedDict())
        return state

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
        _OPEN_READERS.discard(self)
        self._container, self._iter = None, None
        self._last = -(10**9)

    def _open(self):
        if self._container is None:
            if not self.path.exists():
                raise FileNotFoundError(f"video file missing: {self.path}")
            self._container = av.open(str(self.path))
            _OPEN_READERS.add(self)
            stream = self._container.streams.video[0]
            stream.thread_type = "SLICE"
            stream.codec_context.thread_count = 1
            self._stream = stream
        return self._container

    def _seek(self, n: int) -> None:
        c = self._open()
        target = int(n / self.fps / self._stream.time_base)
        c.seek(max(target, 0), stream=self._stream, backward=True, any_frame=False)
        self._iter = c.decode(self._stream)
        self._last = -(10**9)

    def _to_array(self, frame) -> np.ndarray:
        # threads=1: swscale's default thread pool would be inherited by forked workers and hang them
        if self.depth:
            return frame.to_ndarray(format="gray16le", threads=1)  # (H, W) uint16
        return frame.to_ndarray(format="rgb24", threads=1)  # (H, W, 3) uint8

    def _decode_until(self, n: int) -> None:
        while True:
            try:
                frame = next(self._iter)
            except StopIteration:
                raise IndexError(f"{self.path}: frame {n} is past the end of the video") from None
            t = frame.time if frame.pts is not None else (self._last + 1) / self.fps
            k = int(round(t * self.fps))
            self._last = k
            self.decoded += 1
            self._cache[k] = self._to_array(frame)
            self._cache.move_to_end(k)
            while len(self._cache) > self.cache_frames:
                self._cache.popitem(last=False)
            if k >= n:
                return

    def get(self, frame_numbers: list[int] | np.ndarray) -> np.ndarray:
        """Frames at the given frame numbers (any order) -> (len, H, W, 3) or (len, H, W)."""
        wanted = [int(n) for n in frame_numbers]
        got: dict[int, np.ndarray] = {}
        for n in sorted(set(wanted)):
            if n in self._cache:
                self._cache.move_to_end(n)
                got[n] = self._cache[n]
                continue
            self._open()
            # continue decoding forward when the decoder is just behind; otherwise seek
            if self._iter is None or not (0 < n - self._last <= 64):
                self._seek(n)
            self._decode_until(n)
            if n not in self._cache:
                raise IndexError(f"{self.path}: no frame at {n / self.fps:.4f}s (frame {n})")
            got[n] = self._cache[n]
        return np.stack([got[n] for n in wanted])

    def read_all(self) -> np.ndarray:
        """Every frame of the file in order (no caching)."""
        out = []
        with av.open(str(self.path)) as c:
            c.streams.video[0].codec_context.thread_count = 1
            for frame in c.decode(video=0):
                out.append(self._to_array(frame))
        if not out:
            raise ValueError(f"{self.path}: no decodable frames")
        return np.stack(out)
