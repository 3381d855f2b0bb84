# Emotion classification from speech (paper section 6): the SVM on the 16 kHz utterance audio
# of the clean stage, trained on the training split; and the paper's Table I on all utterances.


rule classify_fit:
    input:
        sheet=L.session,
        audio=expand(L.audio(), utt=TRAIN),
    output:
        model=L.db("classifier"),
    params:
        settings=settings("classify", "seed"),
        config=CFG_PATH,
        audio_dir=lambda wc, input: str(Path(input.audio[0]).parent),
    conda:
        ENV
    log:
        f"{LOGS}/classify_fit.log",
    benchmark:
        f"{BENCH}/classify_fit.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=15,
    shell:
        "OMP_NUM_THREADS={threads} animepipe classify-fit --config {params.config:q} --sheet {input.sheet:q} "
        "--audio-dir {params.audio_dir:q} -o {output.model:q} > {log:q} 2>&1"


rule table1:
    input:
        sheet=L.session,
        audio=expand(L.audio(), utt=UTTS),
    output:
        table=L.classify("table1.tsv"),
        plot=report(L.classify("table1.png"), caption="../report/table1.rst", category="Emotion classifier"),
        confusion=L.classify("confusion.tsv"),
        confusion_plot=report(L.classify("confusion.png"), caption="../report/confusion.rst",
                              category="Emotion classifier"),
    params:
        settings=settings("classify", "seed"),
        config=CFG_PATH,
        audio_dir=lambda wc, input: str(Path(input.audio[0]).parent),
    conda:
        ENV
    log:
        f"{LOGS}/table1.log",
    benchmark:
        f"{BENCH}/table1.tsv"
    threads: 1
    resources:
        mem_mb=2000,
        runtime=20,
    shell:
        "OMP_NUM_THREADS={threads} animepipe table1 --config {params.config:q} --sheet {input.sheet:q} "
        "--audio-dir {params.audio_dir:q} -o {output.table:q} --plot {output.plot:q} "
        "--confusion {output.confusion:q} > {log:q} 2>&1"


add_targets(
    L.db("classifier"),
    L.classify("table1.tsv"),
    L.classify("table1.png"),
    L.classify("confusion.tsv"),
    L.classify("confusion.png"),
)
