"""``animepipe bench export``: ARKit solve on the ICT-FaceKit rig for the demo held-out clips.

Clips: the workflow's synthesized held-out clips (``{results}/clips/heldout-*/motion.h5`` with
``{results}/capture/face/rest.h5``) when they exist; otherwise a tiny simulated corpus is made
in the scratch folder and its held-out utterances' recorded (truth, head-coordinate) motions
are used. Each motion is carried into the rest pose's head frame first, as ``animepipe
export`` does (synthesized clips live in the database's head frame). Figures:
``solve_residual_mm`` (mean marker error of the solved weights, over all frames and markers of
all clips) and the same per marker group (``solve_residual_mm_head/_upper/_lips``),
``solve_ms_per_frame``, ``glb_roundtrip_ok`` (1 when every ``.glb`` reads back with the same
weights and names), with per-clip rows.
"""

from __future__ import annotations

import glob
import json
import time
from pathlib import Path

import numpy as np

from animepipe.bench._util import shared_data, workdir
from animepipe.layout import Layout


def _clips(cfg: dict, tmp: Path, quick: bool) -> tuple[list[tuple[str, Path]], Path, str, list[Path]]:
    """Held-out clips, the rest pose, a description, and the training motions (for calibration)."""
    import pandas as pd

    # the config's results folder, relative to the working directory (a checkout's results/)
    layout = Layout(cfg["results"])
    synth = sorted(Path(p) for p in glob.glob(layout.clip("motion.h5", "heldout-*")))
    rest = Path(layout.face("rest.h5"))
    sheet = Path(layout.capture_sheet())
    if synth and rest.is_file() and sheet.is_file():
        df = pd.read_csv(sheet, sep="\t")
        train = [Path(layout.track(u)) for u in df.loc[df["split"] == "train", "utterance"]]
        train = [p for p in train if p.is_file()]
        clips = [(p.parent.name, p) for p in synth[: 2 if quick else None]]
        return clips, rest, "synthesized held-out clips", train[: 20 if quick else None]
    from animepipe.capture.simulate import plan, simulate_session

    df = plan(preset="tiny", seed=cfg["seed"])
    held = list(df.loc[df["split"] == "heldout", "utterance"])
    scratch = Layout(tmp)
    simulate_session(scratch.capture, preset="tiny", seed=cfg["seed"], threads=2)
    clips = [(u, Path(scratch.truth(u, "head.h5"))) for u in held[: 1 if quick else None]]
    train = [Path(scratch.truth(u, "head.h5")) for u in df.loc[df["split"] == "train", "utterance"]]
    rest = Path(scratch.face("rest.h5"))
    return clips, rest, "recorded held-out utterances (tiny simulated corpus)", train


def run(args) -> dict:
    from animepipe.config import load_config
    from animepipe.export import calibrated_rig, export_clip, in_rest_frame, read_glb
    from animepipe.track import Track

    full = json.loads(json.dumps(load_config(args.config)))
    cfg = full["export"]
    root = shared_data(args.shared)
    if root is None or not (root / "meshes" / "ict_facekit" / "expression_deltas.npz").is_file():
        return {"error": f"ICT-FaceKit rig not found in {args.shared}/meshes/ict_facekit"}
    cfg["rig"], cfg["rig_dir"] = "ict", str(root / "meshes" / "ict_facekit")
    rows = []
    with workdir(args.workdir) as tmp:
        clips, rest, source, train = _clips(full, tmp, args.quick)
        t0 = time.perf_counter()
        names = Track.load(clips[0][1]).names
        # the binding is calibrated on the training motions only, never on the held-out clips
        rig, binding, rest_pos, calib = calibrated_rig(
            cfg, rest_path=rest, names=names, tracks=(Track.load(p) for p in train), render_cfg=full["render"]
        )
        setup_s = time.perf_counter() - t0
        ok = True
        frames = 0
        res_sum = 0.0
        group_sum: dict[str, float] = {}
        solve_ms = 0.0
        for clip, path in clips:
            motion = in_rest_frame(Track.load(path), rest)
            glb = tmp / f"{clip}.glb"
            s = export_clip(
                motion=motion,
                rig=rig,
                binding=binding,
                rest=rest_pos,
                cfg=cfg,
                arkit_csv=tmp / f"{clip}.csv",
                glb=glb,
            )
            back = read_glb(glb)
            import pandas as pd

            csv = pd.read_csv(tmp / f"{clip}.csv")
            cols = [n[0].upper() + n[1:] for n in rig.names]
            same = (
                back["names"] == rig.names
                and back["weights"].shape == (s["frames"], len(rig.names))
                and np.allclose(back["weights"], csv[cols].to_numpy(), atol=1e-5)
            )
            ok &= bool(same)
            rows.append(
                {
                    "clip": clip,
                    "frames": s["frames"],
                    "residual_mm": s["solve_residual_mm"],
                    "residual_p95_mm": s["solve_residual_p95_mm"],
                    "ms_per_frame": s["solve_ms_per_frame"],
                    "glb_ok": int(same),
                }
            )
            for key, v in s.items():
                if key.startswith("solve_residual_mm_"):
                    group_sum[key] = group_sum.get(key, 0.0) + v * s["frames"]
                    rows[-1][key[len("solve_") :]] = v
            frames += s["frames"]
            res_sum += s["solve_residual_mm"] * s["frames"]
            solve_ms += s["solve_ms_per_frame"] * s["frames"]
    return {
        "clips_source": source,
        "clips": len(rows),
        "frames": frames,
        "fps": cfg["fps"],
        "rig_shapes": len(rig.names),
        "markers": len(binding.names),
        "landmark_fit_mm": round(binding.fit_error_mm, 3),
        "calibration": dict(calib, tracks=len(train)) if calib else None,
        "setup_s": round(setup_s, 2),
        "solve_residual_mm": round(res_sum / max(frames, 1), 4),
        **{key: round(v / max(frames, 1), 4) for key, v in sorted(group_sum.items())},
        "solve_ms_per_frame": round(solve_ms / max(frames, 1), 3),
        "glb_roundtrip_ok": int(ok),
        "goal_residual_mm": 1.0,
        "goal_ms_per_frame": 5.0,
        "per_clip": rows,
    }
