"""Temporal IBL: one filtered lat-long panorama and its SH projection per captured frame.

Per frame (Unger et al. 2013, section 4; method.md sections 2-3):

1. read the HDR frame (OpenImageIO), apply the pixel policy and count what it changed, and
   convert it to the working colour space (OpenColorIO);
2. unwarp the mirror ball (or resample the lat-long) into a W x W/2 lat-long with footprint
   filtering, masking and filling the rim band and the blind cone;
3. filter temporally, world-aligned: every neighbour is unwarped straight into the output
   frame's own frame (rotation probe_s_from_world * world_from_target), so a rotating probe
   does not smear the environment and each panorama is resampled only once;
4. project to SH (real, orthonormal, float64 sums);
5. write the texture (float32 EXR, lossless, tiled, mip-mapped).

The steps overlap: one thread decodes the next source frame and another encodes the previous
texture while this one is resampled (:data:`DECODE_AHEAD`, :data:`ENCODE_BEHIND`); the same
operations run in the same order per frame, so the output is the serial loop's, bit for bit.

Memory is bounded by the filter window: decoded frames and unwarped panoramas are kept only
while a later output frame needs them. Work is split into contiguous chunks of frames, each
chunk reading the neighbours it needs beyond its borders, so chunks run anywhere (processes
here; the same function serves a distributed scheduler) and give identical results.
"""
from __future__ import annotations

import logging
import os
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..capture.colour import WORKING_SPACE
from ..capture.frames import FRAME_DIGESTS, PixelReport, check_ball_fits, load_probe_frame, write_latlong_texture
from ..capture.manifest import Capture
from ..errors import SettingsError
from ..io.images import TEXTURE_COMPRESSIONS, configure_io_threads
from ..resources import usable_cpus
from ..capture.mask import probe_keep
from ..probe.mask import fill_unmeasured
from ..probe.resample import DEFAULT_MASK_POLAR_DEG, resample_latlong, unwarp_mirrorball
from ..probe.views import with_second_view
from ..sh.project import project_latlong
from .filter import DEFAULT_FILTER, check_filter, window_weights

__all__ = ["TemporalSettings", "FrameResult", "process_chunk", "frame_rotations", "texture_name", "STAGES",
           "MAX_WIDTH", "MAX_FILTER_WIDTH", "panorama_bytes", "working_set_bytes", "check_memory",
           "TEXTURE_COMPRESSIONS", "DECODE_AHEAD", "ENCODE_BEHIND", "FrameReader", "FrameTransform",
           "FRAME_DIGESTS", "DEFAULT_DIGEST", "DOME_SCHEMAS", "TEXTURE_FORMATS", "LATER_DEFAULTS"]

log = logging.getLogger(__name__)
STAGES = ("decode", "unwarp", "filter", "transform", "sh", "encode")
TEXTURE_FRAMES = ("probe", "world")
#: Source frames decoded ahead of the one being resampled (frames). One is enough to overlap
#: the decode of frame i+1 with the resampling of frame i (both take tens of ms); each more
#: only absorbs jitter and holds another decoded frame (a 1700 px RGB float32 ball: 35 MB).
DECODE_AHEAD = 1
#: Textures waiting for, or in, the encoder thread (frames): one encodes frame i-1 while frame
#: i is resampled; the loop waits beyond that, so at most this many extra panoramas are held.
ENCODE_BEHIND = 1
#: Largest lat-long width (texels). A 32768 x 16384 float32 RGB panorama is 6 GiB, beyond what
#: any light-probe capture resolves (a 4k mirror ball holds about 8k x 4k of detail); wider
#: requests are typing errors that would otherwise allocate until the machine swaps.
MAX_WIDTH = 32768
#: Widest temporal filter window (frames): 1001 frames are 40 s at 25 fps, a hundred times the
#: paper's 3-5 frames; a longer window is a mean over the shot, which ``--tolerance`` makes as
#: held segments. Bounds the kernel (one per output) and the panoramas a window holds.
MAX_FILTER_WIDTH = 1001
#: Bytes per lat-long texel the temporal stage keeps per panorama: RGB float32 (12) and the
#: float32 validity mask (4).
_TEXEL_BYTES = 16
#: Share of this machine's physical memory one process may plan to hold: the rest is for the
#: decoded source frames, OpenImageIO's caches and the other processes.
MEMORY_SHARE = 0.5
#: The source-frame digest by default: blake2b-128 of each frame file's bytes (in the layer's
#: provenance). ``none`` skips it (a 26 MB ZIP EXR: about 60 ms of one core per frame, the
#: file read a second time); chunk reuse keys frames by size and mtime either way.
DEFAULT_DIGEST = "blake2b"
#: Dome light schemas the layer may author (issue 14): the paper-era ``DomeLight_1`` (with
#: ``poleAxis``) or the plain ``DomeLight``.
DOME_SCHEMAS = ("DomeLight_1", "DomeLight")
#: Texture files the layer may reference: the EXR, or a ``.tx`` (maketx) beside each EXR.
TEXTURE_FORMATS = ("exr", "tx")
#: Settings added after the layer format was fixed, with their defaults: :meth:`TemporalSettings.as_dict`
#: lists them only when set otherwise, so a default run's provenance (and layer) is byte-identical.
LATER_DEFAULTS = {"digest": DEFAULT_DIGEST, "dome_schema": DOME_SCHEMAS[0], "texture_format": TEXTURE_FORMATS[0]}


