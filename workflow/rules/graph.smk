# Motion decomposition (PCA 95% + FastICA per group) and the Anime Graph (paper section 4.1),
# both over the training utterances: clean tracks (clean stage; speaker-normalised ones from
# video.smk for a video corpus, see database_tracks_dir), phones and prosody (align stage).

import json


rule decompose:
    input:
        sheet=L.session,
        tracks=expand(database_track(), utt=TRAIN),
    output:
        model=L.db("model"),
    params:
        config=CFG_PATH,
        # the stage's own settings, so that changing them refits the model
        settings=json.dumps({"decompose": config["decompose"], "seed": config["seed"]}, sort_keys=True),
    conda:
        ENV
    log:
        f"{LOGS}/decompose.log",
    benchmark:
        f"{BENCH}/decompose.tsv"
    threads: 2
    resources:
        mem_mb=4000,
        runtime=30,
    shell:
        "OMP_NUM_THREADS={threads} animepipe decompose --config {params.config:q} --sheet {input.sheet:q} "
        "--tracks {input.tracks:q} -o {output.model:q} > {log:q} 2>&1"


rule graph:
    input:
        sheet=L.session,
        model=L.db("model"),
        tracks=expand(database_track(), utt=TRAIN),
        phones=expand(L.phones(), utt=TRAIN),
        prosody=expand(L.prosody(), utt=TRAIN),
    output:
        nodes=L.db("nodes"),
        curves=L.db("curves"),
    params:
        config=CFG_PATH,
        settings=json.dumps({"graph": config["graph"]}, sort_keys=True),
        outdir=lambda wc, output: str(Path(output.nodes).parent),
    conda:
        ENV
    log:
        f"{LOGS}/graph.log",
    benchmark:
        f"{BENCH}/graph.tsv"
    threads: 1
    resources:
        mem_mb=4000,
        runtime=30,
    shell:
        "OMP_NUM_THREADS={threads} animepipe graph --config {params.config:q} --sheet {input.sheet:q} "
        "--model {input.model:q} --tracks {input.tracks:q} --phones {input.phones:q} "
        "--prosody {input.prosody:q} -o {params.outdir:q} > {log:q} 2>&1"


add_targets(L.db("model"), L.db("nodes"), L.db("curves"))
