# Emotion mapping (paper section 5): ICA style/content split + one RBF map per ordered pair of
# emotions, learned from the training sentences spoken in all five emotions.


rule emotion_map:
    input:
        sheet=L.session,
        tracks=expand(L.track(), utt=TRAIN),
    output:
        model=L.db("emotion_maps"),
        report=report(L.emotion_map("split.tsv"), caption="../report/emotion_map.rst", category="Emotion mapping"),
    params:
        settings=settings("emotion_map", "seed"),
        config=CFG_PATH,
    conda:
        ENV
    log:
        f"{LOGS}/emotion_map.log",
    benchmark:
        f"{BENCH}/emotion_map.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=20,
    shell:
        "OMP_NUM_THREADS={threads} animepipe emotion-map --config {params.config:q} --sheet {input.sheet:q} "
        "--tracks {input.tracks:q} -o {output.model:q} --report {output.report:q} > {log:q} 2>&1"


add_targets(L.db("emotion_maps"), L.emotion_map("split.tsv"))
