"""Sensors: the front camera and the bird's-eye raster."""

from metis_eval.sensors.bev import CHANNELS, BevConfig, BevRaster
from metis_eval.sensors.camera import Box3D, CameraConfig, FrontCamera, project

__all__ = ["CHANNELS", "BevConfig", "BevRaster", "Box3D", "CameraConfig", "FrontCamera", "project"]
