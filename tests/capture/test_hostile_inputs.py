"""Hostile and odd capture input (issue 16): one row per case, each a one-line typed error
naming the file (and field), no hang, nothing allocated per frame before the checks.
"""
import json
import logging
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from usdibl.capture.frames import check_frames_exist, missing_frames, read_image, write_exr
from usdibl.capture.manifest import MANIFEST_MAX_BYTES, _resolve_images, load_capture
from usdibl.errors import CaptureError, FrameError


def _manifest(**top) -> dict:
    d = {"usdibl_capture": 1, "name": "shot", "up_axis": "Y", "meters_per_unit": 1.0,
         "color_space": "lin_rec709_scene", "fps": 25.0,
         "probe": {"projection": "latlong", "images": "probe/probe.####.exr", "frames": [1, 4]}, "cameras": []}
    d.update(top)
    return d


def _probe(**probe) -> dict:
    d = _manifest()
    d["probe"].update(probe)
    return d


def _json(data) -> bytes:
    return json.dumps(data).encode()


def _text(text: str, encoding: str = "utf-8") -> bytes:
    return text.encode(encoding)


def _nested(depth: int) -> bytes:
    return ('{"usdibl_capture": 1, "x": ' + "[" * depth + "]" * depth + "}").encode()


def _dup_key() -> bytes:
    return b'{"usdibl_capture": 1, "fps": 25, "fps": 24, "probe": {}}'


