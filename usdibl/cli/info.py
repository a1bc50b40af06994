"""``usdibl info``: what is installed underneath, and the machine, for a bug report or a farm log.

Each version is read from the library itself where it says (``pxr.Usd.GetVersion`` through :mod:`usdibl.usd.version`,
``OpenImageIO.VERSION_STRING``, ``PyOpenColorIO.GetVersion``, the native core's OpenVDB, the
Embree library embreex bundles, asked through its C API), else from the installed package's
metadata; a library that cannot be imported is listed as ``null`` with the reason, never a
crash (``info`` is what a user runs when something is broken).
"""
from __future__ import annotations

import argparse
import ctypes
import importlib
import importlib.metadata
import importlib.util
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any, Callable

__all__ = ["collect_info", "add_parsers", "LIBRARIES"]

#: Embree's RTC_DEVICE_PROPERTY_VERSION (rtcore_device.h): the version as MAJOR*10000 + MINOR*100 + PATCH.
_RTC_DEVICE_PROPERTY_VERSION = 0


def _usd() -> str:
    from ..usd.version import usd_version

    return usd_version()


def _oiio() -> str:
    import OpenImageIO

    return str(OpenImageIO.VERSION_STRING)


def _ocio() -> str:
    import PyOpenColorIO

    return str(PyOpenColorIO.GetVersion())


def _openvdb() -> str:
    from .. import _native

    return str(_native.openvdb_version)


def _embree() -> str:
    """The Embree library that embreex loads (its bundled copy), asked through rtcGetDeviceProperty."""
    import embreex

    folder = Path(embreex.__file__).resolve().parent
    libs = sorted((folder.parent / f"{folder.name}.libs").glob("libembree*.so*")) + sorted(folder.glob("libembree*"))
    pkg = importlib.metadata.version("embreex")
    if not libs:
        return f"embreex {pkg} (Embree library version not readable)"
    lib = ctypes.CDLL(str(libs[0]))
    lib.rtcNewDevice.restype = ctypes.c_void_p
    lib.rtcNewDevice.argtypes = [ctypes.c_char_p]
    lib.rtcGetDeviceProperty.restype = ctypes.c_ssize_t
    lib.rtcGetDeviceProperty.argtypes = [ctypes.c_void_p, ctypes.c_int]
    lib.rtcReleaseDevice.argtypes = [ctypes.c_void_p]
    device = lib.rtcNewDevice(None)
    try:
        v = int(lib.rtcGetDeviceProperty(device, _RTC_DEVICE_PROPERTY_VERSION))
    finally:
        lib.rtcReleaseDevice(device)
    return f"{v // 10000}.{v // 100 % 100}.{v % 100} (embreex {pkg})"


def _package(dist: str, module: str | None = None) -> Callable[[], str]:
    """The installed distribution's version, once its module is found on the path (found, not
    imported: colour-science takes over a second to import, with matplotlib)."""
    def read() -> str:
        if module is not None and importlib.util.find_spec(module) is None:
            raise ImportError(f"no module named {module!r} (the {dist} distribution is listed but not importable)")
        return importlib.metadata.version(dist)

    return read


#: What ``info`` lists: name -> how its version is read.
LIBRARIES: dict[str, Callable[[], str]] = {
    "USD": _usd,
    "OpenImageIO": _oiio,
    "OpenColorIO": _ocio,
    "OpenVDB": _openvdb,
    "Embree": _embree,
    "xatlas": _package("xatlas", "xatlas"),
    "pycolmap": _package("pycolmap", "pycolmap"),
    "colour-science": _package("colour-science", "colour"),
    "numpy": _package("numpy", "numpy"),
}


def _version(read: Callable[[], str]) -> tuple[str | None, str | None]:
    try:
        return read(), None
    except Exception as e:  # noqa: BLE001 - info reports whatever is broken, and goes on
        return None, f"{type(e).__name__}: {e}"


def collect_info() -> dict[str, Any]:
    """The versions and the machine, as one JSON-ready dict."""
    from .. import __version__, schema_plugin_dir
    from ..resources import available_memory_bytes, usable_cpus

    versions: dict[str, str | None] = {"usdibl": __version__}
    problems: dict[str, str] = {}
    for name, read in LIBRARIES.items():
        versions[name], why = _version(read)
        if why:
            problems[name] = why
    versions["Python"] = platform.python_version()
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") if hasattr(os, "sysconf") else None
    return {"versions": versions, "unavailable": problems,
            "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "usable_cpus": usable_cpus(),
                        "memory_bytes": total, "available_memory_bytes": available_memory_bytes()},
            "python": sys.executable, "schemas": str(schema_plugin_dir())}


def _cmd_info(args: argparse.Namespace) -> int:
    from .args import format_bytes

    info = collect_info()
    if args.json:
        print(json.dumps(info))
        return 0
    for name, v in info["versions"].items():
        print(f"{name:<15} {v if v is not None else 'unavailable: ' + info['unavailable'][name]}")
    m = info["machine"]
    mem = "unknown" if m["memory_bytes"] is None else format_bytes(m["memory_bytes"])
    print(f"{'CPUs':<15} {m['usable_cpus']} usable of {m['cpus']}")
    print(f"{'memory':<15} {format_bytes(m['available_memory_bytes'])} available of {mem}")
    print(f"{'platform':<15} {m['platform']}")
    print(f"{'schemas':<15} {info['schemas']}")
    return 0


def add_parsers(sub: Any) -> None:
    """Add ``info`` to the ``usdibl`` sub-command parser."""
    p = sub.add_parser("info", help="versions of usdibl and the libraries underneath, CPUs and memory",
                       description="List the versions of usdibl, USD, OpenImageIO, OpenColorIO, OpenVDB (through "
                                   "the native core), Embree, xatlas, pycolmap, colour-science, numpy and Python, "
                                   "the usable CPUs and the memory, and where the schema plugin is.")
    p.add_argument("--json", action="store_true", help="one JSON object: versions, unavailable, machine")
    p.set_defaults(func=_cmd_info)
