"""ARKit-52 weights as a CSV in the layout of Unreal's Live Link Face captures.

Columns: ``Timecode``, ``BlendShapeCount``, the 52 ARKit names in ``EARFaceBlendShape`` order,
then head and eye angles (radians). A rig with other shape names gets the same layout with its
own names (:func:`write_named_csv`).
"""

from __future__ import annotations

import os

import numpy as np

from animepipe.atomic import atomic_path
from animepipe.errors import InputError

#: The 52 ARKit blendshapes in Unreal's ``EARFaceBlendShape`` order (Live Link Face CSV columns).
ARKIT_52 = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft", "eyeSquintLeft",
    "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight", "eyeLookOutRight", "eyeLookUpRight",
    "eyeSquintRight", "eyeWideRight", "jawForward", "jawLeft", "jawRight", "jawOpen", "mouthClose",
    "mouthFunnel", "mouthPucker", "mouthLeft", "mouthRight", "mouthSmileLeft", "mouthSmileRight",
    "mouthFrownLeft", "mouthFrownRight", "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft",
    "mouthStretchRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper",
    "mouthPressLeft", "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
    "mouthUpperUpRight", "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft",
    "browOuterUpRight", "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft", "noseSneerRight",
    "tongueOut",
)  # fmt: skip


#: Columns after the blendshapes in a Live Link Face CSV (radians).
LIVELINK_POSE = (
    "HeadYaw",
    "HeadPitch",
    "HeadRoll",
    "LeftEyeYaw",
    "LeftEyePitch",
    "LeftEyeRoll",
    "RightEyeYaw",
    "RightEyePitch",
    "RightEyeRoll",
)


def timecode(seconds: float, fps: float) -> str:
    """Live Link Face timecode ``HH:MM:SS:FF.mmm`` (frames at ``fps``, then the sub-frame)."""
    total_frames = seconds * fps
    whole = int(np.floor(total_frames + 1e-9))
    sub = total_frames - whole
    f = whole % int(round(fps))
    s = int(whole // int(round(fps)))
    return f"{s // 3600:02d}:{s // 60 % 60:02d}:{s % 60:02d}:{f:02d}.{int(round(sub * 1000)) % 1000:03d}"


def head_angles(head: np.ndarray) -> np.ndarray:
    """Head yaw, pitch, roll (radians) relative to the clip's mean pose, shape (n_frames, 3).

    Yaw about the head's up axis (y), pitch about its left axis (x), roll about forward (z).
    """
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_matrix(head[:, :3, :3])
    rel = rot.mean().inv() * rot
    return rel.as_euler("YXZ")  # yaw, pitch, roll


def write_livelink_csv(
    path: str | os.PathLike,
    *,
    weights: np.ndarray,
    names: list[str],
    fps: float,
    head: np.ndarray | None = None,
    start_s: float = 0.0,
) -> None:
    """Write weights in the layout of a Live Link Face capture CSV (atomically).

    Parameters
    ----------
    weights : ndarray, shape (n_frames, n_shapes)
    names : list of str
        ARKit names of the weight columns; the 52 ARKit columns not given are written as 0.
    fps : float
    head : ndarray, shape (n_frames, 4, 4), optional
        Head transforms: HeadYaw/Pitch/Roll (radians, relative to the mean pose).
    start_s : float
        Timecode of the first frame.
    """
    pos = {n: i for i, n in enumerate(names)}
    unknown = [n for n in names if n not in ARKIT_52]
    if unknown:
        raise ValueError(f"not ARKit blendshapes: {unknown[:5]}")
    n = len(weights)
    table = np.zeros((n, len(ARKIT_52) + len(LIVELINK_POSE)))
    for j, name in enumerate(ARKIT_52):
        if name in pos:
            table[:, j] = weights[:, pos[name]]
    if head is not None:
        table[:, len(ARKIT_52) : len(ARKIT_52) + 3] = head_angles(head)
    header = ["Timecode", "BlendShapeCount"] + [a[0].upper() + a[1:] for a in ARKIT_52] + list(LIVELINK_POSE)
    lines = [",".join(header)]
    count = len(ARKIT_52) + len(LIVELINK_POSE)
    for i in range(n):
        lines.append(
            ",".join([timecode(start_s + i / fps, fps), str(count)] + [f"{v:.6g}" for v in table[i]])
        )
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")


def read_livelink_csv(path: str | os.PathLike) -> tuple[list[str], np.ndarray]:
    """Timecodes and the (n_frames, 52) ARKit weights of a Live Link Face CSV."""
    import pandas as pd

    try:
        df = pd.read_csv(path)
    except (OSError, pd.errors.ParserError) as exc:
        raise InputError(path, f"cannot read CSV: {exc}") from None
    cols = [a[0].upper() + a[1:] for a in ARKIT_52]
    missing = [c for c in ["Timecode", "BlendShapeCount", *cols] if c not in df.columns]
    if missing:
        raise InputError(path, f"not a Live Link Face CSV: missing {missing[:5]}")
    return list(df["Timecode"]), df[cols].to_numpy(dtype=np.float64)


def write_named_csv(path, *, weights: np.ndarray, names: list[str], fps: float) -> None:
    """A Live Link Face-style CSV of any shape names (a rig without ARKit names): timecode, count, weights."""
    lines = [",".join(["Timecode", "BlendShapeCount", *names])]
    for i, row in enumerate(weights):
        lines.append(",".join([timecode(i / fps, fps), str(len(names))] + [f"{v:.6g}" for v in row]))
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