# (id, manifest bytes or a maker of the manifest path, the substrings the one line must hold)
MANIFEST_ROWS = [
    ("dev-zero", lambda tmp: Path("/dev/zero"), ["/dev/zero", "is a character device, not a regular file"]),
    ("fifo", lambda tmp: _fifo(tmp / "capture.json"), ["capture.json", "is a FIFO (named pipe), not a regular file"]),
    ("folder-without-manifest", lambda tmp: tmp, ["capture.json", "manifest not found"]),
    ("capture-json-is-a-directory", lambda tmp: ((tmp / "capture.json").mkdir(), tmp)[1],
     ["capture.json", "is a directory, not a regular file"]),
    ("too-large", lambda tmp: _sparse(tmp / "capture.json", MANIFEST_MAX_BYTES + 1), ["larger than 64 MiB"]),
    ("latin-1", _text(json.dumps(_manifest(name="Café")).replace("\\u00e9", "é"), "latin-1"),
     ["not UTF-8", "byte 0xe9", "latin-1"]),
    ("utf-16", _text(json.dumps(_manifest()), "utf-16"), ["is UTF-16", "manifests are UTF-8"]),
    ("utf-16-no-bom", _text(json.dumps(_manifest()), "utf-16-le"), ["not UTF-8", "UTF-16 or UTF-32 without"]),
    ("utf-32", _text(json.dumps(_manifest()), "utf-32"), ["is UTF-32"]),
    ("nested-5000-deep", _nested(5000), ["nested too deeply"]),
    ("5000-digit-integer", b'{"usdibl_capture": 1, "fps": ' + b"7" * 5000 + b"}", ["not a manifest", "digits"]),
    ("4000-digit-integer-fps", b'{"usdibl_capture": 1, "fps": ' + b"7" * 4000 + b"}",
     ["'fps'", "4000-digit integer is out of range"]),
    ("duplicate-key", _dup_key(), ["duplicate key 'fps'"]),
    ("frame-name-over-255-bytes", _json(_probe(images="p" * 300 + ".####.exr")), ["'probe.images'", "at most 255"]),
    ("image-list-name-over-255-bytes", _json(_probe(images=["é" * 130 + ".exr"], frames=None)),
     ["'probe.images'", "264 bytes"]),
    ("camera-image-name-over-255-bytes", _json(_manifest(cameras=[{"image": "c" * 256 + ".exr", "width": 2,
                                                                   "height": 2, "fx": 1, "fy": 1, "cx": 0, "cy": 0,
                                                                   "world_from_camera": np.eye(4).tolist()}])),
     ["'cameras[0].image'", "260 bytes"]),
    ("frames-1-1e9-float", _json(_probe(frames=[1, 1e9])), ["'probe.frames'", "integers"]),
    ("frames-1-1e9", _json(_probe(frames=[1, 10 ** 9])), ["'probe.frames'", "1000000000 frames (about 400 GB to list)", "at most 1000000"]),
    ("frames-5000-digits", b'{"usdibl_capture": 1, "probe": {"projection": "latlong", "images": "a.####.exr", '
                           b'"frames": [1, 1' + b"0" * 4000 + b"]}}", ["'probe.frames'", "<4001-digit integer> frames (about 10^4002 bytes"]),
    ("frames-span-4301-digits", b'{"usdibl_capture": 1, "probe": {"projection": "latlong", "images": "a.####.exr", '
                                b'"frames": [-' + b"9" * 4300 + b", " + b"9" * 4300 + b"]}}",
     ["'probe.frames'", "<4301-digit integer> frames"]),
    ("printf-width-999999999", _json(_probe(images="probe.%0999999999d.exr")),
     ["'probe.images'", "wider than a file name"]),
    ("hash-width-300", _json(_probe(images="probe." + "#" * 300 + ".exr")), ["'probe.images'", "300 '#'"]),
    ("meters-per-unit-infinity", b'{"usdibl_capture": 1, "meters_per_unit": Infinity}',
     ["'meters_per_unit'", "finite"]),
    ("meters-per-unit-1e300", _json(_manifest(meters_per_unit=1e300)), ["'meters_per_unit'", "[1e-06, 1e+06]"]),
    ("fps-1e308", _json(_manifest(fps=1e308)), ["'fps'", "[0.001, 10000]"]),
    ("fps-nan", b'{"usdibl_capture": 1, "fps": NaN}', ["'fps'", "finite"]),
    ("radius-infinity", _json(_probe(projection="mirrorball", mirrorball={"center_px": [1, 1], "radius_px": 1e999})),
     ["'probe.mirrorball.radius_px'", "finite"]),
    ("centre-nan", b'{"usdibl_capture": 1, "probe": {"projection": "mirrorball", "images": "a.####.exr", '
                   b'"frames": [1, 1], "mirrorball": {"center_px": [NaN, 1], "radius_px": 1}}}',
     ["'probe.mirrorball.center_px'", "finite"]),
    ("camera-width-1e12", _json(_manifest(cameras=[{"image": "c.exr", "width": 10 ** 12, "height": 2, "fx": 1,
                                                    "fy": 1, "cx": 0, "cy": 0,
                                                    "world_from_camera": np.eye(4).tolist()}])),
     ["'cameras[0]'", "at most 65536"]),
]


def _fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def _sparse(path: Path, size: int) -> Path:
    with open(path, "wb") as f:
        f.truncate(size)
    return path


def _load_bounded(path: Path, seconds: float = 20.0):
    """load_capture in a thread: (the exception or capture, seconds taken); fails on a hang."""
    box = {}

    def run():
        try:
            box["value"] = load_capture(path)
        except BaseException as e:  # noqa: BLE001 - handed to the test
            box["value"] = e

    t0 = time.perf_counter()
    th = threading.Thread(target=run, daemon=True)
    th.start()
    th.join(seconds)
    assert not th.is_alive(), f"load_capture({path}) still running after {seconds} s"
    return box["value"], time.perf_counter() - t0


@pytest.mark.parametrize("make,needles", [r[1:] for r in MANIFEST_ROWS], ids=[r[0] for r in MANIFEST_ROWS])
def test_hostile_manifest_is_one_line_capture_error(tmp_path, make, needles):
    if isinstance(make, bytes):
        path = tmp_path / "capture.json"
        path.write_bytes(make)
    else:
        path = make(tmp_path)
    err, _ = _load_bounded(path)
    assert isinstance(err, CaptureError), repr(err)
    msg = str(err)
    assert "\n" not in msg and len(msg) < 400, msg
    where = path / "capture.json" if path.is_dir() else path
    assert msg.startswith(f"{where}: "), msg
    for needle in needles:
        assert needle in msg, (needle, msg)


