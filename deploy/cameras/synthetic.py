#!/usr/bin/env python3
"""A camera source without a camera: renders one `[[cameras]]` entry of a robot.toml looking
at a floor with cubes on it, and writes the depth frames as EQDF to stdout. It tries the camera
bridge, the bus and the fusion without hardware, and the tests use it.

As the bridge's source (robot.toml: source = "python3 deploy/cameras/synthetic.py --floor-z
-0.10 --cube=-0.5,-0.2,0.05"), the camera's pose comes from the environment the bridge sets
($EQUILOOP_CAMERA_ROTATION, $EQUILOOP_CAMERA_POSITION). By hand, it comes from a config:

    python3 deploy/cameras/synthetic.py --config deploy/robot.toml --camera structure \
        --cube=-0.5,-0.2,0.05 --fps 10 > frames.eqdf

Pure Python, no numpy; --config needs Python 3.11 (tomllib).
"""

import argparse
import math
import os
import sys
import time
from array import array

import eqdf


def parse_floats(text, n, what):
    values = [float(v) for v in text.split(",")]
    if len(values) != n:
        raise SystemExit(f"synthetic.py: {what} needs {n} comma-separated numbers, got {text!r}")
    return values


def ray_depth(origin, d, floor_z, cubes):
    """Distance along d (whose camera-z component is 1, so this is the z-depth) to the first
    surface: the floor plane or an axis-aligned cube resting on it; 0 when nothing is hit."""
    best = math.inf
    if d[2] < -1e-9:
        t = (floor_z - origin[2]) / d[2]
        if t > 0:
            best = t
    for cx, cy, side in cubes:
        lo = (cx - side / 2, cy - side / 2, floor_z)
        hi = (cx + side / 2, cy + side / 2, floor_z + side)
        t0, t1 = 0.0, best
        for a in range(3):
            if abs(d[a]) < 1e-12:
                if not lo[a] <= origin[a] <= hi[a]:
                    t0, t1 = 1.0, 0.0
                    break
                continue
            ta, tb = (lo[a] - origin[a]) / d[a], (hi[a] - origin[a]) / d[a]
            t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
        if t0 <= t1 and t0 > 0:
            best = t0
    return 0.0 if math.isinf(best) else best


def render(rot, pos, width, height, fx, fy, cx, cy, floor_z, cubes):
    depth = []
    for v in range(height):
        for u in range(width):
            x, y = (u - cx) / fx, (v - cy) / fy
            # Column j of the rotation is camera axis j in base coordinates.
            d = [rot[i][0] * x + rot[i][1] * y + rot[i][2] for i in range(3)]
            depth.append(ray_depth(pos, d, floor_z, cubes))
    return depth


def pose_from_env():
    """The (rotation rows, position) the bridge put in the environment, or None."""
    rot, pos = os.environ.get("EQUILOOP_CAMERA_ROTATION"), os.environ.get("EQUILOOP_CAMERA_POSITION")
    if rot is None or pos is None:
        return None
    r = parse_floats(rot, 9, "$EQUILOOP_CAMERA_ROTATION")
    return [r[0:3], r[3:6], r[6:9]], parse_floats(pos, 3, "$EQUILOOP_CAMERA_POSITION")


def load_config(path):
    try:
        import tomllib
    except ModuleNotFoundError:
        raise SystemExit("synthetic.py: --config needs Python 3.11 or newer (tomllib), this is "
                         f"{sys.version.split()[0]}; under the bridge, leave --config out and "
                         "pass --floor-z") from None
    with open(path, "rb") as f:
        return tomllib.load(f)


def pose_from_config(config, path, name):
    cams = {c["name"]: c for c in config["cameras"]}
    if name not in cams:
        raise SystemExit(f"synthetic.py: camera {name!r} is not in {path} "
                         f"(it has {', '.join(cams)}): pass --camera NAME")
    ext = cams[name]["extrinsics"]
    return ext["rotation"], ext["position"]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", help="robot.toml with the [[cameras]] entry (default: the pose "
                   "from the bridge's environment, and --floor-z)")
    p.add_argument("--camera", default=os.environ.get("EQUILOOP_CAMERA_NAME"))
    p.add_argument("--width", type=int, default=160)
    p.add_argument("--height", type=int, default=120)
    p.add_argument("--fx", type=float, default=120.0, help="focal length, pixels (fy = fx)")
    p.add_argument("--floor-z", type=float, help="the floor's base-frame z (default: the config's env.floor_z)")
    p.add_argument("--cube", action="append", default=[], help="x,y,side (metres), as --cube=X,Y,S; repeatable")
    p.add_argument("--fps", type=float, default=10.0)
    p.add_argument("--frames", type=int, default=0, help="stop after this many (0: never)")
    p.add_argument("--encoding", choices=["u16", "f32"], default="u16")
    p.add_argument("--clock-offset-s", type=float, default=0.0,
                   help="shift the capture times (to try the bridge's clock check)")
    args = p.parse_args()
    config = None if args.config is None else load_config(args.config)
    # Under the bridge its pose is the truth: the bridge stamps those extrinsics on the frames.
    pose = pose_from_env()
    if pose is None and config is not None:
        pose = pose_from_config(config, args.config, args.camera)
    if pose is None:
        raise SystemExit("synthetic.py: no camera pose: pass --config robot.toml, or run it as "
                         "a camera-bridge source (which sets $EQUILOOP_CAMERA_ROTATION and "
                         "$EQUILOOP_CAMERA_POSITION)")
    if args.floor_z is not None:
        floor_z = args.floor_z
    elif config is not None:
        floor_z = config["env"]["floor_z"]
    else:
        raise SystemExit("synthetic.py: pass --floor-z (the floor's base-frame z, robot.toml's "
                         "env.floor_z) or --config")
    cubes = [parse_floats(c, 3, "--cube") for c in args.cube]
    w, h, fx = args.width, args.height, args.fx
    cx, cy = (w - 1) / 2, (h - 1) / 2
    metres = render(*pose, w, h, fx, fx, cx, cy, floor_z, cubes)
    # The image is the same every frame: packed once, so a frame costs only its write.
    if args.encoding == "u16":
        depth = array("H", [min(65535, round(m * 1000)) for m in metres]).tobytes()
        enc, scale = eqdf.U16, 0.001
    else:
        depth, enc, scale = array("f", metres).tobytes(), eqdf.F32, 1.0
    print(f"synthetic camera {args.camera}: {w}x{h}, {len(cubes)} cube(s), {args.fps} fps",
          file=sys.stderr)
    out = eqdf.FrameWriter()
    sent = 0
    while args.frames == 0 or sent < args.frames:
        start = time.monotonic()
        stamp = time.time_ns() + int(args.clock_offset_s * 1e9)
        try:
            out.write(w, h, fx, fx, cx, cy, depth, enc, scale, capture_ns=stamp)
        except BrokenPipeError:
            return
        sent += 1
        time.sleep(max(0.0, 1.0 / args.fps - (time.monotonic() - start)))


if __name__ == "__main__":
    main()
