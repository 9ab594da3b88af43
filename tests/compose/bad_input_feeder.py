"""Run in a container of the headset pod: capture's frames, with bad ones among them.

    python bad_input_feeder.py SECONDS

Publishes camera/front/{info,imu,depth,color} at 15 Hz (a floor with a box ahead, rendered by
services.obstacles.synth) and, between them, every kind of bad input a broken camera or a damaged
recording gives: random bytes, torn (truncated) msgpack, images whose size does not match their
data, a message of the wrong schema on a frame key, an empty payload. Prints one JSON line with
what it sent.
"""

from __future__ import annotations

import json
import sys
import time

import msgpack
import numpy as np

from schemas.images import color_msg, depth_msg
from schemas.messages import CameraInfo, Header, ImuBatch, ServiceHealth
from services.obstacles import synth
from wayguide.bus import ZenohBus, bus_config_from_args, add_bus_arguments

FPS = 15.0


def main() -> int:
    import argparse

    p = argparse.ArgumentParser()
    p.add_argument("seconds", type=float)
    add_bus_arguments(p)
    args = p.parse_args()
    bus = ZenohBus(bus_config_from_args(args))
    T = synth.camera_pose(0.0, 0.0, 1.4, pitch_deg=25.0)
    depth = np.clip(synth.render_depth(synth.Scene(boxes=[(-0.3, 0.3, 1.8, 2.2, 0.0, 0.8)]), T) / 0.001, 0,
                    65535).astype(np.uint16)
    color = np.full((480, 640, 3), 120, np.uint8)
    accel = [float(v) for v in synth.accel_at_rest(T)]
    intr = synth.D455_640
    rng = np.random.default_rng(1)
    sent = {"good": 0, "bad": 0}
    seq = 0
    time.sleep(0.5)
    end = time.monotonic() + args.seconds
    try:
        while time.monotonic() < end:
            now = time.time_ns()
            hdr = Header(seq, now, "front")
            bus.publish("camera/front/info", CameraInfo(hdr, "front", intr.width, intr.height, intr.fx_px, intr.fy_px,
                                                        intr.cx_px, intr.cy_px, depth_units_m=0.001))
            bus.publish("camera/front/imu", ImuBatch(hdr, [now], [accel], [[0.0, 0.0, 0.0]]))
            good_depth = depth_msg(hdr, depth, 0.001).encode()
            good_color = color_msg(hdr, color).encode()
            wrong_size = msgpack.unpackb(good_depth, raw=False)
            wrong_size["width"] = 320                            # 640x480 data, says 320 wide
            bad = [
                msgpack.packb(wrong_size, use_bin_type=True),
                rng.bytes(int(rng.integers(1, 5000))),           # noise
                good_depth[: len(good_depth) // 2],              # torn frame
                b"",                                             # empty
                ServiceHealth(hdr, "x", "ok", "").encode(),       # wrong schema on a frame key
            ]
            for key, good in (("camera/front/depth", good_depth), ("camera/front/color", good_color)):
                bus.put_raw(bus.key(key), good)
                sent["good"] += 1
                bus.put_raw(bus.key(key), bad[seq % len(bad)])
                sent["bad"] += 1
            seq += 1
            time.sleep(1.0 / FPS)
    finally:
        bus.close()
    print(json.dumps(sent), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