def test_utf8_bom_is_accepted(tmp_path):
    path = tmp_path / "capture.json"
    path.write_bytes(b"\xef\xbb\xbf" + json.dumps(_manifest(name="Café")).encode())
    cap = load_capture(path)
    assert cap.name == "Café" and cap.probe.frames == (1, 2, 3, 4)


def test_unknown_keys_warn_with_the_closest_known_key(tmp_path, caplog):
    d = _manifest()
    d["frame_rate"] = 24
    d["metres_per_unit"] = 0.01
    d["probe"]["frame"] = [1, 2]
    path = tmp_path / "capture.json"
    path.write_text(json.dumps(d))
    with caplog.at_level(logging.WARNING, logger="usdibl.capture.manifest"):
        cap = load_capture(path)
    assert cap.meters_per_unit == 1.0 and cap.probe.frames == (1, 2, 3, 4)   # nothing taken from them
    warned = [r.getMessage() for r in caplog.records]
    assert any("unknown key 'metres_per_unit' ignored (did you mean 'meters_per_unit'?)" in m for m in warned), warned
    assert any("unknown key 'probe.frame' ignored (did you mean 'probe.frames'?)" in m for m in warned), warned
    assert any("unknown key 'frame_rate' ignored" in m and str(path) in m for m in warned), warned
    assert len(warned) == 3


def test_missing_fps_is_an_explicit_logged_default(tmp_path, caplog):
    d = _manifest()
    del d["fps"]
    path = tmp_path / "capture.json"
    path.write_text(json.dumps(d))
    with caplog.at_level(logging.WARNING, logger="usdibl.capture.manifest"):
        cap = load_capture(path)
    assert cap.fps == 25.0
    assert [r.getMessage() for r in caplog.records] == [
        f"{path}: no 'fps' in the manifest; assuming 25 fps (write the camera's frame rate as fps)"]


def test_many_missing_frames_are_reported_quickly(tmp_path, monkeypatch):
    # [1001, 101000]: a resolve() and a stat per frame took 9 s here (89 s for a million frames);
    # now one resolve and one os.scandir per folder
    (tmp_path / "probe").mkdir()
    write_exr(tmp_path / "probe" / "probe.1001.exr", np.ones((2, 4, 3), np.float32))
    path = tmp_path / "capture.json"
    path.write_text(json.dumps(_probe(frames=[1001, 101000])))
    calls = {"resolve": 0, "scandir": 0, "is_file": 0}

    def counting(name, fn):
        def wrapper(*a, **k):
            calls[name] += 1
            return fn(*a, **k)
        return wrapper

    monkeypatch.setattr(Path, "resolve", counting("resolve", Path.resolve))
    monkeypatch.setattr(Path, "is_file", counting("is_file", Path.is_file))
    monkeypatch.setattr(os, "scandir", counting("scandir", os.scandir))
    t0 = time.perf_counter()
    cap = load_capture(path)
    first, count = missing_frames(cap)
    took = time.perf_counter() - t0
    assert len(cap.probe.images) == 100_000 and cap.probe.images[5] == (tmp_path / "probe/probe.1006.exr").resolve()
    assert count == 99_999 and [p.name for p in first] == [f"probe.{f}.exr" for f in range(1002, 1007)]
    assert calls == {"resolve": 3, "scandir": 2, "is_file": 0}, calls   # manifest, capture path, the folder
    with pytest.raises(FrameError) as err:
        check_frames_exist(cap, range(1, 10))
    assert str(err.value) == (f"{tmp_path.resolve()}/probe/probe.1002.exr: frame not found (and 8 more: "
                              f"probe.1003.exr, probe.1004.exr, probe.1005.exr, probe.1006.exr, ...) "
                              f"(capture {path.resolve()})")
    check_frames_exist(cap, [0])
    assert took < 20, took   # about 2 s on a loaded 2-core machine


