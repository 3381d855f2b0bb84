"""MediaPipe face-mesh landmarks to virtual mocap markers: tracking, marker set, speakers, rate.

The pipeline's data model is optical mocap markers in millimetres. This module turns video into
that model:

1. :func:`track_landmarks` runs MediaPipe's face mesh (0.10.14, the model ships in the wheel)
   over the frames: 468 landmarks per frame with depth, NaN where no face is found.
2. :func:`landmarks_to_markers` picks the 97 virtual markers of :data:`MARKERS` (the simulator's
   labels, so every later stage, the config's marker groups and the demo face's binding apply),
   puts them in the pipeline's axes (x subject's left, y up, z towards the camera) and scales
   them to mm from the interocular distance (eye-centre to eye-centre, 63 mm by default).
3. :func:`normalise_speakers` removes each speaker's identity: the rigid head pose is fitted
   (Kabsch) to the 18 :data:`POSE_LANDMARKS` (forehead midline, nose bridge, eye corners), the
   speaker's rest pose (median of the frames with the mouth most closed) is replaced by one
   shared rest face and the expression offsets are scaled by the ratio of face sizes, so lip
   motion of different speakers is comparable. The head motion is put back (the ``HEAD_*``
   markers carry it alone, exactly rigid), so the output is world coordinates with a rigid
   head, as a C3D capture is, and the cleaning stage's Kabsch on ``HEAD_*`` recovers the pose.
4. :func:`resample_markers` brings the video rate (25-30 fps) to the session's marker rate
   (120 Hz) with cubic splines inside each tracked run; gaps stay NaN for the cleaning stage.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import numpy as np

from animepipe.progress import progress
from animepipe.track import kabsch

log = logging.getLogger(__name__)

#: virtual marker label -> MediaPipe face-mesh landmark index. The labels are the simulator's
#: (``animepipe.capture.simulate.face``); each landmark is the canonical face model's vertex nearest to
#: the simulator's marker target, lip labels restricted to their MediaPipe lip contour (outer /
#: inner, upper / lower) and the corners, lids and mid-lip points fixed to the usual landmarks.
MARKERS: dict[str, int] = {
    "HEAD_FORE_C": 10, "HEAD_FORE_L": 297, "HEAD_FORE_R": 67, "HEAD_TEMPLE_L": 301,
    "HEAD_TEMPLE_R": 71, "HEAD_NOSE": 168,
    "BROW_C": 8, "FORE_C": 151, "NOSE_TIP": 1, "NOSE_MID": 195, "NOSE_BASE": 2,
    "BROW_L1": 285, "BROW_R1": 55, "BROW_L2": 295, "BROW_R2": 65, "BROW_L3": 282, "BROW_R3": 52,
    "BROW_L4": 283, "BROW_R4": 53, "FORE_L1": 337, "FORE_R1": 108, "FORE_L2": 299, "FORE_R2": 69,
    "FORE_L3": 298, "FORE_R3": 68, "LID_UP_L": 386, "LID_UP_R": 159, "LID_LO_L": 374,
    "LID_LO_R": 145, "CHEEK_L1": 349, "CHEEK_R1": 120, "CHEEK_L2": 347, "CHEEK_R2": 118,
    "CHEEK_L3": 411, "CHEEK_R3": 187, "CHEEK_L4": 425, "CHEEK_R4": 205, "CHEEK_L5": 423,
    "CHEEK_R5": 203, "CHEEK_L6": 416, "CHEEK_R6": 192, "CHEEK_L7": 436, "CHEEK_R7": 216,
    "NOSE_AL_L": 327, "NOSE_AL_R": 98, "NOSE_SIDE_L": 399, "NOSE_SIDE_R": 174,
    "LIP_U0": 0, "LIP_L0": 17, "LIP_UI_0": 13, "LIP_LI_0": 14,
    "LIP_U1_L": 267, "LIP_U1_R": 37, "LIP_U2_L": 269, "LIP_U2_R": 39, "LIP_U3_L": 270,
    "LIP_U3_R": 40, "LIP_L1_L": 314, "LIP_L1_R": 84, "LIP_L2_L": 405, "LIP_L2_R": 181,
    "LIP_L3_L": 321, "LIP_L3_R": 91, "LIP_CORNER_L": 291, "LIP_CORNER_R": 61,
    "LIP_UI_L": 311, "LIP_UI_R": 81, "LIP_LI_L": 402, "LIP_LI_R": 178,
    "MOUTH_U_C": 164, "MOUTH_D_C": 18, "MOUTH_U_L1": 393, "MOUTH_U_R1": 167, "MOUTH_U_L2": 322,
    "MOUTH_U_R2": 92, "MOUTH_D_L1": 313, "MOUTH_D_R1": 83, "MOUTH_D_L2": 335, "MOUTH_D_R2": 106,
    "MOUTH_NL_L": 410, "MOUTH_NL_R": 186, "MOUTH_SIDE_L": 432, "MOUTH_SIDE_R": 212,
    "JAW_L1": 394, "JAW_R1": 169, "JAW_L2": 364, "JAW_R2": 135, "JAW_L3": 433, "JAW_R3": 213,
    "JAW_L4": 369, "JAW_R4": 140, "JAW_L5": 376, "JAW_R5": 147,
    "CHIN_C": 175, "CHIN_LOW": 152, "CHIN_L": 428, "CHIN_R": 208,
}

N_LANDMARKS = 468
#: landmarks that move least with expression (forehead midline, nose bridge and ridge, eye
#: corners): the head pose is fitted to these. Many points inside the face hold up under yaw,
#: where the face-outline points (temples) slide along the silhouette.
POSE_LANDMARKS = (10, 151, 9, 8, 168, 6, 197, 195, 5, 4, 33, 133, 362, 263, 193, 417, 122, 351)
#: inner-lip mid points (upper, lower) and the mouth corners of the face mesh
MOUTH_OPEN = (13, 14)
MOUTH_WIDTH = (61, 291)
#: eye corners (outer, inner) of the subject's left and right eye
EYE_CORNERS = {"L": (263, 362), "R": (33, 133)}


def marker_groups(names: Sequence[str]) -> dict[str, list[str]]:
    """The paper's motion groups of these labels by prefix (as ``config.yaml markers.groups``)."""
    upper = ("BROW_", "FORE_", "LID_", "CHEEK_", "NOSE_")
    groups: dict[str, list[str]] = {"head": [], "upper": [], "lips": []}
    for n in names:
        groups["head" if n.startswith("HEAD_") else "upper" if n.startswith(upper) else "lips"].append(n)
    return groups


