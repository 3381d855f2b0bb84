# Export for animation tools (issue 12, not in the paper): per clip, ARKit-52 blendshape weights
# as a Live Link Face CSV, a glTF binary with the rig's mesh, morph targets and the weight
# animation, and the marker trajectories as CSV. The weights span the clip's audio (--audio).
# Rig (config export.rig): the ICT-FaceKit head (export.rig_dir, or, when null or absent, the one
# shipped with animepipe), or (rig: pca) the demo face with shapes from the database's PCA modes
# ({R}/models/pca_ica.npz).
# On the ICT rig the markers' places are calibrated once on the training tracks (export_bind:
# each marker moves at most export.calibrate_mm to where the rig's shapes reproduce its motion).
# Which clips are exported is up to the Snakefile: request {R}/clips/{clip}/arkit.csv.

_XCFG = config["export"]
_XRIG = _XCFG["rig"]
if _XRIG == "auto":
    _XRIG = "ict"  # export.rig_dir, or the ICT-FaceKit head shipped with animepipe

EXPORT_INPUTS = {"rest": L.face("rest.h5", capture=CAPTURE)}
if _XRIG == "ict":
    EXPORT_INPUTS["rig-binding"] = L.db("rig_binding")
if _XRIG == "pca":
    EXPORT_INPUTS.update(
        mesh=L.face("face.obj", capture=CAPTURE),
        binding=L.face("face_markers.json", capture=CAPTURE),
        pca=L.db("model"),
    )


rule export_bind:
    input:
        rest=L.face("rest.h5", capture=CAPTURE),
        tracks=expand(L.track(), utt=TRAIN),
    output:
        L.db("rig_binding"),
    params:
        settings=settings("export"),  # the ict rig only: no render settings
        config=CFG_PATH,
    conda:
        ENV
    log:
        f"{LOGS}/export/rig_binding.log",
    benchmark:
        f"{BENCH}/export/rig_binding.tsv"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=15,
    shell:
        "OMP_NUM_THREADS={threads} animepipe export-bind --config {params.config:q} --rest {input.rest:q} "
        "--out {output:q} {input.tracks:q} > {log:q} 2>&1"


rule export:
    input:
        unpack(lambda wc: EXPORT_INPUTS),
        motion=L.clip("motion.h5"),
        audio=lambda wc: clip_audio(wc.clip),
    output:
        csv=L.clip("arkit.csv"),
        glb=L.clip("{clip}.glb"),
        markers=L.clip("markers.csv"),
        stats=L.clip("export.json"),
    params:
        settings=settings("export", "render"),
        config=CFG_PATH,
        rig=lambda wc, input: f"--rig {_XRIG} {option_args(input, EXPORT_INPUTS)}",
    conda:
        ENV
    log:
        f"{LOGS}/export/{{clip}}.log",
    benchmark:
        f"{BENCH}/export/{{clip}}.tsv"
    threads: 1
    resources:
        mem_mb=3000,
        runtime=10,
    shell:
        "OMP_NUM_THREADS={threads} animepipe export --config {params.config:q} {input.motion:q} {params.rig} "
        "--audio {input.audio:q} --arkit-csv {output.csv:q} --glb {output.glb:q} --markers-csv {output.markers:q} "
        "--stats {output.stats:q} > {log:q} 2>&1"
