#!/usr/bin/env python3
"""A camera source for ROS 2 depth drivers: subscribes to a depth image (sensor_msgs/Image,
16UC1 in millimetres or 32FC1 in metres) and its CameraInfo, and writes each image as an EQDF
frame to stdout for `robot-worker camera-bridge`. Images over 640 x 480 are subsampled by 2
(every other pixel: fx, fy, cx, cy halve).

    [[cameras]] ... source = "python3 deploy/cameras/ros2_depth.py --image /depth/image_raw --info /depth/camera_info"

Drivers: Azure Kinect (azure_kinect_ros_driver: /depth/image_raw, /depth/camera_info; use the
depth camera's own frame, not depth_to_rgb, unless the extrinsics are the colour camera's),
Structure Sensor / OpenNI2 (openni2_camera: /camera/depth/image_raw), RealSense (realsense2_camera:
/camera/depth/image_rect_raw). Needs a sourced ROS 2 environment (rclpy, numpy). The capture
time is the image's header stamp: keep the driver on the system clock (no use_sim_time).
"""

import argparse
import sys

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

import eqdf


class DepthSource(Node):
    def __init__(self, image_topic, info_topic):
        super().__init__("equiloop_depth_source")
        self.out = eqdf.FrameWriter()
        self.k = None
        self.create_subscription(CameraInfo, info_topic, self.on_info, qos_profile_sensor_data)
        self.create_subscription(Image, image_topic, self.on_image, qos_profile_sensor_data)

    def on_info(self, msg):
        self.k = (msg.k[0], msg.k[4], msg.k[2], msg.k[5])

    def on_image(self, msg):
        if self.k is None:
            return  # no intrinsics yet
        if msg.encoding in ("16UC1", "mono16"):
            dtype, enc, scale = np.uint16, eqdf.U16, 0.001
        elif msg.encoding == "32FC1":
            dtype, enc, scale = np.float32, eqdf.F32, 1.0
        else:
            sys.exit(f"ros2_depth.py: depth encoding {msg.encoding!r}: expected 16UC1 or 32FC1")
        row = msg.step // np.dtype(dtype).itemsize
        depth = np.frombuffer(bytes(msg.data), dtype=dtype).reshape(msg.height, row)
        depth = depth[:, : msg.width]
        if msg.is_bigendian:
            depth = depth.byteswap()
        fx, fy, cx, cy = self.k
        while depth.shape[0] * depth.shape[1] > eqdf.MAX_PIXELS:
            depth = depth[::2, ::2]
            fx, fy, cx, cy = fx / 2, fy / 2, cx / 2, cy / 2
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        h, w = depth.shape
        self.out.write(w, h, fx, fy, cx, cy, np.ascontiguousarray(depth).tobytes(), enc,
                       scale, capture_ns=stamp)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--image", required=True, help="depth image topic")
    p.add_argument("--info", required=True, help="its CameraInfo topic")
    args = p.parse_args()
    rclpy.init()
    try:
        rclpy.spin(DepthSource(args.image, args.info))
    except (KeyboardInterrupt, BrokenPipeError):
        pass


if __name__ == "__main__":
    main()