# ------------------------------------------------------------------------------ tracking
def mediapipe_available() -> bool:
    """Whether MediaPipe's face mesh can be imported (the optional ``video`` dependency group)."""
    try:
        from mediapipe.python.solutions import face_mesh  # noqa: F401
    except ImportError:
        return False
    return True


def track_landmarks(
    frames: np.ndarray,
    *,
    min_detection_confidence: float = 0.5,
    min_tracking_confidence: float = 0.5,
    redetect: bool = True,
) -> np.ndarray:
    """MediaPipe face-mesh landmarks of every frame.

    Parameters
    ----------
    frames : ndarray, shape (n_frames, height, width, 3)
        uint8 RGB frames of one clip, in order (the mesh tracks from frame to frame).
    min_detection_confidence, min_tracking_confidence : float
        MediaPipe's thresholds.
    redetect : bool
        A frame the tracker misses is tried once more as a still image (fresh detection).

    Returns
    -------
    ndarray, shape (n_frames, 468, 3)
        Landmarks in pixels: x right, y down, z (depth, same scale as x) negative towards the
        camera. All NaN in frames where no face was found.
    """
    import warnings

    with warnings.catch_warnings():  # protobuf 4 warns on every frame about an API MediaPipe uses
        warnings.filterwarnings("ignore", message=".*GetPrototype", category=UserWarning)
        return _track(frames, min_detection_confidence=min_detection_confidence,
                      min_tracking_confidence=min_tracking_confidence, redetect=redetect)


def _track(frames: np.ndarray, *, min_detection_confidence: float, min_tracking_confidence: float,
           redetect: bool) -> np.ndarray:
    from mediapipe.python.solutions import face_mesh

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"frames must be (n_frames, height, width, 3), got {frames.shape}")
    n, h, w = frames.shape[:3]
    scale = np.array([w, h, w], dtype=np.float64)
    out = np.full((n, N_LANDMARKS, 3), np.nan)

    def grab(result) -> np.ndarray | None:
        if not result.multi_face_landmarks:
            return None
        lm = result.multi_face_landmarks[0].landmark
        return np.array([(p.x, p.y, p.z) for p in lm[:N_LANDMARKS]], dtype=np.float64) * scale

    kw = {"max_num_faces": 1, "refine_landmarks": False,
          "min_detection_confidence": min_detection_confidence}
    still = None
    with face_mesh.FaceMesh(static_image_mode=False, min_tracking_confidence=min_tracking_confidence,
                            **kw) as mesh:
        for i in progress(range(n), desc="face mesh", unit="frames"):
            img = np.ascontiguousarray(frames[i], dtype=np.uint8)
            got = grab(mesh.process(img))
            if got is None and redetect:
                if still is None:
                    still = face_mesh.FaceMesh(static_image_mode=True, **kw)
                got = grab(still.process(img))
            if got is not None:
                out[i] = got
    if still is not None:
        still.close()
    return out