@dataclass(frozen=True)
class TemporalSettings:
    """Quality knobs of the temporal stage (defaults measured in docs/benchmarks.md)."""

    width: int = 1024
    supersample: int = 2
    filter_kind: str = DEFAULT_FILTER[0]   # gaussian over 3 frames: usdibl.temporal.filter notes
    filter_width: int = DEFAULT_FILTER[1]
    sh_order: int = 2
    pixel_policy: str = "repair"
    working_space: str = WORKING_SPACE
    mask_polar_deg: float = DEFAULT_MASK_POLAR_DEG
    texture_frame: str = "probe"   # "probe": textures in each frame's probe frame, dome rotated by the pose
    threads: int = 0               # native threads per process (0: all cores)
    texture_compression: str = "zip"  # lossless EXR compression: zip, zip:1..zip:9, zips, piz, rle, none
    digest: str = DEFAULT_DIGEST   # source-frame digest for the provenance: blake2b or none
    dome_schema: str = DOME_SCHEMAS[0]       # DomeLight_1 or DomeLight
    texture_format: str = TEXTURE_FORMATS[0]  # exr, or tx beside each exr

    def __post_init__(self) -> None:
        if isinstance(self.width, bool) or int(self.width) != self.width or self.width < 2 or self.width % 2:
            raise SettingsError(f"--width: lat-long width must be an even number >= 2, got {self.width}")
        if self.width > MAX_WIDTH:
            raise SettingsError(f"--width {self.width}: at most {MAX_WIDTH} texels (a panorama of that width "
                                f"needs about {_gib(panorama_bytes(self.width))} GiB)")
        if not 1 <= self.supersample <= 16:
            raise SettingsError(f"--supersample must be in 1..16, got {self.supersample}")
        try:
            check_filter(self.filter_kind, self.filter_width)
        except ValueError as exc:
            raise SettingsError(f"--filter / --filter-width: {exc}") from None
        if self.filter_kind != "none" and self.filter_width > MAX_FILTER_WIDTH:
            raise SettingsError(f"--filter-width {self.filter_width}: at most {MAX_FILTER_WIDTH} frames "
                                f"(use --tolerance for held segments over longer stretches)")
        if not 0 <= self.sh_order <= 64:
            raise SettingsError(f"--sh-order must be in 0..64, got {self.sh_order}")
        if self.texture_compression not in TEXTURE_COMPRESSIONS:
            raise SettingsError(f"--texture-compression must be one of {', '.join(TEXTURE_COMPRESSIONS)} "
                                f"(lossless), got {self.texture_compression!r}")
        if self.digest not in FRAME_DIGESTS:
            raise SettingsError(f"--digest must be one of {', '.join(FRAME_DIGESTS)}, got {self.digest!r}")
        if self.dome_schema not in DOME_SCHEMAS:
            raise SettingsError(f"--dome-schema must be one of {', '.join(DOME_SCHEMAS)}, got {self.dome_schema!r}")
        if self.texture_format not in TEXTURE_FORMATS:
            raise SettingsError(f"--texture-format must be one of {', '.join(TEXTURE_FORMATS)}, "
                                f"got {self.texture_format!r}")
        if self.texture_frame not in TEXTURE_FRAMES:
            raise SettingsError(f"--texture-frame must be one of {TEXTURE_FRAMES}, got {self.texture_frame!r}")
        if isinstance(self.threads, bool) or int(self.threads) != self.threads or self.threads < 0:
            raise SettingsError(f"threads must be a whole number >= 0, got {self.threads!r}")
        check_memory(self, 1)

    def as_dict(self) -> dict:
        """The settings as a dict; those of :data:`LATER_DEFAULTS` only when not at their
        default (a default run's provenance is byte-identical to before they existed; its
        inputs name the blake2b digest)."""
        return {k: v for k, v in asdict(self).items() if k not in LATER_DEFAULTS or v != LATER_DEFAULTS[k]}


