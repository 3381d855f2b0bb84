# The capture session: simulated (the demo corpus) or a folder of real captures.


if config["capture"]["source"] == "simulate":

    rule simulate:
        output:
            sheet=f"{R}/capture/sessions.tsv",
            c3d=expand(f"{R}/capture/{{utt}}.c3d", utt=UTTS),
            wav=expand(f"{R}/capture/{{utt}}.wav", utt=UTTS),
            truth=expand(f"{R}/capture/truth/{{utt}}.h5", utt=UTTS),
            face=f"{R}/capture/face/face.obj",
            binding=f"{R}/capture/face/face_markers.json",
            demo=f"{R}/capture/demo/clips.tsv",
        params:
            preset=config["capture"]["preset"],
            seed=config["seed"],
            outdir=f"{R}/capture",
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
