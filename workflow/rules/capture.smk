# The capture session: simulated (the demo corpus) or a folder of real captures.


if config["capture"]["source"] == "simulate":
    from animepipe.capture.simulate.corpus import demo_clips as _demo_clips

    DEMO_CLIPS = [c for c, _, _ in _demo_clips(config["capture"]["preset"])]

    rule simulate:
        output:
            sheet=f"{R}/capture/sessions.tsv",
            c3d=expand(f"{R}/capture/{{utt}}.c3d", utt=UTTS),
            wav=expand(f"{R}/capture/{{utt}}.wav", utt=UTTS),
            truth=expand(f"{R}/capture/truth/{{utt}}.h5", utt=UTTS),
            truth_head=expand(f"{R}/capture/truth/{{utt}}.head.h5", utt=UTTS),
            phones=expand(f"{R}/capture/truth/{{utt}}.phones.tsv", utt=UTTS),
            face=f"{R}/capture/face/face.obj",
            binding=f"{R}/capture/face/face_markers.json",
            rest=f"{R}/capture/face/rest.h5",
            demo=f"{R}/capture/demo/clips.tsv",
            demo_wav=expand(f"{R}/capture/demo/{{clip}}.wav", clip=DEMO_CLIPS),
        params:
            preset=config["capture"]["preset"],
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
            "animepipe simulate --preset {params.preset} --seed {params.seed} "
            "--threads {threads} -o {params.outdir:q} > {log:q} 2>&1"

    add_targets(f"{R}/capture/sessions.tsv")
