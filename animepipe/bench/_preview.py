"""The preview part of ``animepipe bench render``: the bench's face as a glTF rig, its preview page
opened in headless Chromium, and the Khronos validator on the glTF.

The rig is the bench's mesh with its expression shapes carried from the markers to every vertex
by the render mapping; the weights are the motion's, recovered by least squares on those shapes
at the export rate (60 fps), with the head's rotation. With the ICT-FaceKit rig in the shared
data, the export's own ICT glTF (all 51 ARKit shapes) is validated as well.

Figures: ``preview_loads_ok`` (1: the page loaded from ``file://``, drew frames and played with
no console or page error and no request off the page), ``preview_weights_max_err`` (largest
difference between the page's morph weights and the CSV's at three times), ``preview_bytes``,
``preview_load_s`` (opening, playing 1 s and reading back), ``gltf_validator_errors`` and
``gltf_validator_warnings`` (summed over the validated files, ``gltf_validated``). A figure that
could not be measured (no Chromium, no Node validator) is None, with the reason in
``preview_skipped``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

FPS = 60.0

#: The demo face's controls as ARKit shapes (for the ICT glTF).
_ARKIT = {
    "jaw": ["jawOpen"],
    "blink": ["eyeBlinkLeft"],
    "smile": ["mouthSmileLeft"],
    "brow_raise": ["browInnerUp"],
}


def _bench_rig(face, shapes: dict, cfg: dict):
    from animepipe.export.rig import Rig
    from animepipe.render import make_rbf

    rbf = make_rbf(face, cfg)
    names = list(shapes)
    deltas = np.stack([rbf.displacements(shapes[k]) for k in names]).astype(np.float32)
    return Rig(mesh=face.mesh, names=names, deltas=deltas, units="mm", meta={"rig": "bench"})


def _weights(motion, face, shapes: dict) -> tuple[np.ndarray, np.ndarray]:
    from animepipe.render.deform import rest_displacements

    disp, head, _ = rest_displacements(motion, face.binding.names, face.rest, fps=FPS)
    basis = np.stack([shapes[k].ravel() for k in shapes], axis=1)  # (n_markers * 3, n_shapes)
    w, *_ = np.linalg.lstsq(basis, disp.reshape(len(disp), -1).T, rcond=None)
    return np.clip(w.T, 0.0, 1.0), head


def preview_figures(*, face, shapes: dict, motion, audio, cfg: dict, tmp: Path, root: Path | None) -> dict:
    """Export, validate and open the preview of the bench's motion; the figures (module docstring)."""
    from animepipe.audio import write_wav
    from animepipe.export.arkit import write_named_csv
    from animepipe.export.gltf import write_glb
    from animepipe.preview import write_preview
    from animepipe.preview.browser import check_preview, find_chromium
    from animepipe.preview.validator import validate_gltf, validator_missing

    out: dict = {"preview_skipped": []}
    rig = _bench_rig(face, shapes, cfg)
    weights, head = _weights(motion, face, shapes)
    glb, csv, wav, page = tmp / "bench.glb", tmp / "weights.csv", tmp / "audio.wav", tmp / "preview.html"
    write_glb(glb, rig=rig, weights=weights, fps=FPS, head=head, name="bench")
    write_named_csv(csv, weights=weights, names=rig.names, fps=FPS)
    write_wav(wav, audio)
    out["preview_bytes"] = write_preview(page, glb=glb, audio=wav, title="bench")["bytes"]

    files = [glb]
    ict = None if root is None else root / "meshes" / "ict_facekit"
    if ict is not None and (ict / "expression_deltas.npz").is_file():
        from animepipe.export import arkit_name, load_ict_rig

        ict_rig = load_ict_rig(ict, hide=["*Lacrimal*", "*EyeBlend*", "*EyeOcclusion*", "*EyeLashes*"])
        w = np.zeros((len(weights), len(ict_rig.names)))
        for k, n in enumerate(rig.names):
            a = arkit_name(n)  # eyeBlink_L -> eyeBlinkLeft; browInnerUp_L -> browInnerUp (joined)
            for m in _ARKIT.get(n) or [a, a.removesuffix("Left").removesuffix("Right")]:
                if m in ict_rig.names:
                    j = ict_rig.names.index(m)
                    w[:, j] = np.maximum(w[:, j], weights[:, k])
                    break
        write_glb(tmp / "ict.glb", rig=ict_rig, weights=w, fps=FPS, head=head, name="ict")
        files.append(tmp / "ict.glb")
    why = validator_missing()
    if why:
        out.update(gltf_validator_errors=None, gltf_validator_warnings=None, gltf_validated=[])
        out["preview_skipped"].append(why)
    else:
        reports = [validate_gltf(f) for f in files]
        out["gltf_validator_errors"] = sum(r["errors"] for r in reports)
        out["gltf_validator_warnings"] = sum(r["warnings"] for r in reports)
        out["gltf_validated"] = [
            f"{f.name}: {r['info'].get('totalTriangleCount')} triangles, {len(r['messages'])} messages"
            for f, r in zip(files, reports)
        ]

    if find_chromium() is None:
        out.update(preview_loads_ok=None, preview_weights_max_err=None, preview_load_s=None)
        out["preview_skipped"].append("Chromium not installed")
        return out
    n = len(weights)
    times = [0.0, (n // 2 + 0.5) / FPS, (n - 1) / FPS]
    t0 = time.perf_counter()
    r = check_preview(page, times=times, play_s=1.0)
    out["preview_load_s"] = round(time.perf_counter() - t0, 2)
    out["preview_loads_ok"] = int(r["ok"])
    import pandas as pd

    table = pd.read_csv(csv)[rig.names].to_numpy()
    expect = [table[0], 0.5 * (table[n // 2] + table[n // 2 + 1]), table[-1]]
    got = [np.array([w[k] for k in rig.names]) for w in r["weights"]] if r["weights"] else []
    out["preview_weights_max_err"] = (
        float(max(np.abs(g - e).max() for g, e in zip(got, expect))) if got else None
    )
    out["preview_console_errors"] = len(r["console_errors"]) + len(r["page_errors"])
    out["preview_requests"] = len(r["requests"])
    out["preview_clock"] = r["clock"]
    return out