# ----------------------------------------------------------------------- to mm markers
def to_pipeline_axes(landmarks: np.ndarray) -> np.ndarray:
    """Pixels (x right, y down, z away) to x subject's left, y up, z forward; shape kept (..., 3).

    A frontal, unmirrored video shows the subject's left on the image's right, so x stays; the
    two flips make a proper rotation (no mirroring of the face).
    """
    lm = np.asarray(landmarks, dtype=np.float64)
    return lm * np.array([1.0, -1.0, -1.0])


def interocular(landmarks: np.ndarray) -> np.ndarray:
    """Eye-centre distance per frame (mean of each eye's two corners), shape (n_frames,)."""
    lm = np.asarray(landmarks, dtype=np.float64)
    left = lm[:, list(EYE_CORNERS["L"])].mean(axis=1)
    right = lm[:, list(EYE_CORNERS["R"])].mean(axis=1)
    return np.linalg.norm(left - right, axis=-1)


def landmarks_to_markers(
    landmarks: np.ndarray, *, interocular_mm: float = 63.0, markers: Mapping[str, int] | None = None
) -> tuple[np.ndarray, list[str], float]:
    """Virtual markers in mm from one clip's landmarks.

    Parameters
    ----------
    landmarks : ndarray, shape (n_frames, 468, 3)
        :func:`track_landmarks` output (pixels, NaN for missed frames).
    interocular_mm : float
        Eye-centre distance the median tracked frame is scaled to.
    markers : mapping label -> landmark index, optional
        The marker set (default :data:`MARKERS`).

    Returns
    -------
    markers : ndarray, shape (n_frames, n_markers, 3)
        Positions in mm in the pipeline's axes, NaN rows for missed frames.
    names : list of str
    mm_per_pixel : float
        The scale applied (NaN when no frame was tracked).
    """
    markers = dict(MARKERS if markers is None else markers)
    lm = np.asarray(landmarks, dtype=np.float64)
    iod = interocular(lm)
    ok = np.isfinite(iod) & (iod > 0)
    scale = float(interocular_mm / np.median(iod[ok])) if ok.any() else float("nan")
    names = list(markers)
    out = to_pipeline_axes(lm[:, [markers[n] for n in names]]) * scale
    return out, names, scale


