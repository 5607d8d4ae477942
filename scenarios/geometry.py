"""Small geometry helpers: angle wrapping, SE(2) frames and oriented boxes (numpy, vectorised)."""

from __future__ import annotations

import numpy as np


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Wrap angles to (-pi, pi]."""
    wrapped = np.mod(np.asarray(angle, dtype=np.float64) + np.pi, 2.0 * np.pi) - np.pi
    return np.where(wrapped == -np.pi, np.pi, wrapped)


def to_local(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Express world poses in the frame of ``origin``.

    Args:
        poses: (..., 3) float64 world poses (x, y, heading).
        origin: (..., 3) float64 world pose of the frame (broadcast against ``poses``).

    Returns:
        (..., 3) float64 poses in the frame of ``origin`` (x forward, y left).
    """
    origin = np.asarray(origin, dtype=np.float64)
    c, s = np.cos(origin[..., 2]), np.sin(origin[..., 2])
    dx = poses[..., 0] - origin[..., 0]
    dy = poses[..., 1] - origin[..., 1]
    out = np.empty(np.broadcast_shapes(poses.shape, origin.shape), dtype=np.float64)
    out[..., 0] = c * dx + s * dy
    out[..., 1] = -s * dx + c * dy
    out[..., 2] = wrap_angle(poses[..., 2] - origin[..., 2])
    return out


def to_world(poses: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_local`: map poses in the frame of ``origin`` to the world."""
    origin = np.asarray(origin, dtype=np.float64)
    c, s = np.cos(origin[..., 2]), np.sin(origin[..., 2])
    out = np.empty(np.broadcast_shapes(poses.shape, origin.shape), dtype=np.float64)
    out[..., 0] = origin[..., 0] + c * poses[..., 0] - s * poses[..., 1]
    out[..., 1] = origin[..., 1] + s * poses[..., 0] + c * poses[..., 1]
    out[..., 2] = wrap_angle(poses[..., 2] + origin[..., 2])
    return out


def box_corners(x: np.ndarray, y: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Corners of oriented boxes given their centres, in NAVSIM's order FL, RL, RR, FR.

    Args:
        x: (...) centre x in m.
        y: (...) centre y in m.
        heading: (...) heading in rad.
        length: (...) box length in m (broadcast against the others).
        width: (...) box width in m.

    Returns:
        (..., 4, 2) float64 corners.
    """
    x, y, heading, length, width = np.broadcast_arrays(
        *(np.asarray(v, dtype=np.float64) for v in (x, y, heading, length, width))
    )
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    lon = np.array([0.5, -0.5, -0.5, 0.5]) * length[..., None]
    lat = np.array([0.5, 0.5, -0.5, -0.5]) * width[..., None]
    corners = np.empty(x.shape + (4, 2), dtype=np.float64)
    corners[..., 0] = x[..., None] + c * lon - s * lat
    corners[..., 1] = y[..., None] + s * lon + c * lat
    return corners


def rear_axle_to_center(states: np.ndarray, offset: float) -> np.ndarray:
    """Box centres (..., 2) of rear-axle states (..., >=3), ``offset`` m ahead of the axle."""
    return np.stack(
        [states[..., 0] + offset * np.cos(states[..., 2]), states[..., 1] + offset * np.sin(states[..., 2])],
        axis=-1,
    )
