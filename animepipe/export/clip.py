"""One clip exported: its weights solved at the export rate and the requested files written."""

from __future__ import annotations

import numpy as np

from animepipe.export.arkit import ARKIT_52, write_livelink_csv, write_named_csv
from animepipe.export.bind import RigBinding
from animepipe.export.gltf import write_glb
from animepipe.export.markers import write_markers_csv
from animepipe.export.rig import Rig
from animepipe.export.solve import BlendshapeSolver


def solve_clip(
    *, motion, rig: Rig, binding: RigBinding, rest: np.ndarray, cfg: dict
) -> tuple[np.ndarray, np.ndarray, np.ndarray, BlendshapeSolver]:
    """Shape weights of a motion at the export frame rate.

    Parameters
    ----------
    motion : Track
        Markers in head coordinates, mm.
    rig : Rig
    binding : RigBinding
        For ``binding.names`` (all in the motion).
    rest : ndarray, shape (n_markers, 3)
        Rest positions of ``binding.names``, mm.
    cfg : dict
        The config's ``export`` section.

    Returns
    -------
    weights : ndarray, shape (n_out, n_shapes)
    head : ndarray, shape (n_out, 4, 4)
    times : ndarray, shape (n_out,)
    solver : BlendshapeSolver
        Fitted; ``residual_mm_`` per output frame and ``marker_error_mm_`` per frame and marker
        are in motion millimetres.
    """
    from animepipe.render.deform import rest_displacements

    disp, head, times = rest_displacements(motion, binding.names, rest, fps=float(cfg["fps"] or motion.rate))
    solver = BlendshapeSolver(smoothness=cfg["smoothness"], ridge=cfg["ridge"], max_iter=cfg["max_iter"])
    solver.fit(binding.basis(rig))
    weights = solver.transform(binding.to_rig(disp))
    solver.residual_mm_ = solver.residual_mm_ / binding.scale
    solver.marker_error_mm_ = solver.marker_error_mm_ / binding.scale
    return weights, head, times, solver


def group_residuals(error: np.ndarray, names: list[str], groups: dict[str, list[str]]) -> dict[str, float]:
    """Mean marker error per marker group.

    Parameters
    ----------
    error : ndarray, shape (n_frames, n_markers)
        Marker distances, mm (``BlendshapeSolver.marker_error_mm_``).
    names : list of str, length n_markers
    groups : dict of str to list of str
        Group -> marker labels (``Track.groups``).

    Returns
    -------
    dict
        ``{group: mean error, mm}`` for every group with a marker among ``names``.
    """
    out = {}
    for g, labels in groups.items():
        cols = [i for i, n in enumerate(names) if n in set(labels)]
        if cols:
            out[g] = float(error[:, cols].mean())
    return out


def to_duration(
    weights: np.ndarray, head: np.ndarray, *, fps: float, duration_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Frames at ``fps`` spanning ``duration_s``: the last pose held, or frames past it cut.

    Parameters
    ----------
    weights : ndarray, shape (n, n_shapes)
    head : ndarray, shape (n, 4, 4)
    fps : float
        Frame rate, Hz.
    duration_s : float
        The audio's length, s.

    Returns
    -------
    weights : ndarray, shape (m, n_shapes)
    head : ndarray, shape (m, 4, 4)
        ``m = floor(duration_s * fps) + 1``: frame ``k`` at ``k / fps``, the last within one
        frame of the audio's end.
    """
    m = int(np.floor(float(duration_s) * fps + 1e-9)) + 1
    idx = np.minimum(np.arange(m), len(weights) - 1)
    return weights[idx], head[idx]


def export_clip(
    *,
    motion,
    rig: Rig,
    binding: RigBinding,
    rest: np.ndarray,
    cfg: dict,
    arkit_csv=None,
    glb=None,
    markers_csv=None,
    duration_s: float | None = None,
) -> dict:
    """Solve a clip's weights and write the requested files; returns the figures.

    ``arkit_csv`` holds the ARKit columns for an ARKit rig, or the rig's own shape names in
    the same layout otherwise. With ``duration_s`` (the clip's audio length, s) the weights
    (CSV and glTF alike) span the audio: :func:`to_duration`.
    """
    import time

    t0 = time.perf_counter()
    weights, head, times, solver = solve_clip(motion=motion, rig=rig, binding=binding, rest=rest, cfg=cfg)
    solve_s = time.perf_counter() - t0
    fps = float(cfg["fps"] or motion.rate)
    if duration_s is not None:
        motion_s = (motion.n_frames - 1) / motion.rate
        if abs(duration_s - motion_s) > 0.25:
            import logging

            logging.getLogger(__name__).warning(
                "the audio lasts %.2f s, the motion %.2f s: the weights follow the audio",
                duration_s,
                motion_s,
            )
        weights, head = to_duration(weights, head, fps=fps, duration_s=duration_s)
    use_head = head if cfg["head_motion"] and motion.head is not None else None
    if arkit_csv is not None:
        if all(n in ARKIT_52 for n in rig.names):
            write_livelink_csv(arkit_csv, weights=weights, names=rig.names, fps=fps, head=use_head)
        else:
            write_named_csv(arkit_csv, weights=weights, names=rig.names, fps=fps)
    glb_info = None
    if glb is not None:
        glb_info = write_glb(
            glb,
            rig=rig,
            weights=weights,
            fps=fps,
            head=use_head,
            name=str(motion.meta.get("utterance") or motion.meta.get("clip") or "face"),
        )
    if markers_csv is not None:
        write_markers_csv(markers_csv, motion, world=cfg["markers_world"])
    res = solver.residual_mm_
    out = {
        "frames": int(len(weights)),
        "fps": fps,
        "duration_s": round((len(weights) - 1) / fps, 6),
        "shapes": len(rig.names),
        "rig": rig.meta.get("rig"),
        "markers": len(binding.names),
        "solve_residual_mm": round(float(res.mean()), 4),
        "solve_residual_p95_mm": round(float(np.percentile(res, 95)), 4),
        **{
            f"solve_residual_mm_{g}": round(v, 4)
            for g, v in group_residuals(solver.marker_error_mm_, binding.names, motion.groups).items()
        },
        "solve_ms_per_frame": round(1000 * solve_s / max(len(weights), 1), 3),
        "solve_iterations": solver.n_iter_,
        "landmark_fit_mm": round(binding.fit_error_mm, 3),
        "scale": round(binding.scale, 4),
    }
    if glb_info:
        out["glb_bytes"] = glb_info["bytes"]
    return out