def test_resolving_frames_once_per_folder_gives_the_same_paths(tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    (real / "a.0001.exr").write_bytes(b"x")
    (real / "target.exr").write_bytes(b"x")
    os.symlink(real / "target.exr", real / "a.0002.exr")          # a frame that is a link
    os.symlink(real, tmp_path / "linked")                          # a folder that is a link
    rel = ["linked/a.0001.exr", "linked/a.0002.exr", "linked/a.0003.exr", "real/../real/a.0001.exr",
           "nowhere/a.0001.exr", "linked/..", "/abs/x.exr"]
    assert _resolve_images(tmp_path, rel) == tuple((tmp_path / r).resolve() for r in rel)
    assert _resolve_images(tmp_path, rel)[1] == real / "target.exr"


# ---------------------------------------------------------------------------------------------
# frames: channel layouts, encodings, windows


def _write(path: Path, pixels: np.ndarray, names, fmt: str = "float", window=None) -> Path:
    h, w, c = pixels.shape
    spec = oiio.ImageSpec(w, h, c, fmt)
    spec.channelnames = tuple(names)
    if window is not None:  # (data x, data y, display width, display height)
        spec.x, spec.y = window[0], window[1]
        spec.full_x, spec.full_y, spec.full_width, spec.full_height = 0, 0, window[2], window[3]
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec), oiio.geterror()
    assert out.write_image(pixels)
    out.close()
    return path


def _planes(*values: float, shape=(4, 6)) -> np.ndarray:
    return np.stack([np.full(shape, v, np.float32) for v in values], axis=-1)


def test_luminance_with_alpha_reads_as_grey_and_says_so(tmp_path, caplog):
    p = _write(tmp_path / "ya.exr", _planes(2.0, 0.25), ["Y", "A"])
    with caplog.at_level(logging.INFO, logger="usdibl.io.images"):
        img = read_image(p)
    assert img.shape == (4, 6, 3) and np.all(img == 2.0)             # not R=Y, G=alpha, B=0
    assert [r.getMessage() for r in caplog.records] == [f"{p}: grey RGB from Y (dropped A)"]


def test_rgb_found_by_name_not_position(tmp_path, caplog):
    p = _write(tmp_path / "layer.exr", _planes(9.0, 1.0, 2.0, 3.0, 0.5),
               ["Z", "beauty.R", "beauty.G", "beauty.B", "A"])
    with caplog.at_level(logging.INFO, logger="usdibl.io.images"):
        img = read_image(p)
    assert np.all(img[0, 0] == [1.0, 2.0, 3.0])
    assert "RGB from channels beauty.R, beauty.G, beauty.B (dropped A, Z)" in caplog.text
    bgr = _write(tmp_path / "bgr.exr", _planes(3.0, 2.0, 1.0), ["B", "G", "R"])   # stored B, G, R
    assert np.all(read_image(bgr)[1, 1] == [1.0, 2.0, 3.0])