@dataclass(frozen=True)
class FrameResult:
    """What one output frame produced (small: it crosses process boundaries)."""

    frame: int
    texture: str                      # file name inside the textures folder
    sh: np.ndarray                    # (K, 3) float64, in the texture's frame
    report: PixelReport               # what the pixel policy changed in this frame's source
    digest: str                       # blake2b of the source frame's bytes ("none" with digest="none")
    valid_fraction: float             # measured (unmasked) share of the sphere, solid-angle weighted
    peak: float                       # largest texel value written
    timings: dict[str, float] = field(default_factory=dict)
    extra: Any = None                 # what process_chunk's frame_transform returned for this frame


def _gib(n: float) -> str:
    return f"{n / 2**30:.3g}"


def panorama_bytes(width: int) -> int:
    """Bytes of one working panorama (RGB and validity, float32) of lat-long width ``width``."""
    return int(width) * (int(width) // 2) * _TEXEL_BYTES


def working_set_bytes(settings: "TemporalSettings", window: int) -> int:
    """Estimated peak bytes of one process: the accumulator, and ``window`` unwarped panoramas
    (one per tap of the widest filter window in use; a panorama is dropped after its last use).

    The decoded source frames come on top (their size is the capture's, not a setting).
    """
    return panorama_bytes(settings.width) * (max(1, int(window)) + 1)


def _physical_memory() -> int:
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):   # pragma: no cover - not POSIX
        return 0


def check_memory(settings: "TemporalSettings", window: int, processes: int = 1) -> int:
    """Refuse (:class:`SettingsError`, naming the flags) a plan whose estimated memory exceeds
    :data:`MEMORY_SHARE` of this machine's; returns the estimate in bytes."""
    need = working_set_bytes(settings, window) * max(1, processes)
    have = _physical_memory()
    if have and need > MEMORY_SHARE * have:
        raise SettingsError(f"--width {settings.width} / --filter-width {settings.filter_width}"
                            f"{f' / --workers {processes}' if processes > 1 else ''}: needs about "
                            f"{_gib(need)} GiB ({window} panorama(s) of {_gib(panorama_bytes(settings.width))} GiB "
                            f"per process), more than {MEMORY_SHARE:.0%} of this machine's {_gib(have)} GiB")
    return need


def texture_name(frame: int) -> str:
    return f"probe.{frame:04d}.exr"


def frame_rotations(capture: Capture) -> np.ndarray:
    """(F, 3, 3) world_from_probe rotations of every capture frame."""
    return capture.probe.world_from_probe()[:, :3, :3]


def _decode(capture: Capture, index: int, settings: TemporalSettings, expected: tuple[int, int] | None):
    return load_probe_frame(capture, index, settings.pixel_policy, settings.working_space, expected,
                            digest=settings.digest)


#: The frame decoder's signature: (capture, index, settings, expected (height, width) or None)
#: -> (working-space pixels, pixel report, digest); :func:`load_probe_frame` by default.
FrameReader = Callable[[Capture, int, TemporalSettings, "tuple[int, int] | None"], tuple]
#: ``frame_transform(latlong, index) -> (latlong to write and project, extra)`` (see process_chunk).
FrameTransform = Callable[[np.ndarray, int], tuple]


