# The capture session: simulated (the demo corpus) or a folder of real captures.


if config["capture"]["source"] == "simulate":
    from animepipe.capture.simulate.corpus import demo_clips as _demo_clips

    DEMO_CLIPS = [c for c, _, _ in _demo_clips(config["capture"]["preset"])]

    rule simulate:
        output:
            sheet=L.capture_sheet(),
            c3d=expand(L.capture_c3d(), utt=UTTS),
            wav=expand(L.capture_wav(), utt=UTTS),
            truth=expand(L.truth(), utt=UTTS),
            truth_head=expand(L.truth(ext="head.h5"), utt=UTTS),
            phones=expand(L.truth(ext="phones.tsv"), utt=UTTS),
            face=L.face("face.obj"),
            binding=L.face("face_markers.json"),
            rest=L.face("rest.h5"),
            demo=L.demo("clips.tsv"),
            demo_wav=expand(L.demo("{clip}.wav"), clip=DEMO_CLIPS),
        params:
            preset=config["capture"]["preset"],
            articulation=config["capture"].get("articulation", "hand"),
            variety="--speaker-variety " if config["capture"].get("speaker_variety") else "",
            seed=config["seed"],
            outdir=lambda wildcards, output: os.path.dirname(output.sheet),
        conda:
            ENV
        log:
            f"{LOGS}/simulate.log",
        benchmark:
            f"{BENCH}/simulate.tsv"
        threads: 2
        resources:
            mem_mb=4000,
            runtime=30,
        shell:
            "animepipe simulate --preset {params.preset} --seed {params.seed} --articulation {params.articulation} {params.variety}"
            "--threads {threads} -o {params.outdir:q} > {log:q} 2>&1"

    add_targets(L.capture_sheet())