# ----------------------------------------------------------------------- rigid alignment
def head_poses(markers: np.ndarray, head: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per-frame rigid transform (4, 4) taking ``reference`` head points onto the frame's.

    Parameters
    ----------
    markers : ndarray, shape (n_frames, n_markers, 3)
    head : ndarray of int
        Columns of the rigid head markers.
    reference : ndarray, shape (len(head), 3)

    Returns
    -------
    ndarray, shape (n_frames, 4, 4)
        Head-to-world transforms; NaN for frames without all head markers.
    """
    n = markers.shape[0]
    out = np.full((n, 4, 4), np.nan)
    for f in range(n):
        p = markers[f, head]
        if np.isfinite(p).all():
            r, t, _ = kabsch(reference, p)
            out[f] = np.eye(4)
            out[f, :3, :3], out[f, :3, 3] = r, t
    return out


def to_head(markers: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """World markers (n_frames, n_markers, 3) into head coordinates with the inverse of ``poses``."""
    r, t = poses[:, :3, :3], poses[:, :3, 3]
    return np.einsum("fji,fmj->fmi", r, markers - t[:, None, :])


def to_world(markers: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Head-coordinate markers (n_frames, n_markers, 3) to world with ``poses``."""
    r, t = poses[:, :3, :3], poses[:, :3, 3]
    return np.einsum("fij,fmj->fmi", r, markers) + t[:, None, :]


def _head_reference(frames: list[np.ndarray], head: np.ndarray, *, iterations: int = 3) -> np.ndarray:
    """Mean rigid head shape (len(head), 3) of a speaker's frames (generalised Procrustes)."""
    pts = np.concatenate([f[:, head] for f in frames])
    pts = pts[np.isfinite(pts).all(axis=(1, 2))]
    if not len(pts):
        raise ValueError("no frame with every head marker tracked")
    ref = pts[0] - pts[0].mean(axis=0)
    for _ in range(iterations):
        acc = np.zeros_like(ref)
        for p in pts:
            r, t, _ = kabsch(p, ref)
            acc += p @ r.T + t
        ref = acc / len(pts)
        ref -= ref.mean(axis=0)
    return ref


# ------------------------------------------------------------------ speaker normalisation
def rest_pose(head_markers: np.ndarray, *, opening: np.ndarray, quantile: float = 0.15) -> np.ndarray:
    """The marker shape with the mouth at rest: median over the frames of smallest opening.

    Parameters
    ----------
    head_markers : ndarray, shape (n_frames, n_markers, 3)
        One speaker's markers in head coordinates (all clips stacked), NaN rows allowed.
    opening : ndarray, shape (n_frames,)
        Mouth opening per frame (any unit).
    quantile : float
        Share of the tracked frames, smallest openings first, that make the rest pose.

    Returns
    -------
    ndarray, shape (n_markers, 3)
    """
    ok = np.isfinite(opening) & np.isfinite(head_markers).all(axis=(1, 2))
    if not ok.any():
        raise ValueError("no tracked frame for the rest pose")
    cut = np.quantile(opening[ok], quantile)
    sel = ok & (opening <= cut)
    return np.median(head_markers[sel], axis=0)


def face_size(shape: np.ndarray) -> float:
    """RMS distance of a (n_markers, 3) shape's markers from their centroid (mm)."""
    c = shape - shape.mean(axis=0)
    return float(np.sqrt(np.mean(np.sum(c**2, axis=1))))


def normalise_speakers(
    clips: Mapping[str, np.ndarray],
    *,
    speakers: Mapping[str, str],
    names: Sequence[str],
    rest_quantile: float = 0.15,
    pose_points: Mapping[str, np.ndarray] | None = None,
) -> tuple[dict[str, np.ndarray], dict]:
    """Put every speaker on one shared rest face and face size, keeping head motion.

    Parameters
    ----------
    clips : mapping clip -> ndarray, shape (n_frames, n_markers, 3)
        World markers in mm (:func:`landmarks_to_markers`), NaN rows for missed frames.
    speakers : mapping clip -> speaker id
        Clips of one speaker share a rest pose and face size.
    names : sequence of str
        Marker labels (``HEAD_*`` are the rigid ones; ``LIP_UI_0`` / ``LIP_LI_0`` give the mouth
        opening that picks the rest frames).
    rest_quantile : float
        Share of a speaker's frames (smallest mouth opening) whose median is the rest pose.
    pose_points : mapping clip -> ndarray, shape (n_frames, n_points, 3), optional
        Points the head pose is fitted to (e.g. :data:`POSE_LANDMARKS` in mm, same frame as
        ``clips``); default the ``HEAD_*`` markers. Either way the ``HEAD_*`` markers of the
        output are the common rest face's, moved by the pose: exactly rigid.

    Returns
    -------
    clips : dict clip -> ndarray, shape (n_frames, n_markers, 3)
        ``pose_f(common + s_k * R_k (head_f - rest_k))``: the frame's head-coordinate markers
        minus the speaker's rest pose, turned into the common frame and scaled by ``s_k`` =
        common face size / speaker face size, on the common rest face, moved by the frame's
        head pose. NaN rows stay NaN.
    info : dict
        Per speaker: clips, face_size_mm, scale, rest_frames_quantile.
    """
    names = list(names)
    head = np.array([i for i, n in enumerate(names) if n.startswith("HEAD_")])
    if len(head) < 3:
        raise ValueError("need at least three HEAD_* markers for the head pose")
    iu, il = names.index("LIP_UI_0"), names.index("LIP_LI_0")
    by_speaker: dict[str, list[str]] = {}
    for clip in clips:
        by_speaker.setdefault(str(speakers[clip]), []).append(clip)
    rests, head_coords, poses = {}, {}, {}
    for spk, members in by_speaker.items():
        if pose_points is None:
            fit = {c: clips[c][:, head] for c in members}
        else:
            fit = {c: np.where(np.isfinite(clips[c]).all(axis=(1, 2))[:, None, None], pose_points[c], np.nan)
                   for c in members}
        cols = np.arange(next(iter(fit.values())).shape[1])
        ref = _head_reference(list(fit.values()), cols)
        for c in members:
            poses[c] = head_poses(fit[c], cols, ref)
            head_coords[c] = to_head(clips[c], poses[c])
        stack = np.concatenate([head_coords[c] for c in members])
        opening = np.linalg.norm(stack[:, iu] - stack[:, il], axis=-1)
        rests[spk] = rest_pose(stack, opening=opening, quantile=rest_quantile)
    # the common rest face: speakers' rests aligned (rotation, scale) onto the first, averaged
    spk_ids = sorted(rests)
    base = rests[spk_ids[0]] - rests[spk_ids[0]].mean(axis=0)
    size0 = face_size(base)
    aligned = []
    for k in spk_ids:
        r, t, s = kabsch(rests[k], base, scale=True)
        aligned.append(s * rests[k] @ r.T + t)
    common = np.mean(aligned, axis=0)
    common *= size0 / face_size(common)
    out, info = {}, {}
    for k in spk_ids:
        r, _t, _s = kabsch(rests[k], common, scale=True)
        scale = face_size(common) / face_size(rests[k])
        for c in by_speaker[k]:
            delta = head_coords[c] - rests[k]
            normed = common + scale * np.einsum("ij,fmj->fmi", r, delta)
            normed[:, head] = common[head]  # the head markers carry the fitted pose only
            out[c] = to_world(normed, poses[c])
        info[k] = {"clips": list(by_speaker[k]), "face_size_mm": round(face_size(rests[k]), 3),
                   "scale": round(scale, 5)}
    return out, {"speakers": info, "common_face_size_mm": round(face_size(common), 3),
                 "rest_quantile": rest_quantile}


# ---------------------------------------------------------------------------- resampling
def resample_markers(markers: np.ndarray, *, rate_from: float, rate_to: float,
                     n_frames: int | None = None) -> np.ndarray:
    """Markers at another frame rate; cubic splines inside each run of tracked frames.

    Parameters
    ----------
    markers : ndarray, shape (n_frames, n_markers, 3)
        NaN rows mark untracked frames (the whole frame).
    rate_from, rate_to : float
        Hz.
    n_frames : int, optional
        Output length; default ``round(len(markers) / rate_from * rate_to)``.

    Returns
    -------
    ndarray, shape (n_out, n_markers, 3)
        An output frame is NaN unless it lies within a tracked run (frames past the last video
        frame hold the last one's value, as the video shows it until the clip ends).
    """
    from scipy.interpolate import CubicSpline

    m = np.asarray(markers, dtype=np.float64)
    n = m.shape[0]
    n_out = int(round(n / rate_from * rate_to)) if n_frames is None else int(n_frames)
    t_out = np.minimum(np.arange(n_out) / rate_to, (n - 1) / rate_from)
    out = np.full((n_out,) + m.shape[1:], np.nan)
    ok = np.isfinite(m).all(axis=(1, 2))
    i = 0
    while i < n:
        if not ok[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and ok[j + 1]:
            j += 1
        t0, t1 = i / rate_from, j / rate_from
        sel = (t_out >= t0 - 1e-9) & (t_out <= t1 + 1e-9)
        if sel.any():
            if j == i:
                out[sel] = m[i]
            else:
                t_in = np.arange(i, j + 1) / rate_from
                if j - i >= 3:
                    out[sel] = CubicSpline(t_in, m[i:j + 1], axis=0, bc_type="natural")(t_out[sel])
                else:
                    flat = m[i:j + 1].reshape(j - i + 1, -1)
                    out[sel] = np.stack([np.interp(t_out[sel], t_in, col) for col in flat.T],
                                        axis=-1).reshape((-1,) + m.shape[1:])
        i = j + 1
    return out


def mouth_open_ratio(landmarks: np.ndarray) -> np.ndarray:
    """Inner-lip gap (13-14) over mouth width (61-291) per frame, shape (n_frames,)."""
    lm = np.asarray(landmarks, dtype=np.float64)
    gap = np.linalg.norm(lm[:, MOUTH_OPEN[0]] - lm[:, MOUTH_OPEN[1]], axis=-1)
    width = np.linalg.norm(lm[:, MOUTH_WIDTH[0]] - lm[:, MOUTH_WIDTH[1]], axis=-1)
    return gap / width