def process_chunk(capture: Capture, settings: TemporalSettings, indices: Sequence[int], textures_dir: str | Path | None,
                  expected_shape: tuple[int, int] | None = None,
                  progress: Callable[[int], None] | None = None,
                  windows: Mapping[int, Mapping[int, float]] | None = None, *,
                  frame_transform: FrameTransform | None = None, overlap: bool = True,
                  read_frame: FrameReader | None = None) -> list[FrameResult]:
    """Produce the output frames ``indices`` (positions in ``capture.probe.frames``).

    Reads each source frame within the filter window once, also beyond the chunk's borders,
    so any partition of the frames gives the same results. ``windows`` may replace the filter
    taps of some outputs (``{output: {source: weight}}``, e.g. the box over a held segment).
    A decoded or unwarped frame is dropped as soon as no later output of the chunk needs it,
    so memory is bounded by the widest window. Pure apart from writing textures into
    ``textures_dir`` (each atomically).

    Parameters
    ----------
    frame_transform : callable, optional
        ``frame_transform(latlong, index) -> (latlong2, extra)``: applied to each output's
        filtered panorama (H, W, 3) float32, in the texture's frame; ``latlong2`` is what is
        written and projected to SH, ``extra`` (small, picklable) is kept as
        :attr:`FrameResult.extra`. Must be picklable to run in worker processes.
    overlap : bool
        Decode the next source frames (:data:`DECODE_AHEAD`) and encode the previous textures
        (:data:`ENCODE_BEHIND`) on two threads while this frame is resampled (OpenImageIO,
        OpenEXR, hashlib and the native kernels release the GIL). The results and files are
        the same as without (``False``: every step in turn, for profiling and tests).
    read_frame : callable, optional
        The frame decoder (:data:`FrameReader`); default :func:`load_probe_frame` with the
        settings' pixel policy and working space (the bench passes frames held in memory).

    Notes
    -----
    The operations and their order per output are those of the serial loop; only where they
    run differs, so the textures and SH are bit-identical whatever ``overlap``.
    """
    configure_io_threads(settings.threads or usable_cpus())
    taps = _all_taps(capture, settings, indices, windows)
    with _Overlap(capture, settings, taps, expected_shape, read_frame or _decode, overlap) as work:
        return _produce(capture, settings, indices, taps, textures_dir, progress, frame_transform, work)


def _all_taps(capture: Capture, settings: TemporalSettings, indices: Sequence[int],
              windows: Mapping[int, Mapping[int, float]] | None) -> list[Mapping[int, float]]:
    n = len(capture.probe.frames)
    windows = windows or {}
    return [windows.get(t) or window_weights(settings.filter_kind, settings.filter_width, t, n) for t in indices]


