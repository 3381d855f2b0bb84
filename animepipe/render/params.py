"""Settings of the ``render`` config section (:mod:`animepipe.render`): the only defaults of the
face mapping, the camera, lights, material, frame formats, video and contact sheet.

The renderer reads the section as the schema fills it; these classes are its defaults in code
(``tests/test_params.py`` checks them against ``data_schemas/config.schema.yaml``), and the few
places that fall back on a default when a key is missing take it from here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from animepipe.params import Params, section


@dataclass(frozen=True)
class RbfParams(Params):
    """The marker-to-mesh RBF mapping: kernel, polynomial degree (None: 1 where a region's
    markers span 3D, else 0), blend band half-width and (near, far) fall-off, mm."""

    kernel: str = "linear"
    degree: int | None = None
    smoothing: float = 0.0
    epsilon: float | None = None
    blend_mm: float = 10.0
    falloff_mm: tuple[float, float] | None = (30.0, 80.0)


@dataclass(frozen=True)
class CameraParams(Params):
    """The view: field of view and angles in degrees, distance in mm (None: fit the framed points)."""

    fov_deg: float = 22
    azimuth_deg: float = 15
    elevation_deg: float = 5
    distance_mm: float | None = None
    frame: str = "markers"
    margin: float = 1.2
    forward: tuple[float, float, float] = (0, 0, 1)
    up: tuple[float, float, float] = (0, 1, 0)


#: the default three-point lighting (direction towards the light in camera coordinates)
LIGHTS: tuple[dict, ...] = (
    {"direction": [0.45, 0.55, 1.0], "color": [1.0, 0.96, 0.9], "intensity": 1.5},
    {"direction": [-0.9, 0.1, 0.5], "color": [0.8, 0.86, 1.0], "intensity": 0.45},
    {"direction": [0.0, 0.7, -1.0], "color": [1.0, 1.0, 1.0], "intensity": 0.5},
)
#: a light's defaults besides its direction
LIGHT = {"color": [1, 1, 1], "intensity": 1.0}


@dataclass(frozen=True)
class MaterialParams(Params):
    """Skin colour (sRGB), specular strength and shininess; per-material colours and hidden
    materials by OBJ material name pattern."""

    color: tuple[float, float, float] = (0.86, 0.67, 0.57)
    specular: float = 0.12
    shininess: float = 24
    colors: dict[str, list[float]] = field(default_factory=lambda: {
        "*Teeth*": [0.92, 0.89, 0.8], "*Gums*": [0.7, 0.32, 0.32], "*Sclera*": [0.93, 0.93, 0.9],
        "*Iris*": [0.28, 0.2, 0.14], "*mouth*": [0.3, 0.08, 0.08], "*cavity*": [0.3, 0.08, 0.08],
        "*GumsTongue*": [0.42, 0.15, 0.15], "*MouthSocket*": [0.17, 0.05, 0.05],
        "*EyeSocket*": [0.12, 0.06, 0.05],
        "*EyeWhite*": [0.9, 0.88, 0.85], "*Pupil*": [0.03, 0.03, 0.03]})
    hide: tuple[str, ...] = ("*Lacrimal*", "*EyeBlend*", "*EyeOcclusion*", "*EyeLashes*", "*Cornea*",
                             "*EyeBack*", "*EyeSocket*")


@dataclass(frozen=True)
class VideoEncodeParams(Params):
    """H.264 encoding of the clip's MP4."""

    crf: int = 20
    preset: str = "veryfast"
    threads: int = 1


@dataclass(frozen=True)
class ContactParams(Params):
    """The contact sheet: a grid of thumbnails (width in pixels)."""

    columns: int = 6
    rows: int = 4
    width: int = 200


@section("render")
@dataclass(frozen=True)
class RenderParams(Params):
    """Config section ``render``: the head (``ict``: the shipped ICT-FaceKit head driven by
    solved blendshape weights; ``procedural``: the demo corpus's own face, region-wise RBF), a
    user face (paths; overrides ``head``), frame size in pixels, rate in frames per second,
    formats and their compression, and the nested parts."""

    head: str = "ict"
    lid_blinks: bool = True
    fixed_gaze: bool = True
    mesh: str | None = None
    binding: str | None = None
    regions: str | None = None
    rest: str | None = None
    units: str | None = None
    fps: float = 30
    heldout_clips: int = 2
    width: int = 640
    height: int = 480
    formats: tuple[str, ...] = ("png", "exr")
    png_compression: int = 1
    exr_dtype: str = "half"
    exr_compression: str = "rle"
    threads: int = 2
    rbf: RbfParams = field(default_factory=RbfParams)
    head_motion: bool = True
    shading: str = "gouraud"
    cull: bool = True
    samples: int = 0
    fxaa: bool = True
    camera: CameraParams = field(default_factory=CameraParams)
    lights: tuple[dict, ...] = LIGHTS
    ambient: float = 0.06
    material: MaterialParams = field(default_factory=MaterialParams)
    texture: str | None = None
    background: tuple[float, float, float] = (0.42, 0.43, 0.45)
    video: VideoEncodeParams = field(default_factory=VideoEncodeParams)
    contact: ContactParams = field(default_factory=ContactParams)
