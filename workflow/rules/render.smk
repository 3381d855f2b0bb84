# Rendering (paper section 7): one job per clip maps the clip's motion onto the face mesh and
# writes numbered PNG/EXR frames, an H.264 MP4 with the clip's audio and a contact sheet.
# The face is the ICT-FaceKit head shipped with animepipe (render.head: ict, solved blendshape
# weights), or the demo corpus's own ({CAPTURE}/face/, render.head: procedural), unless config
# render.mesh / render.binding name a user mesh (render.rest optional: without it the mesh at the
# bound points is the rest pose).
# The clip's audio is {R}/clips/{clip}/audio.wav, put there by the synthesis stage.
# Which clips are rendered is up to the Snakefile: request {R}/clips/{clip}/clip.mp4.

_RCFG = config["render"]
if _RCFG.get("mesh"):
    RENDER_FACE = {"mesh": _RCFG["mesh"], "binding": _RCFG["binding"]}
    if _RCFG.get("rest"):
        RENDER_FACE["rest"] = _RCFG["rest"]
    if _RCFG.get("regions"):
        RENDER_FACE["regions"] = _RCFG["regions"]
elif _RCFG.get("head", "ict") == "ict":
    # the ICT-FaceKit head shipped with animepipe, through the export's rig binding (calibrated
    # on the training takes by export_bind unless export.calibrate_mm is 0)
    RENDER_FACE = {"rest": L.face("rest.h5", capture=CAPTURE)}
    if float(config["export"].get("calibrate_mm") or 0) > 0:
        RENDER_FACE["rig-binding"] = L.db("rig_binding")
else:
    RENDER_FACE = {
        "mesh": L.face("face.obj", capture=CAPTURE),
        "binding": L.face("face_markers.json", capture=CAPTURE),
        "rest": L.face("rest.h5", capture=CAPTURE),
    }


rule render:
    input:
        unpack(lambda wc: RENDER_FACE),
        motion=L.clip("motion.h5"),
        audio=lambda wc: clip_audio(wc.clip),
    output:
        frames=directory(L.clip("frames")),
        video=report(L.clip("clip.mp4"), caption="../report/video.rst", category="Clips",
                     subcategory="{clip}"),
        contact=report(L.clip("contact.png"), caption="../report/contact.rst",
                       category="Clips", subcategory="{clip}"),
        stats=L.clip("render.json"),
    params:
        settings=settings("render") if "mesh" in RENDER_FACE else settings("render", "export"),
        config=CFG_PATH,
        face=lambda wc, input: option_args(input, RENDER_FACE),
    conda:
        ENV
    log:
        f"{LOGS}/render/{{clip}}.log",
    benchmark:
        f"{BENCH}/render/{{clip}}.tsv"
    threads: 2
    resources:
        mem_mb=3000,
        runtime=30,
    shell:
        # llvmpipe rasterises on LP_NUM_THREADS threads; BLAS stays on one
        "LP_NUM_THREADS={threads} OMP_NUM_THREADS=1 animepipe render --config {params.config:q} "
        "{input.motion:q} --audio {input.audio:q} {params.face} --frames-dir {output.frames:q} "
        "--video {output.video:q} --contact {output.contact:q} --stats {output.stats:q} > {log:q} 2>&1"
