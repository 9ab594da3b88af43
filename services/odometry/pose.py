"""SE(3) helpers: 4x4 homogeneous matrices, quaternions (x, y, z, w), TUM trajectory lines.

Convention: ``T_a_b`` maps points of frame b into frame a (``p_a = T_a_b @ p_b``); a camera pose
``T_w_c`` is camera-to-world, as in TUM ground truth and in ``Odometry.orientation_xyzw``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from wayguide.geometry import quat_from_R  # noqa: F401  (re-exported: pose helpers' API)


def identity() -> np.ndarray:
    return np.eye(4)


def make(R: np.ndarray, t: Sequence[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, float).reshape(3)
    return T


def inv(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def skew(v: Sequence[float]) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def exp_so3(w: Sequence[float]) -> np.ndarray:
    """Rodrigues: rotation vector (rad) -> rotation matrix."""
    w = np.asarray(w, float)
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.eye(3) + skew(w)
    k = skew(w / theta)
    return np.eye(3) + math.sin(theta) * k + (1.0 - math.cos(theta)) * (k @ k)


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> rotation vector (rad)."""
    cos = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    theta = math.acos(cos)
    if theta < 1e-9:
        return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    if math.pi - theta < 1e-6:
        # near pi: axis from the largest diagonal element
        i = int(np.argmax(np.diag(R)))
        axis = R[:, i] + np.eye(3)[i]
        axis /= np.linalg.norm(axis)
        return axis * theta
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return v * theta / (2.0 * math.sin(theta))


def exp_se3(xi: Sequence[float]) -> np.ndarray:
    """Small-step update from a 6-vector (rho: translation, phi: rotation); first-order V."""
    xi = np.asarray(xi, float)
    rho, phi = xi[:3], xi[3:]
    R = exp_so3(phi)
    theta = float(np.linalg.norm(phi))
    if theta < 1e-9:
        V = np.eye(3) + 0.5 * skew(phi)
    else:
        k = skew(phi / theta)
        V = np.eye(3) + (1 - math.cos(theta)) / theta * k + (theta - math.sin(theta)) / theta * (k @ k)
    return make(R, V @ rho)


def angle_deg(R: np.ndarray) -> float:
    return math.degrees(float(np.linalg.norm(log_so3(R))))


def R_from_quat(q_xyzw: Sequence[float]) -> np.ndarray:
    x, y, z, w = (float(v) for v in q_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if n == 0:
        return np.eye(3)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def from_tum(values: Sequence[float]) -> np.ndarray:
    """tx ty tz qx qy qz qw -> T_w_c."""
    return make(R_from_quat(values[3:7]), values[0:3])


def to_tum(T: np.ndarray) -> list[float]:
    return [float(v) for v in T[:3, 3]] + quat_from_R(T[:3, :3])


def write_tum(path: str | Path, stamps_s: Iterable[float], poses: Iterable[np.ndarray]) -> Path:
    """Write a TUM trajectory file (timestamp tx ty tz qx qy qz qw), one line per pose."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for s, T in zip(stamps_s, poses):
        lines.append(f"{s:.9f} " + " ".join(f"{v:.7f}" for v in to_tum(T)))
    out.write_text("\n".join(lines) + "\n")
    return out


def relative_error(T_est_a: np.ndarray, T_est_b: np.ndarray, T_gt_a: np.ndarray, T_gt_b: np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation (deg) error of the relative motion a->b."""
    d_est = inv(T_est_a) @ T_est_b
    d_gt = inv(T_gt_a) @ T_gt_b
    E = inv(d_gt) @ d_est
    return float(np.linalg.norm(E[:3, 3])), angle_deg(E[:3, :3])


def heading_deg(R_w_c: np.ndarray) -> float:
    """Heading of the camera's forward axis in the world's horizontal plane (world y is down).

    0 = the forward direction at start, positive = turned right (clockwise seen from above).
    """
    fwd = R_w_c[:, 2]
    return math.degrees(math.atan2(fwd[0], fwd[2]))