def _produce(capture: Capture, settings: TemporalSettings, indices: Sequence[int], all_taps, textures_dir,
             progress, frame_transform, work: "_Overlap") -> list[FrameResult]:
    """The per-output loop: filter the window's unwarped sources, transform, SH, hand the
    texture to the encoder."""
    rotations = frame_rotations(capture)
    weight_w = _solid_angle_weights(settings.width)
    unwarped: dict[tuple[int, bytes], tuple[np.ndarray, np.ndarray]] = {}
    last_use: dict[int, int] = {}
    for pos, taps in enumerate(all_taps):
        for s in taps:
            last_use[s] = pos
    results = []
    scratch: dict[str, np.ndarray] = {}
    for pos, t in enumerate(indices):
        timings = dict.fromkeys(STAGES, 0.0)
        world_from_target = rotations[t] if settings.texture_frame == "probe" else np.eye(3)
        acc, valid, own = _filtered(capture, settings, t, pos, all_taps[pos], rotations, world_from_target,
                                    unwarped, last_use, work, timings, scratch)
        extra = None
        if frame_transform is not None:
            t0 = time.perf_counter()
            acc, extra = frame_transform(acc, t)
            timings["transform"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        sh = project_latlong(acc, settings.sh_order)
        timings["sh"] = time.perf_counter() - t0
        frame = capture.probe.frames[t]
        name = texture_name(frame)
        if own is None:
            raise ValueError(f"frame {frame}: its own source frame is not in its filter window")
        result = FrameResult(frame, name, sh, own[0], own[1], float((valid * weight_w).sum() / (4 * np.pi)),
                             float(acc.max(initial=0.0)), timings, extra)
        results.append(result)
        work.encode(None if textures_dir is None else Path(textures_dir) / name, acc, settings, timings, progress)
    work.finish()
    return results


def _filtered(capture: Capture, settings: TemporalSettings, t: int, pos: int, taps: Mapping[int, float],
              rotations: np.ndarray, world_from_target: np.ndarray, unwarped: dict, last_use: dict,
              work: "_Overlap", timings: dict, scratch: dict) -> tuple[np.ndarray, np.ndarray, tuple | None]:
    """Output ``t``'s weighted sum of its taps' unwarped sources, its validity, and its own
    source's (pixel report, digest); drops what no later output of the chunk needs."""
    acc = valid = own = None
    for s, w in sorted(taps.items()):
        source_from_target = rotations[s].T @ world_from_target
        key = (s, np.round(source_from_target, 9).tobytes())
        if key not in unwarped:
            img = work.decoded(s, timings)[0]
            t0 = time.perf_counter()
            unwarped[key] = _unwarp(capture, settings, img, source_from_target, s)
            timings["unwarp"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        image, vmask = unwarped[key]
        if len(taps) == 1:
            acc, valid = image, vmask
        elif acc is None:
            acc = np.multiply(image, np.float32(w))
            valid = np.multiply(vmask, np.float32(w))
        else:
            # a weighted sum of positive terms: float32 keeps ~1e-7 relative per term; the
            # products go through reused buffers (the same float32 operations, no new pages)
            acc += np.multiply(image, np.float32(w), out=_scratch(scratch, "image", image))
            valid += np.multiply(vmask, np.float32(w), out=_scratch(scratch, "valid", vmask))
        timings["filter"] += time.perf_counter() - t0
        if s == t:
            own = work.decoded(s, timings)[1:]
        if last_use[s] == pos:   # no later output of this chunk needs it
            work.drop(s)
            for k in [k for k in unwarped if k[0] == s]:
                del unwarped[k]
    if _premultiplied(capture):  # masked texels from the window's frames that saw them, else filled
        acc = fill_unmeasured(acc, valid)
    return acc, valid, own


def _scratch(buffers: dict[str, np.ndarray], name: str, like: np.ndarray) -> np.ndarray:
    """A reused buffer shaped and typed as ``like`` (made on first use)."""
    buf = buffers.get(name)
    if buf is None or buf.shape != like.shape or buf.dtype != like.dtype:
        buf = buffers[name] = np.empty_like(like)
    return buf


def _premultiplied(capture: Capture) -> bool:
    """Whether a frame's unwarped texels carry partial validity (a hold-out mask, a second view):
    the filter window then sums radiance x validity and divides by the summed validity."""
    return capture.probe.mask is not None or capture.probe.second_view is not None


def _unwarp(capture: Capture, settings: TemporalSettings, img: np.ndarray,
            source_from_target: np.ndarray, index: int) -> tuple[np.ndarray, np.ndarray]:
    """One decoded source frame (capture index ``index``) resampled into the target's frame,
    merged with its second view where the manifest has one: (image, validity)."""
    probe = capture.probe
    keep = probe_keep(capture, img.shape[:2])  # probe.mask: None without one
    if probe.projection == "mirrorball":
        u = unwarp_mirrorball(img, probe.mirrorball, settings.width, source_from_target=source_from_target,
                              supersample=settings.supersample, mask_polar_deg=settings.mask_polar_deg,
                              threads=settings.threads, keep=keep)
    else:
        u = resample_latlong(img, settings.width, source_from_target=source_from_target,
                             supersample=settings.supersample, threads=settings.threads, keep=keep)
    if probe.second_view is not None:  # the two-ball merge (usdibl.probe.views)
        u = with_second_view(capture, index, u, source_from_target, settings.width, supersample=settings.supersample,
                             mask_polar_deg=settings.mask_polar_deg, policy=settings.pixel_policy,
                             working_space=settings.working_space, threads=settings.threads)
    if _premultiplied(capture):  # the window sums what each frame measured (_filtered divides)
        return u.image * u.valid[..., None], u.valid
    return u.image, u.valid


class _Overlap:
    """The chunk's decoder and encoder: source frames decoded in the order the loop first
    needs them, up to :data:`DECODE_AHEAD` ahead, on one thread; textures encoded on another,
    at most :data:`ENCODE_BEHIND` behind. Serial (every call in turn, in this thread) when
    ``threads`` is False. Errors surface where the serial loop would meet them."""

    def __init__(self, capture: Capture, settings: TemporalSettings, all_taps, shape, read_frame: FrameReader,
                 threads: bool):
        self._capture, self._settings, self._read, self._shape = capture, settings, read_frame, shape
        self._order = list(dict.fromkeys(s for taps in all_taps for s in sorted(taps)))
        self._rank = {s: k for k, s in enumerate(self._order)}
        self._submitted = 0
        self._futures: dict[int, Future] = {}
        self._held: dict[int, tuple] = {}
        self._pending: deque = deque()
        self._decoder = ThreadPoolExecutor(1, "usdibl-decode") if threads else None
        self._encoder = ThreadPoolExecutor(1, "usdibl-encode") if threads else None

    def __enter__(self) -> "_Overlap":
        return self

    def __exit__(self, kind, exc, tb) -> None:
        # on an error: no more decodes; the textures already handed over are still written,
        # as the serial loop would have written them before meeting the error
        if self._decoder is not None:
            self._decoder.shutdown(wait=True, cancel_futures=kind is not None)
        if self._encoder is not None:
            self._encoder.shutdown(wait=True)
        self._held.clear()
        self._futures.clear()

    def _decode_task(self, s: int) -> tuple[tuple, float]:
        t0 = time.perf_counter()
        value = self._read(self._capture, s, self._settings, self._shape)
        if self._shape is None:
            self._shape = value[0].shape[:2]
            if self._capture.probe.projection == "mirrorball":
                check_ball_fits(self._capture, self._shape)
        return value, time.perf_counter() - t0

    def decoded(self, s: int, timings: dict[str, float]) -> tuple:
        """Source frame ``s``'s (pixels, pixel report, digest), decoding it if not held."""
        if s in self._held:
            return self._held[s]
        t0 = time.perf_counter()
        if self._decoder is None:
            value, seconds = self._decode_task(s)
        else:
            while self._submitted < len(self._order) and self._submitted <= self._rank[s] + DECODE_AHEAD:
                k = self._order[self._submitted]
                self._futures[k] = self._decoder.submit(self._decode_task, k)
                self._submitted += 1
            value, seconds = self._futures.pop(s).result()
            timings["decode_wait"] = timings.get("decode_wait", 0.0) + time.perf_counter() - t0
        timings["decode"] += seconds
        self._held[s] = value
        return value

    def drop(self, s: int) -> None:
        self._held.pop(s, None)

    def _encode_task(self, path: Path | None, image: np.ndarray, settings: TemporalSettings, timings: dict) -> None:
        t0 = time.perf_counter()
        if path is not None:   # the header names the working space's chromaticities
            write_latlong_texture(path, image, compression=settings.texture_compression,
                                  colour_space=settings.working_space)
        timings["encode"] = time.perf_counter() - t0

    def encode(self, path: Path | None, image: np.ndarray, settings: TemporalSettings, timings: dict,
               progress: Callable[[int], None] | None) -> None:
        """Write one texture (the encoder thread may still be writing the previous one)."""
        if self._encoder is None:
            self._encode_task(path, image, settings, timings)
            self._done(None, progress)
            return
        self._pending.append((self._encoder.submit(self._encode_task, path, image, settings,
                                                   timings), progress, timings))
        while len(self._pending) > ENCODE_BEHIND:
            self._done(*self._pending.popleft())

    def _done(self, future: Future | None, progress, timings: dict | None = None) -> None:
        if future is not None:
            t0 = time.perf_counter()
            future.result()
            timings["encode_wait"] = timings.get("encode_wait", 0.0) + time.perf_counter() - t0
        if progress is not None:
            progress(1)

    def finish(self) -> None:
        """Wait for the textures still being written."""
        while self._pending:
            self._done(*self._pending.popleft())


def _solid_angle_weights(width: int) -> np.ndarray:
    from ..probe.latlong import latlong_solid_angles

    return latlong_solid_angles(width, width // 2)
