"""The export stage's settings (config section ``export``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from animepipe.params import Params, section

_ICT_LANDMARKS = {"NOSE_TIP": 4857, "HEAD_NOSE": 978, "NOSE_BASE": 1147, "NOSE_AL_L": 3360, "NOSE_AL_R": 1140,
                  "LIP_U0": 0, "LIP_L0": 5518, "LIP_CORNER_L": 6213, "LIP_CORNER_R": 5708, "LIP_U1_L": 4275,
                  "LIP_U1_R": 2081, "LIP_L2_L": 6461, "LIP_L2_R": 5957, "CHIN_C": 966, "BROW_L1": 3615,
                  "BROW_R1": 1401, "BROW_L3": 4114, "BROW_R3": 1914, "BROW_L4": 2509, "BROW_R4": 268,
                  "LID_UP_L": 3751, "LID_UP_R": 1537, "LID_LO_L": 3732, "LID_LO_R": 1518}


@section("export")
@dataclass(frozen=True)
class ExportParams(Params):
    """Config section ``export`` (see ``data_schemas/config.schema.yaml`` for each key): the rig,
    the weight solve (rate in Hz, smoothness in mm^2), the marker-to-rig similarity
    (``landmarks``: marker label -> rig vertex) and the binding's calibration radius (mm)."""

    rig: str = "auto"
    rig_dir: str | None = None
    fps: float | None = 60
    smoothness: float = 1.0
    ridge: float = 0.001
    max_iter: int = 3000
    head_motion: bool = True
    markers_world: bool = True
    pca_modes: int = 6
    pca_sigma: float = 2.5
    bind_materials: tuple[str, ...] = ("M_Face",)
    hide: tuple[str, ...] = ("*Lacrimal*", "*EyeBlend*", "*EyeOcclusion*", "*EyeLashes*")
    landmarks: dict[str, int] = field(default_factory=lambda: dict(_ICT_LANDMARKS))
    warp: bool = True
    rigid_groups: tuple[str, ...] = ("head",)
    calibrate_mm: float = 5.0
    calibrate_frames: int = 4000
