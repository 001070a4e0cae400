"""Composing a decoded foxglove.FrameTransforms chain (base_link -> ... -> tcp) for the tests."""

import numpy as np


def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def chain(msg) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each child frame's (rotation, origin) in the first parent's frame, in message order."""
    rot, pos, out = np.eye(3), np.zeros(3), []
    for t in msg.transforms:
        pos = pos + rot @ [t.translation.x, t.translation.y, t.translation.z]
        rot = rot @ quaternion_matrix(t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w)
        out.append((rot, pos))
    return out
