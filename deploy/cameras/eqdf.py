"""EQDF depth frames, as `robot-worker camera-bridge` reads them from a camera source's stdout.

The format (robot-worker/src/camera/sidecar.rs): a 48-byte little-endian header, then the depths.

    magic b"EQDF", version u32 (1), width u32, height u32, fx fy cx cy f32 (pixels),
    capture time u64 (ns since the Unix epoch on this host; 0: the bridge stamps the receipt),
    encoding u32 (1: u16 depths x scale, 2: f32 depths in metres), scale f32 (metres per unit)

Depths are z-depths along the optical axis, row-major; 0 or NaN is no depth. At most
640 x 480 pixels. Write frames only to stdout; log to stderr.
"""

import struct
import sys
import time
from array import array

MAGIC = b"EQDF"
VERSION = 1
U16 = 1
F32 = 2
MAX_PIXELS = 640 * 480
_HEADER = struct.Struct("<4sIIIffffQIf")
assert _HEADER.size == 48


def frame_bytes(width, height, fx, fy, cx, cy, depth, encoding=U16, scale=0.001, capture_ns=None):
    """One frame: `depth` is a flat sequence of width * height values, u16 units for U16 or
    metres for F32, or those values already packed as native-endian bytes (the fast path).
    `capture_ns` defaults to now."""
    if width * height > MAX_PIXELS:
        raise ValueError(f"{width}x{height} is more than {MAX_PIXELS} pixels: downscale")
    if encoding not in (U16, F32):
        raise ValueError(f"encoding {encoding}: use eqdf.U16 or eqdf.F32")
    values = array("H" if encoding == U16 else "f", depth)
    if len(values) != width * height:
        raise ValueError(f"{len(values)} depths for a {width}x{height} frame")
    if sys.byteorder != "little":
        values.byteswap()
    stamp = time.time_ns() if capture_ns is None else capture_ns
    head = _HEADER.pack(MAGIC, VERSION, width, height, fx, fy, cx, cy, stamp, encoding,
                        scale if encoding == U16 else 1.0)
    return head + values.tobytes()


class FrameWriter:
    """Writes frames to a binary stream (stdout by default) and flushes each one."""

    def __init__(self, out=None):
        self.out = out if out is not None else sys.stdout.buffer

    def write(self, *args, **kwargs):
        self.out.write(frame_bytes(*args, **kwargs))
        self.out.flush()
