"""Export for animation tools: ARKit-52 blendshape weights (Live Link Face CSV), glTF, marker CSV.

Not in the paper. A *rig* is a neutral mesh plus named expression shapes (per-vertex offsets);
given the markers' places on the rig (a binding, as for rendering), every frame of a motion is
solved for shape weights that best reproduce the marker displacements from the rest frame.

One module a concern:

- :mod:`.rig`: rigs (the ICT-FaceKit head, or PCA-mode shapes on the demo face);
- :mod:`.bind`: the markers' places on a rig (landmark similarity, surface binding,
  calibration on training motion) and the rig the config asks for (:func:`load_rig`);
- :mod:`.solve`: the blendshape weight solver;
- :mod:`.arkit`: the Live Link Face CSV; :mod:`.gltf`: the binary glTF; :mod:`.markers`: the
  marker CSV;
- :mod:`.clip`: one clip solved and written (:func:`export_clip`).
"""

from animepipe.export.arkit import (
    ARKIT_52,
    LIVELINK_POSE,
    head_angles,
    read_livelink_csv,
    timecode,
    write_livelink_csv,
    write_named_csv,
)
from animepipe.export.bind import (
    RigBinding,
    bind_to_rig,
    calibrate_binding,
    calibrated_rig,
    in_rest_frame,
    load_rig,
    training_displacements,
)
from animepipe.export.clip import export_clip, group_residuals, solve_clip
from animepipe.export.gltf import SPARSE_EPS_M, read_glb, write_glb
from animepipe.export.markers import write_markers_csv
from animepipe.export.params import ExportParams
from animepipe.export.rig import METRES_PER_UNIT, Rig, arkit_name, bind_surface, load_ict_rig, pca_rig
from animepipe.export.solve import BlendshapeSolver

__all__ = [
    "ExportParams",
    "ARKIT_52", "LIVELINK_POSE", "METRES_PER_UNIT", "SPARSE_EPS_M", "BlendshapeSolver", "Rig", "RigBinding",
    "arkit_name", "bind_surface", "bind_to_rig", "calibrate_binding", "calibrated_rig", "export_clip",
    "group_residuals", "head_angles", "in_rest_frame", "load_ict_rig", "load_rig", "pca_rig", "read_glb",
    "read_livelink_csv", "solve_clip", "timecode", "training_displacements", "write_glb",
    "write_livelink_csv", "write_markers_csv", "write_named_csv",
]  # fmt: skip