@pytest.mark.parametrize("name,pixels,names,fmt,needle", [
    ("xyz.exr", _planes(1, 2, 3), ["X", "Y", "Z"], "float", "channels (X, Y, Z) hold no R, G, B"),
    ("rg.exr", _planes(1, 2), ["R", "G"], "float", "channels (R, G) hold no R, G, B"),
    ("depth.exr", _planes(1), ["Z"], "float", "channels (Z) hold no R, G, B"),
    ("two-layers.exr", _planes(1, 2, 3, 4, 5, 6), ["a.R", "a.G", "a.B", "b.R", "b.G", "b.B"], "float",
     "no single layer's"),
    ("srgb8.png", (_planes(10, 20, 30)).astype(np.uint8), ["R", "G", "B"], "uint8",
     "uint8 integer pixels: a display-referred integer image is not radiance"),
    ("srgb16.tif", (_planes(10, 20, 30)).astype(np.uint16), ["R", "G", "B"], "uint16", "uint16 integer pixels"),
    ("photo.jpg", (_planes(10, 20, 30)).astype(np.uint8), ["R", "G", "B"], "uint8", "float EXR, HDR or float TIFF"),
])
def test_frames_that_are_not_radiance_are_refused(tmp_path, name, pixels, names, fmt, needle):
    p = _write(tmp_path / name, pixels, names, fmt)
    with pytest.raises(FrameError) as err:
        read_image(p, layout="radiance")              # as probe frames are read (load_probe_frame)
    msg = str(err.value)
    assert msg.startswith(f"{p}: ") and needle in msg and "\n" not in msg, msg
    if fmt != "float":                                # integer RGB is refused in every layout but "stored"
        with pytest.raises(FrameError, match="integer"):
            read_image(p)
        assert read_image(p, layout="stored").shape == (4, 6, 3)


def test_data_textures_are_read_as_stored_in_auto_layout(tmp_path, caplog):
    # usdibl's own confidence textures: channels (count, mask, observed), read positionally and said so
    p = _write(tmp_path / "farfield.confidence.exr", _planes(4.0, 1.0, 0.5), ["count", "mask", "observed"])
    with caplog.at_level(logging.INFO, logger="usdibl.io.images"):
        img = read_image(p)
    assert np.all(img[2, 3] == [4.0, 1.0, 0.5])
    assert f"{p}: channels (count, mask, observed) are not R, G, B or Y: read as stored" in caplog.text
    with pytest.raises(FrameError, match="cannot tell which channels are radiance"):
        read_image(p, layout="radiance")
    with pytest.raises(ValueError, match="layout must be one of"):
        read_image(p, layout="rgb")


def test_overscan_data_window_is_cropped_to_display_coordinates(tmp_path, caplog):
    # an 8x6 display window; the data window is 12x10 starting at (-2, -2): 2 px of overscan each side
    data = np.zeros((10, 12, 3), np.float32)
    data[2 + 3, 2 + 5] = 7.0                                        # display pixel (x=5, y=3)
    p = _write(tmp_path / "overscan.exr", data, ["R", "G", "B"], window=(-2, -2, 8, 6))
    with caplog.at_level(logging.WARNING, logger="usdibl.io.images"):
        img = read_image(p)
    assert img.shape == (6, 8, 3) and np.all(img[3, 5] == 7.0) and img.sum() == 21.0
    assert "72 data pixels outside it cropped, 0 display pixels without data" in caplog.text


def test_small_data_window_is_placed_and_the_rest_left_to_the_pixel_policy(tmp_path, caplog):
    from usdibl.capture.frames import apply_pixel_policy

    p = _write(tmp_path / "crop.exr", np.full((2, 3, 3), 5.0, np.float32), ["R", "G", "B"], window=(4, 1, 8, 6))
    with caplog.at_level(logging.WARNING, logger="usdibl.io.images"):
        img = read_image(p)
    assert img.shape == (6, 8, 3) and np.all(img[1:3, 4:7] == 5.0)
    assert np.isnan(img).sum() == (48 - 6) * 3
    assert "0 data pixels outside it cropped, 42 display pixels without data set to NaN" in caplog.text
    fixed, report = apply_pixel_policy(img, "repair", str(p))
    assert report.nan == 42 * 3 and np.isfinite(fixed).all() and fixed[0, 0, 0] == 0.0 and fixed[0, 5, 0] == 5.0
    with pytest.raises(FrameError, match="126 NaN"):
        apply_pixel_policy(img, "reject", str(p))


