"""Sensors read at the control rate: camera, LiDAR, odometry."""

from jitgym.sensors.camera import Camera, CameraConfig, CameraPose, PersonGroundTruth, Shake
from jitgym.sensors.lidar import Lidar, LidarConfig, LidarScan
from jitgym.sensors.odometry import Odometry, OdometryConfig, OdometryReading

__all__ = [
    "Camera",
    "CameraConfig",
    "CameraPose",
    "PersonGroundTruth",
    "Shake",
    "Lidar",
    "LidarConfig",
    "LidarScan",
    "Odometry",
    "OdometryConfig",
    "OdometryReading",
]