def test_openimageio_errors_of_several_lines_become_one(tmp_path):
    good = write_exr(tmp_path / "good.exr", np.ones((8, 8, 3), np.float32)).read_bytes()
    bad = tmp_path / "header.exr"
    bad.write_bytes(good[:100])                  # OpenEXR reports this in three lines, two the same
    with pytest.raises(FrameError) as err:
        read_image(bad)
    msg = str(err.value)
    assert msg.startswith(f"{bad}: cannot open image (") and "\n" not in msg, msg
    assert msg.count("End of file attempting to read header") == 1 and "EXR_ERR_FILE_BAD_HEADER" in msg, msg


def test_fifo_frame_is_refused_not_waited_on(tmp_path):
    p = _fifo(tmp_path / "probe.0001.exr")
    with pytest.raises(FrameError, match=r"probe.0001.exr: frame is a FIFO \(named pipe\), not a regular file"):
        read_image(p)


# ---------------------------------------------------------------------------------------------
# writing: a file-size limit must end the write with one line, not deadlock

_FSIZE_SCRIPT = """
import os, resource, signal, sys
import numpy as np
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))
from usdibl.capture.frames import write_exr, write_latlong_texture
from usdibl.errors import FrameError
img = np.random.default_rng(0).random((128, 256, 3)).astype(np.float32)
for fn, name in ((write_latlong_texture, "t.exr"), (write_exr, "s.exr")):
    try:
        fn(os.path.join(sys.argv[1], name), img)
        print("WROTE", name)
    except FrameError as e:
        print("ERR", e)
"""


def test_file_size_limit_fails_the_texture_write_in_one_line(tmp_path):
    res = subprocess.run([sys.executable, "-c", _FSIZE_SCRIPT, str(tmp_path)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines == [
        f"ERR {tmp_path}/t.exr: cannot write texture level 0 (File too large: the process's file-size limit "
        f"(RLIMIT_FSIZE) of 20000 bytes was reached)",
        f"ERR {tmp_path}/s.exr: write failed (File too large: the process's file-size limit (RLIMIT_FSIZE) of "
        f"20000 bytes was reached)"], res.stdout + res.stderr
    assert os.listdir(tmp_path) == []                                # nothing left behind


_DISK_FULL_SCRIPT = """
import os, sys
import numpy as np
from usdibl.capture.frames import write_exr, write_latlong_texture
from usdibl.errors import FrameError
img = np.random.default_rng(0).random((128, 256, 3)).astype(np.float32)
for fn, name in ((write_latlong_texture, "t.exr"), (write_exr, "s.exr")):
    try:
        fn(os.path.join(sys.argv[1], name), img)
        print("WROTE", name)
    except FrameError as e:
        print("ERR", e)
print(sorted(os.listdir(sys.argv[1])))
"""


def test_full_disk_fails_the_texture_write_in_one_line(tmp_path):
    # a 64 KiB tmpfs in a private mount namespace (needs unshare -m and mount rights)
    mnt = tmp_path / "small"
    mnt.mkdir()
    inner = f"mount -t tmpfs -o size=64k tmpfs {mnt} && exec {sys.executable} -c \"$0\" {mnt}"
    try:
        res = subprocess.run(["unshare", "-m", "sh", "-c", inner, _DISK_FULL_SCRIPT], capture_output=True, text=True,
                             timeout=120)
    except FileNotFoundError:
        pytest.skip("no unshare(1) on this machine to make a small private tmpfs")
    if res.returncode != 0 and ("mount" in res.stderr or "unshare" in res.stderr):
        pytest.skip(f"cannot mount a private tmpfs here: {res.stderr.strip()[:200]}")
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines() == [
        f"ERR {mnt}/t.exr: cannot write texture level 0 (No space left on device (0 bytes free))",
        f"ERR {mnt}/s.exr: write failed (No space left on device (0 bytes free))",
        "[]"], res.stdout + res.stderr
